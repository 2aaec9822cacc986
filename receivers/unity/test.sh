#!/usr/bin/env bash
# Builds the engine-independent core of the Unity package with mono's mcs and runs its tests
# (unit tests, and end to end against FACECAST_BIN). Unity itself is not needed or used:
# Runtime/FacecastReceiver.cs (UnityEngine) is not compiled here.
#
#   receivers/unity/test.sh [FACECAST_BIN] [TEST-FILTER]
#
# Needs: mono-mcs mono-runtime libnunit-cil-dev (Debian). Without FACECAST_BIN the end-to-end
# tests are skipped; FACECAST_AUDIO overrides the speech file (default assets/speech/hello.wav).
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
repo="$(cd "$here/../.." && pwd)"

bin="${1:-${FACECAST_BIN:-}}"
filter="${2:-}"
if [[ -n "$bin" ]]; then
    [[ -x "$bin" ]] || { echo "test.sh: $bin is not an executable" >&2; exit 2; }
    export FACECAST_BIN="$(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")"
fi
export FACECAST_AUDIO="${FACECAST_AUDIO:-$repo/assets/speech/hello.wav}"

for tool in mcs mono; do
    command -v "$tool" >/dev/null || { echo "test.sh: $tool not found (apt-get install mono-mcs mono-runtime)" >&2; exit 2; }
done
nunit="$(ls /usr/lib/cli/nunit.framework-2.6*/nunit.framework.dll 2>/dev/null | head -n 1 || true)"
[[ -n "$nunit" ]] || { echo "test.sh: nunit.framework.dll not found (apt-get install libnunit-cil-dev)" >&2; exit 2; }

# Every asset Unity imports from a package needs a .meta file (a git/registry install is
# read-only, so Unity cannot create them); folders ending in ~ are not imported.
missing=0
while IFS= read -r -d '' f; do
    rel="${f#"$here"/}"
    [[ -e "$f.meta" ]] || { echo "missing meta: $rel" >&2; missing=1; }
done < <(find "$here" -mindepth 1 \( -name '*~' -prune \) -o \( ! -name '*.meta' ! -name '.*' -print0 \))
dups="$(grep -h '^guid:' $(find "$here" -name '*.meta' -not -path '*~*') | sort | uniq -d)"
[[ -z "$dups" ]] || { echo "duplicate meta guids: $dups" >&2; missing=1; }
[[ "$missing" == 0 ]] || exit 1
# The core must stay engine-independent (its asmdef promises noEngineReferences).
if grep -rl 'UnityEngine\|UnityEditor' "$here/Runtime/Core" --include='*.cs'; then
    echo "test.sh: Runtime/Core references UnityEngine" >&2
    exit 1
fi

out="$(mktemp -d)"
trap 'rm -rf "$out"' EXIT
cp "$nunit" "$out/"
mcs -nologo -debug -warnaserror -target:library -out:"$out/Facecast.Receiver.Core.dll" "$here"/Runtime/Core/*.cs
mcs -nologo -debug -warnaserror -target:library -out:"$out/Facecast.Receiver.Tests.dll" \
    -r:"$out/Facecast.Receiver.Core.dll" -r:"$out/nunit.framework.dll" "$here"/Tests/*.cs
mcs -nologo -debug -warnaserror -out:"$out/runner.exe" \
    -r:"$out/Facecast.Receiver.Tests.dll" -r:"$out/nunit.framework.dll" "$here"/Tools~/TestRunner.cs
# The Unity glue cannot be compiled without Unity; type-check it against a stub of the API it uses.
mcs -nologo -warnaserror -target:library -out:"$out/UnityApiStub.dll" "$here/Tools~/UnityApiStub.cs"
mcs -nologo -warnaserror -target:library -out:"$out/Facecast.Receiver.dll" \
    -r:"$out/UnityApiStub.dll" -r:"$out/Facecast.Receiver.Core.dll" "$here"/Runtime/*.cs
mcs -nologo -warnaserror -target:library -out:"$out/Facecast.Receiver.Sample.dll" \
    -r:"$out/UnityApiStub.dll" -r:"$out/Facecast.Receiver.Core.dll" -r:"$out/Facecast.Receiver.dll" \
    "$here"/Samples~/BasicSetup/*.cs "$here"/Samples~/BasicSetup/Editor/*.cs
echo "mono $(mono --version | head -n 1 | sed 's/.*version \([^ ]*\).*/\1/'); facecast: ${FACECAST_BIN:-not given, end-to-end tests skipped}"
cd "$out"
mono --debug runner.exe $filter
