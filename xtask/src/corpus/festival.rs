//! festival, run as `festival --batch` on a generated Scheme script: each utterance is
//! synthesised, its wave saved, and its Segment relation (phone names and end times, which the
//! waveform generator itself followed) written next to it. One process per batch, because loading
//! a voice costs far more than synthesising a sentence.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};

use super::audio;
use super::espeak::Synthesis;
use super::phonemes::{self, Segment};

/// festival voices facecast uses, with the Debian package that brings each.
pub const VOICES: [(&str, &str); 3] = [
    ("kal_diphone", "festvox-kallpc16k"),
    ("ked_diphone", "festvox-kdlpc16k"),
    ("cmu_us_slt_arctic_hts", "festvox-us-slt-hts"),
];

/// One utterance of a batch.
#[derive(Clone, Debug)]
pub struct Job {
    pub voice: String,
    pub text: String,
    /// Speaking-rate factor (>1 slower): `Duration_Stretch` for diphone voices, hts_engine's
    /// `-r` (its reciprocal) for HTS voices.
    pub stretch: f64,
    /// Pitch: target F0 mean in Hz for diphone voices; ignored for HTS (see `semitones`).
    pub f0_mean: f64,
    pub f0_std: f64,
    /// HTS pitch shift in semitones (`-fm`).
    pub semitones: f64,
}

fn scheme_string(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        if c == '"' || c == '\\' {
            out.push('\\');
        }
        out.push(c);
    }
    out.push('"');
    out
}

/// The batch script: for job `i`, writes `i.wav` and `i.seg` ("name end" lines) into `dir`.
pub fn script(jobs: &[Job], dir: &Path) -> Result<String> {
    let mut s = String::from(
        "(define (facecast-dump utt path)\n  (let ((fd (fopen path \"w\")))\n    (mapcar (lambda (seg) (format fd \"%s %f\\n\" (item.name seg) (item.feat seg \"end\")))\n            (utt.relation.items utt 'Segment))\n    (fclose fd)))\n",
    );
    for (i, job) in jobs.iter().enumerate() {
        if !VOICES.iter().any(|(v, _)| *v == job.voice) {
            bail!("unknown festival voice `{}`", job.voice);
        }
        let wav = dir.join(format!("{i}.wav"));
        let seg = dir.join(format!("{i}.seg"));
        let path = |p: &PathBuf| -> Result<String> {
            p.to_str()
                .map(scheme_string)
                .with_context(|| format!("path {} is not UTF-8", p.display()))
        };
        writeln!(s, "(voice_{})", job.voice)?;
        if job.voice.ends_with("_hts") {
            writeln!(s, "(Parameter.set 'Duration_Stretch 1.0)")?;
            writeln!(
                s,
                "(set! hts_engine_params (append {}::hts_engine_params (list (list \"-r\" {:.4}) (list \"-fm\" {:.3}))))",
                job.voice,
                1.0 / job.stretch,
                job.semitones
            )?;
        } else {
            writeln!(s, "(Parameter.set 'Duration_Stretch {:.4})", job.stretch)?;
            writeln!(
                s,
                "(set! int_lr_params '((target_f0_mean {:.2}) (target_f0_std {:.2}) (model_f0_mean 170) (model_f0_std 34)))",
                job.f0_mean, job.f0_std
            )?;
        }
        writeln!(s, "(set! utt (SynthText {}))", scheme_string(&job.text))?;
        writeln!(s, "(utt.save.wave utt {} 'riff)", path(&wav)?)?;
        writeln!(s, "(facecast-dump utt {})", path(&seg)?)?;
    }
    Ok(s)
}

/// Parses a dump: one "name end_seconds" line per segment.
pub fn parse_segments(text: &str) -> Result<Vec<Segment>> {
    let mut out = Vec::new();
    let mut start = 0.0;
    for (n, line) in text.lines().enumerate() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let (name, end) = line
            .split_once(' ')
            .with_context(|| format!("segment line {}: `{line}`", n + 1))?;
        let end: f64 = end
            .trim()
            .parse()
            .with_context(|| format!("segment line {}: end time `{end}`", n + 1))?;
        if !end.is_finite() || end < start {
            bail!("segment line {}: end {end} before start {start}", n + 1);
        }
        out.push(Segment {
            phoneme: phonemes::from_festival(name)?,
            source: name.to_string(),
            start,
            end,
        });
        start = end;
    }
    let out = phonemes::tidy(out);
    phonemes::check_timeline(&out)?;
    Ok(out)
}

