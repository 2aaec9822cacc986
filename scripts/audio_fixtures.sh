#!/usr/bin/env bash
# Makes the audio-format fixtures of engine/tests/audio_formats.rs (committed; run again only to
# change them): 1.5 s of espeak-ng speech at 16 kHz mono, as 16-bit WAV (the reference), FLAC,
# MP3, Ogg Vorbis, and the WAVs that ffmpeg and sox write to a pipe (sizes unknown: 0xFFFFFFFF and 0x7FFFF000).
# Needs espeak-ng, ffmpeg and sox (Debian).
set -euo pipefail
out="$(cd "$(dirname "$0")/.." && pwd)/engine/tests/data/audio"
mkdir -p "$out"
tmp="$(mktemp -d)"
trap 'rm -rf "$tmp"' EXIT
espeak-ng -v en-us -s 160 -w "$tmp/raw.wav" "Bob made a map of the bay."
# Resampled to 16 kHz mono 16-bit, trimmed to 1.5 s: the reference every other file is compared to.
ffmpeg -loglevel error -y -i "$tmp/raw.wav" -ac 1 -ar 16000 -c:a pcm_s16le -t 1.5 -bitexact "$out/speech.wav"
ffmpeg -loglevel error -y -i "$out/speech.wav" -c:a flac -bitexact "$out/speech.flac"
ffmpeg -loglevel error -y -i "$out/speech.wav" -c:a libmp3lame -b:a 48k -bitexact "$out/speech.mp3"
ffmpeg -loglevel error -y -i "$out/speech.wav" -c:a libvorbis -q:a 3 -bitexact "$out/speech.ogg"
# Written to a pipe, the RIFF and data sizes cannot be patched at the end.
ffmpeg -loglevel error -i "$out/speech.wav" -c:a pcm_s16le -bitexact -f wav - | cat >"$out/speech-ffmpeg-pipe.wav"
# sox, not knowing the length of raw input from a pipe, writes 0x7FFFF000 instead.
sox "$out/speech.wav" -t raw - | sox -t raw -r 16000 -e signed -b 16 -c 1 - -t wav - 2>/dev/null \
  | cat >"$out/speech-sox-pipe.wav"
ls -l "$out"
