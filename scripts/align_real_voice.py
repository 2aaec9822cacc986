#!/usr/bin/env python3
"""Phone timings of the real-voice test speaker, made once and committed.

Reads `tests/real-voice/en_US_f_Allison/prompts.tsv` (NAME<TAB>TRANSCRIPT), decodes each
prompt's 16 kHz G.722 recording from Debian's `asterisk-core-sounds-en-g722` with ffmpeg, and
force-aligns the transcript with pocketsphinx 5.1.1 (PyPI; its en-us acoustic model and CMUdict).
Writes `NAME.phonemes.json` (DATASET.md's phoneme format) beside the list, and `alignment.json`:
per prompt the alignment's acoustic score per frame and the word error rate of pocketsphinx's own
free recognition against the transcript, so a recording that deviates from its text shows.

    pip install pocketsphinx==5.1.1
    apt-get install asterisk-core-sounds-en-g722 ffmpeg
    python3 scripts/align_real_voice.py

Test data only: this speaker is never trained on and never used to choose between runs.
"""

import json
import re
import subprocess
import sys
from pathlib import Path

import pocketsphinx
from pocketsphinx import Decoder

ROOT = Path(__file__).resolve().parent.parent
DIR = ROOT / "tests" / "real-voice" / "en_US_f_Allison"
SOUNDS = Path("/usr/share/asterisk/sounds/en_US_f_Allison")
RATE = 16000
FRAME_S = 0.01  # pocketsphinx's frame rate: 100 per second

DIGITS = "zero one two three four five six seven eight nine".split()
# Words of the prompts that CMUdict lacks (ARPAbet, stress dropped as pocketsphinx's dict does).
EXTRA_WORDS = {
    "digium": "D IH JH IY AH M",
    "pbx": "P IY B IY EH K S",
    "represenatives": "R EH P R IH Z EH N T AH T IH V Z",  # Asterisk's own spelling
    "rerecord": "R IY R IH K AO R D",
    "undelete": "AH N D IH L IY T",
    "unmuted": "AH N M Y UW T IH D",
}
ARPABET = set(
    "AA AE AH AO AW AY B CH D DH EH ER EY F G HH IH IY JH K L M N NG OW OY P R S SH T TH UH UW "
    "V W Y Z ZH".split()
)


def words_of(text):
    out = []
    for w in re.findall(r"[A-Za-z']+|[0-9]", text):
        out.append(DIGITS[int(w)] if w.isdigit() else w.lower())
    return out


def decode_g722(path):
    pcm = subprocess.run(
        ["ffmpeg", "-loglevel", "error", "-f", "g722", "-i", str(path),
         "-ar", str(RATE), "-ac", "1", "-f", "s16le", "-"],
        check=True, capture_output=True,
    ).stdout
    return pcm


def decoder(**kw):
    d = Decoder(samprate=RATE, loglevel="FATAL", **kw)
    for w, p in EXTRA_WORDS.items():
        d.add_word(w, p, True)
    return d


def wer(ref, hyp):
    # Levenshtein distance over words, divided by the reference length.
    prev = list(range(len(hyp) + 1))
    for i, r in enumerate(ref, 1):
        cur = [i]
        for j, h in enumerate(hyp, 1):
            cur.append(min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (r != h)))
        prev = cur
    return prev[-1] / max(1, len(ref))


def align(name, text, pcm):
    words = words_of(text)
    duration = len(pcm) / 2 / RATE
    d = decoder()
    d.set_align_text(" ".join(words))
    d.start_utt()
    d.process_raw(pcm, full_utt=True)
    d.end_utt()
    d.set_alignment()
    d.start_utt()
    d.process_raw(pcm, full_utt=True)
    d.end_utt()
    al = d.get_alignment()
    if al is None:
        raise RuntimeError(f"{name}: pocketsphinx found no alignment")
    phones, score, frames = [], 0, 0
    for word in al:
        for ph in word:
            start, end = ph.start * FRAME_S, (ph.start + ph.duration) * FRAME_S
            name_ = ph.name if ph.name in ARPABET else "SIL"
            phones.append({"phoneme": name_, "source": ph.name, "start": round(start, 3),
                           "end": round(min(end, duration), 3)})
            score += ph.score
            frames += ph.duration
    # Contiguous from 0 to the audio's end: a gap or a tail becomes silence.
    tidy, t = [], 0.0
    for p in phones:
        if p["start"] > t + 1e-9:
            tidy.append({"phoneme": "SIL", "source": "(gap)", "start": t, "end": p["start"]})
        p["start"] = t if abs(p["start"] - t) < 1e-9 else p["start"]
        if p["end"] > p["start"]:
            if tidy and tidy[-1]["phoneme"] == "SIL" and p["phoneme"] == "SIL":
                tidy[-1]["end"] = p["end"]
            else:
                tidy.append(p)
            t = p["end"]
    if t < duration:
        if tidy and tidy[-1]["phoneme"] == "SIL":
            tidy[-1]["end"] = round(duration, 6)
        else:
            tidy.append({"phoneme": "SIL", "source": "(tail)", "start": t, "end": round(duration, 6)})
    # Free recognition with pocketsphinx's language model, for the text check.
    free = decoder()
    free.start_utt()
    free.process_raw(pcm, full_utt=True)
    free.end_utt()
    hyp = words_of(free.hyp().hypstr if free.hyp() else "")
    return {
        "format": "facecast-phonemes",
        "version": 1,
        "clip": name,
        "text": text,
        "voice": "asterisk:en_US_f_Allison",
        "source": "pocketsphinx 5.1.1 forced alignment (en-us acoustic model, CMUdict) of the "
                  "16 kHz G.722 recording",
        "duration_s": round(duration, 6),
        "last_event_end_s": round(duration, 6),
        "phonemes": tidy,
    }, {
        "prompt": name,
        "score_per_frame": score / max(1, frames),
        "free_recognition_wer": round(wer(words, hyp), 3),
        "free_recognition": " ".join(hyp),
    }


def main():
    prompts = [l.rstrip("\n").split("\t", 1) for l in (DIR / "prompts.tsv").read_text().splitlines() if l.strip()]
    checks = []
    for name, text in prompts:
        pcm = decode_g722(SOUNDS / f"{name}.g722")
        try:
            pf, check = align(name, text, pcm)
        except RuntimeError as e:
            # The search found no path through the whole text: the recording says something else.
            checks.append({"prompt": name, "aligned": False, "error": str(e)})
            print(f"{name}: not aligned ({e})", file=sys.stderr)
            continue
        pf_path = DIR / f"{name}.phonemes.json"
        pf_path.parent.mkdir(parents=True, exist_ok=True)
        pf_path.write_text(json.dumps(pf, indent=1) + "\n")
        checks.append({"aligned": True, **check})
        print(f"{name}: {len(pf['phonemes'])} phones, score/frame {check['score_per_frame']:.1f}, "
              f"free WER {check['free_recognition_wer']:.2f}", file=sys.stderr)
    summary = {
        "aligner": f"pocketsphinx {getattr(pocketsphinx, '__version__', '5.1.1')}",
        "prompts": checks,
    }
    (DIR / "alignment.json").write_text(json.dumps(summary, indent=1) + "\n")


if __name__ == "__main__":
    main()