/// Runs one batch in `dir` (which must exist) and returns the syntheses in job order.
pub fn synthesize_batch(jobs: &[Job], dir: &Path) -> Result<Vec<Synthesis>> {
    if jobs.is_empty() {
        return Ok(Vec::new());
    }
    let script_path = dir.join("batch.scm");
    std::fs::write(&script_path, script(jobs, dir)?)
        .with_context(|| format!("writing {}", script_path.display()))?;
    let output = Command::new("festival")
        .arg("--batch")
        .arg(&script_path)
        .output()
        .context("running festival (install the Debian packages `festival festvox-kallpc16k festvox-kdlpc16k festvox-us-slt-hts`)")?;
    if !output.status.success() {
        bail!(
            "festival failed ({}): {}",
            output.status,
            String::from_utf8_lossy(&output.stderr)
        );
    }
    let mut out = Vec::with_capacity(jobs.len());
    for (i, job) in jobs.iter().enumerate() {
        let wav = dir.join(format!("{i}.wav"));
        let seg = dir.join(format!("{i}.seg"));
        let (samples, sample_rate) = audio::read_wav_mono(&wav).with_context(|| {
            format!(
                "festival wrote no usable wave for {:?} with {} (stderr: {})",
                job.text,
                job.voice,
                String::from_utf8_lossy(&output.stderr)
            )
        })?;
        let text =
            std::fs::read_to_string(&seg).with_context(|| format!("reading {}", seg.display()))?;
        let segments = parse_segments(&text).with_context(|| format!("in {}", seg.display()))?;
        let last_event_end = segments.last().map_or(0.0, |s| s.end);
        out.push(Synthesis {
            samples,
            sample_rate,
            segments,
            last_event_end,
            echo_tail: 0.0,
        });
        let _ = std::fs::remove_file(&wav);
        let _ = std::fs::remove_file(&seg);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::corpus::phonemes::Phoneme;

    #[test]
    fn parses_a_segment_dump() {
        let s = parse_segments("pau 0.24\np 0.368452\naa 0.5\nem 0.6\npau 0.8\n").unwrap();
        let p: Vec<_> = s.iter().map(|s| s.phoneme).collect();
        assert_eq!(
            p,
            vec![
                Phoneme::SIL,
                Phoneme::P,
                Phoneme::AA,
                Phoneme::M,
                Phoneme::SIL
            ]
        );
        assert_eq!(s[1].start, 0.24);
        assert_eq!(s[4].end, 0.8);
        assert!(parse_segments("pau 0.5\np 0.4\n").is_err());
        assert!(parse_segments("pau x\n").is_err());
        assert!(parse_segments("zz 0.1\n").is_err());
    }

    #[test]
    fn script_escapes_text_and_sets_voice_parameters() {
        let jobs = vec![
            Job {
                voice: "kal_diphone".into(),
                text: "Say \"hi\"".into(),
                stretch: 1.1,
                f0_mean: 110.0,
                f0_std: 15.0,
                semitones: 0.0,
            },
            Job {
                voice: "cmu_us_slt_arctic_hts".into(),
                text: "Bob".into(),
                stretch: 0.8,
                f0_mean: 0.0,
                f0_std: 0.0,
                semitones: -2.0,
            },
        ];
        let s = script(&jobs, Path::new("/tmp/x")).unwrap();
        assert!(s.contains("(SynthText \"Say \\\"hi\\\"\")"), "{s}");
        assert!(s.contains("(Parameter.set 'Duration_Stretch 1.1000)"));
        assert!(s.contains("(target_f0_mean 110.00)"));
        assert!(s.contains("(list \"-r\" 1.2500) (list \"-fm\" -2.000)"));
        let mut bad = jobs[0].clone();
        bad.voice = "nope".into();
        assert!(script(&[bad], Path::new("/tmp")).is_err());
    }
}
