#!/usr/bin/env bash
# `facecast batch --shard` on a real Slurm: starts slurmctld and slurmd on localhost (a one-node
# cluster in a temporary folder, auth/none, nothing of the machine's own configuration used),
# renders a list of generated speech as a 3-task job array (sbatch --array=0-2), renders the
# same list in one process, and checks that the union of the array's outputs equals the single
# run's byte for byte and that every line was rendered by exactly one task.
#
# Needs Debian's slurm-wlm (slurmctld, slurmd, sbatch) and espeak-ng; run as root (slurmd
# starts jobs as their user). Usage: scripts/slurm-batch-test.sh [path/to/facecast]
# (default: builds `cargo build --release -p facecast` into $CARGO_TARGET_DIR or target/).
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$(pwd)

for tool in slurmctld slurmd sbatch sinfo espeak-ng; do
  command -v "$tool" >/dev/null || {
    echo "slurm-batch-test: $tool is missing (apt-get install slurm-wlm espeak-ng)" >&2
    exit 1
  }
done
if [ "$(id -u)" != 0 ]; then
  echo "slurm-batch-test: run as root (slurmd runs the jobs)" >&2
  exit 1
fi

start=$(date +%s)
facecast=${1:-}
if [ -z "$facecast" ]; then
  cargo build --release --locked -p facecast
  facecast="${CARGO_TARGET_DIR:-$repo/target}/release/facecast"
fi
facecast=$(realpath "$facecast")

work=$(mktemp -d /tmp/facecast-slurm.XXXXXX)
chmod 755 "$work"
pids=()
cleanup() {
  # Only the daemons this script started, by their pids.
  for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done
  for p in "${pids[@]}"; do
    for _ in $(seq 50); do kill -0 "$p" 2>/dev/null || break; sleep 0.1; done
  done
  if [ "${keep:-0}" = 1 ]; then
    echo "slurm-batch-test: logs kept in $work" >&2
  else
    rm -rf "$work"
  fi
}
trap cleanup EXIT

node=facecast-node
cpus=$(nproc)
mem=$(awk '/MemTotal/ {print int($2 / 1024 / 2)}' /proc/meminfo)
# Ports away from Slurm's defaults, so a real installation on this machine is not disturbed.
ctld_port=$((20000 + RANDOM % 20000))
slurmd_port=$((ctld_port + 1))
mkdir -p "$work/state" "$work/spool"
cat >"$work/slurm.conf" <<EOF
ClusterName=facecast-test
SlurmctldHost=localhost(127.0.0.1)
SlurmctldPort=$ctld_port
SlurmdPort=$slurmd_port
AuthType=auth/none
CredType=cred/none
SlurmUser=root
SlurmdUser=root
StateSaveLocation=$work/state
SlurmdSpoolDir=$work/spool
SlurmctldPidFile=$work/slurmctld.pid
SlurmdPidFile=$work/slurmd.pid
SlurmctldLogFile=$work/slurmctld.log
SlurmdLogFile=$work/slurmd.log
ProctrackType=proctrack/pgid
TaskPlugin=task/none
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
SchedulerType=sched/builtin
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
MpiDefault=none
ReturnToService=2
NodeName=$node NodeAddr=127.0.0.1 NodeHostname=localhost CPUs=$cpus RealMemory=$mem State=UNKNOWN
PartitionName=test Nodes=$node Default=YES MaxTime=INFINITE State=UP
EOF
export SLURM_CONF=$work/slurm.conf

slurmctld -D -i -f "$SLURM_CONF" >"$work/slurmctld.out" 2>&1 &
pids+=($!)
slurmd -D -N "$node" -f "$SLURM_CONF" >"$work/slurmd.out" 2>&1 &
pids+=($!)
for _ in $(seq 100); do
  state=$(sinfo -h -N -o %t 2>/dev/null || true)
  [ "$state" = idle ] && break
  sleep 0.2
