//! The audio formats users have: FLAC, MP3, Ogg Vorbis, and the WAV that ffmpeg and sox write to a
//! pipe, all compared with the 16-bit WAV they were made from (`scripts/audio_fixtures.sh`).

use std::path::{Path, PathBuf};

use facecast_engine::audio::{read_audio, read_audio_from, AudioClip, AUDIO_FORMATS};

fn data(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/audio")
        .join(name)
}

fn reference() -> AudioClip {
    let clip = read_audio(&data("speech.wav")).unwrap();
    assert_eq!(
        (clip.sample_rate, clip.channels, clip.frames()),
        (16_000, 1, 24_000)
    );
    clip
}

/// RMS per 10 ms, the shape of speech a lossy codec keeps.
fn envelope(samples: &[f32]) -> Vec<f64> {
    samples
        .chunks(160)
        .map(|c| (c.iter().map(|&s| (s as f64).powi(2)).sum::<f64>() / c.len() as f64).sqrt())
        .collect()
}

/// Best Pearson correlation of two envelopes over lags of up to ±100 ms (codec delay).
fn envelope_match(a: &[f32], b: &[f32]) -> f64 {
    let (ea, eb) = (envelope(a), envelope(b));
    (-10i64..=10)
        .map(|lag| {
            let pairs: Vec<(f64, f64)> = (0..ea.len() as i64)
                .filter_map(|i| {
                    let j = i + lag;
                    (j >= 0 && (j as usize) < eb.len()).then(|| (ea[i as usize], eb[j as usize]))
                })
                .collect();
            let n = pairs.len() as f64;
            let (ma, mb) = (
                pairs.iter().map(|p| p.0).sum::<f64>() / n,
                pairs.iter().map(|p| p.1).sum::<f64>() / n,
            );
            let cov: f64 = pairs.iter().map(|p| (p.0 - ma) * (p.1 - mb)).sum();
            let va: f64 = pairs.iter().map(|p| (p.0 - ma).powi(2)).sum();
            let vb: f64 = pairs.iter().map(|p| (p.1 - mb).powi(2)).sum();
            cov / (va * vb).sqrt()
        })
        .fold(f64::MIN, f64::max)
}

#[test]
fn flac_and_pipe_written_wavs_are_sample_exact() {
    let want = reference();
    // ffmpeg to a pipe: RIFF and data sizes 0xFFFFFFFF; sox from a pipe: 0x7FFFF000, past the end.
    for name in [
        "speech.flac",
        "speech-ffmpeg-pipe.wav",
        "speech-sox-pipe.wav",
    ] {
        let got = read_audio(&data(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(got, want, "{name}");
    }
}

#[test]
fn mp3_and_ogg_vorbis_decode_to_the_same_speech() {
    let want = reference();
    for name in ["speech.mp3", "speech.ogg"] {
        let got = read_audio(&data(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!((got.sample_rate, got.channels), (16_000, 1), "{name}");
        // Encoder delay and padding, at most one 1152-sample MP3 frame and its decoder delay each way.
        let diff = got.frames().abs_diff(want.frames());
        assert!(
            diff <= 2 * 1152 + 529,
            "{name}: {} frames, want {}",
            got.frames(),
            want.frames()
        );
        let r = envelope_match(&got.samples, &want.samples);
        assert!(r > 0.95, "{name}: envelope correlation {r:.3}");
        assert!(
            got.samples.iter().all(|s| s.is_finite() && s.abs() <= 1.5),
            "{name}"
        );
    }
}

#[test]
fn a_pipe_is_read_to_its_end() {
    let bytes = std::fs::read(data("speech-ffmpeg-pipe.wav")).unwrap();
    let got = read_audio_from(std::io::Cursor::new(bytes), Path::new("pipe")).unwrap();
    assert_eq!(got, reference());
    // Through a reader that cannot seek, in small reads, as a pipe delivers them.
    struct Trickle(std::io::Cursor<Vec<u8>>);
    impl std::io::Read for Trickle {
        fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
            let n = buf.len().min(517);
            self.0.read(&mut buf[..n])
        }
    }
    let bytes = std::fs::read(data("speech-sox-pipe.wav")).unwrap();
    let got = read_audio_from(Trickle(std::io::Cursor::new(bytes)), Path::new("pipe")).unwrap();
    assert_eq!(got, reference());
}

#[test]
fn unknown_and_damaged_files_name_the_formats_and_the_place() {
    let dir = std::env::temp_dir().join(format!("facecast-audio-formats-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // An AAC/M4A or any other container: the error lists what is read.
    let p = dir.join("talk.m4a");
    std::fs::write(&p, b"\0\0\0\x20ftypM4A \0\0\0\0M4A mp42isom\0\0\0\0").unwrap();
    let e = read_audio(&p).unwrap_err().to_string();
    assert!(e.contains("talk.m4a"), "{e}");
    assert!(
        e.contains(&format!(
            "not an audio file facecast reads ({AUDIO_FORMATS})"
        )),
        "{e}"
    );
    assert_eq!(AUDIO_FORMATS, "WAV, FLAC, MP3 and Ogg Vorbis");
    // An empty file and an empty pipe.
    let p = dir.join("empty.wav");
    std::fs::write(&p, b"").unwrap();
    let e = read_audio(&p).unwrap_err().to_string();
    assert!(
        e.contains("empty.wav") && e.contains("not an audio file"),
        "{e}"
    );
    // A WAV header with no samples after it.
    let mut head = std::fs::read(data("speech-ffmpeg-pipe.wav")).unwrap();
    head.truncate(44);
    let p = dir.join("header-only.wav");
    std::fs::write(&p, &head).unwrap();
    let e = read_audio(&p).unwrap_err().to_string();
    assert!(
        e.contains("header-only.wav") && e.contains("holds no audio samples"),
        "{e}"
    );
    // FLAC with damaged frames (its reader skips them): the checksum names the damage.
    let mut flac = std::fs::read(data("speech.flac")).unwrap();
    let mid = flac.len() / 2;
    for b in &mut flac[mid..mid + 400] {
        *b ^= 0x5a;
    }
    let p = dir.join("damaged.flac");
    std::fs::write(&p, &flac).unwrap();
    match read_audio(&p) {
        Err(e) => {
            let e = e.to_string();
            assert!(
                e.contains("damaged.flac") && e.contains("FLAC file is damaged"),
                "{e}"
            );
        }
        Ok(clip) => panic!("damaged FLAC read as {} frames", clip.frames()),
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