done
if [ "$state" != idle ]; then
  keep=1
  echo "slurm-batch-test: the node did not come up (state '${state}')" >&2
  tail -20 "$work/slurmctld.log" "$work/slurmd.log" >&2 || true
  exit 1
fi
echo "slurm-batch-test: slurmctld and slurmd up after $(($(date +%s) - start)) s"

# Twelve lines of generated speech, one of them twice (two outputs of the same audio).
mkdir -p "$work/audio"
texts=("Good morning, captain." "The bridge is yours." "We have company." "Shields up."
  "Hold your fire." "They are hailing us." "On screen." "Set a course for home."
  "Engage." "Red alert, all hands to battle stations." "Report." "Make it so.")
{
  echo "audio,output,seed,text"
  for i in "${!texts[@]}"; do
    f=$(printf "line_%02d.wav" "$i")
    espeak-ng -v en -s 170 -w "$work/audio/$f" "${texts[$i]}"
    echo "audio/$f,lines/$(printf %02d "$i"),$((i % 3)),\"${texts[$i]}\""
  done
  echo "audio/line_00.wav,lines/00_seed5,5,\"${texts[0]}\""
} >"$work/lines.csv"
lines=$(($(wc -l <"$work/lines.csv") - 1))

# Each task one worker on one CPU: two run at once on this node, the third after.
common=(--model "$repo/models/default/holistic.json" --steps 5)
cat >"$work/job.sh" <<EOF
#!/usr/bin/env bash
set -euo pipefail
exec "$facecast" batch "$work/lines.csv" -o "$work/array" --model "${common[1]}" --steps "${common[3]}" \\
  --workers 1 --threads 1 --shard "\$SLURM_ARRAY_TASK_ID/\$SLURM_ARRAY_TASK_COUNT"
EOF
chmod +x "$work/job.sh"
t0=$(date +%s)
sbatch --wait --array=0-2 --cpus-per-task=1 --chdir="$work" \
  --output="$work/task-%a.log" --job-name=facecast-batch "$work/job.sh" || {
  keep=1
  echo "slurm-batch-test: FAIL: the job array failed" >&2
  tail -n 5 "$work"/task-*.log >&2 || true
  exit 1
}
t1=$(date +%s)
echo "slurm-batch-test: job array done in $((t1 - t0)) s"

"$facecast" batch "$work/lines.csv" -o "$work/single" "${common[@]}" --workers 2 --threads 1
t2=$(date +%s)
echo "slurm-batch-test: single-machine run done in $((t2 - t1)) s"

fail=0
# Every line rendered by exactly one task.
rendered=$(cat "$work"/array/batch-report-*-of-3.csv | grep -c ',rendered,' || true)
reports=$(ls "$work"/array/batch-report-*-of-3.csv | wc -l)
if [ "$reports" != 3 ] || [ "$rendered" != "$lines" ]; then
  echo "slurm-batch-test: FAIL: $reports reports, $rendered of $lines lines rendered" >&2
  fail=1
fi
for i in 0 1 2; do
  echo "task $i: $(($(wc -l <"$work/array/batch-report-$i-of-3.csv") - 1)) lines"
done
# The union of the outputs equals the single run, byte for byte.
outs() { (cd "$1" && find . -type f ! -name 'batch-report*' ! -name '.*' | sort); }
if [ "$(outs "$work/array")" != "$(outs "$work/single")" ]; then
  echo "slurm-batch-test: FAIL: the array and the single run wrote different files" >&2
  diff <(outs "$work/array") <(outs "$work/single") >&2 || true
  fail=1
fi
n=0
while read -r f; do
  n=$((n + 1))
  cmp -s "$work/array/$f" "$work/single/$f" || {
    echo "slurm-batch-test: FAIL: $f differs" >&2
    fail=1
  }
done < <(outs "$work/single")
if [ "$fail" != 0 ]; then
  keep=1
  exit 1
fi
echo "slurm-batch-test: PASS: 3 array tasks rendered $lines lines; all $n outputs identical to the single run ($(($(date +%s) - start)) s in all)"
