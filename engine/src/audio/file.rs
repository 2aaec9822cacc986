//! WAV files (PCM 8/16/24/32-bit integer and 32-bit float) through hound.

use std::path::Path;

use crate::{Error, Result};

/// Decoded audio, samples interleaved by channel, scaled to [-1, 1].
#[derive(Debug, Clone, PartialEq)]
pub struct AudioClip {
    /// Sampling rate, Hz.
    pub sample_rate: u32,
    /// Channels per frame (interleaved in `samples`).
    pub channels: usize,
    /// `frames × channels` samples, frame-major.
    pub samples: Vec<f32>,
}

impl AudioClip {
    /// Number of frames (samples per channel).
    pub fn frames(&self) -> usize {
        self.samples.len() / self.channels.max(1)
    }

    /// Length in seconds.
    pub fn duration_s(&self) -> f64 {
        self.frames() as f64 / self.sample_rate as f64
    }
}

/// Sample rates a WAV header may declare: 4 kHz (telephone-band speech and below that nothing a
/// voice model can hear) to 768 kHz (the highest rate audio interfaces offer). A header outside
/// it is damaged or hostile: 1 Hz made an 80 kB file 5 GB after resampling to 16 kHz.
pub const WAV_SAMPLE_RATES: std::ops::RangeInclusive<u32> = 4_000..=768_000;
/// Channel counts a WAV header may declare (speech is mono or stereo; multichannel recordings of
/// up to 64 channels are mixed or one is chosen).
pub const WAV_CHANNELS: std::ops::RangeInclusive<u16> = 1..=64;

fn file_err(path: &Path, message: impl Into<String>) -> Error {
    Error::File {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Reads a WAV file. Non-finite float samples are an error naming their position, since a file with
/// NaN in it is damaged and silently zeroing it would hide that.
pub fn read_wav(path: &Path) -> Result<AudioClip> {
    let reader = hound::WavReader::open(path)
        .map_err(|e| file_err(path, format!("not a readable WAV file: {e}")))?;
    let spec = reader.spec();
    if !WAV_CHANNELS.contains(&spec.channels) {
        return Err(file_err(
            path,
            format!(
                "WAV header declares {} channels, outside the accepted {}..={}",
                spec.channels,
                WAV_CHANNELS.start(),
                WAV_CHANNELS.end()
            ),
        ));
    }
    if !WAV_SAMPLE_RATES.contains(&spec.sample_rate) {
        return Err(file_err(
            path,
            format!(
                "WAV header declares a sample rate of {} Hz, outside the accepted {}..={} Hz",
                spec.sample_rate,
                WAV_SAMPLE_RATES.start(),
                WAV_SAMPLE_RATES.end()
            ),
        ));
    }
    let channels = spec.channels as usize;
    let samples: Vec<f32> = match (spec.sample_format, spec.bits_per_sample) {
        (hound::SampleFormat::Float, 32) => reader
            .into_samples::<f32>()
            .collect::<std::result::Result<_, _>>()
            .map_err(|e| file_err(path, format!("reading samples: {e}")))?,
        (hound::SampleFormat::Int, bits @ 1..=32) => {
            let scale = 1.0 / (1u64 << (bits - 1)) as f32;
            reader
                .into_samples::<i32>()
                .map(|s| s.map(|v| v as f32 * scale))
                .collect::<std::result::Result<_, _>>()
                .map_err(|e| file_err(path, format!("reading samples: {e}")))?
        }
        (format, bits) => {
            return Err(file_err(
                path,
                format!("unsupported WAV sample format {format:?} with {bits} bits"),
            ))
        }
    };
    if let Some(i) = samples.iter().position(|s| !s.is_finite()) {
        return Err(file_err(
            path,
            format!(
                "sample {} of channel {} (at {:.3} s) is {}",
                i / channels,
                i % channels,
                (i / channels) as f64 / spec.sample_rate as f64,
                samples[i]
            ),
        ));
    }
    if !samples.len().is_multiple_of(channels) {
        return Err(file_err(path, "the file ends in the middle of a frame"));
    }
    Ok(AudioClip {
        sample_rate: spec.sample_rate,
        channels,
        samples,
    })
}

/// Writes mono f32 samples as a 32-bit float WAV file.
pub fn write_wav_mono(path: &Path, samples: &[f32], sample_rate: u32) -> Result<()> {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate,
        bits_per_sample: 32,
        sample_format: hound::SampleFormat::Float,
    };
    let io = |e: hound::Error| file_err(path, format!("writing WAV: {e}"));
    let mut writer = hound::WavWriter::create(path, spec).map_err(io)?;
    for &s in samples {
        writer.write_sample(s).map_err(io)?;
    }
    writer.finalize().map_err(io)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("facecast-audio-{}-{name}", std::process::id()))
    }

    #[test]
    fn int16_stereo_is_scaled_and_interleaved() {
        let path = tmp("s16.wav");
        let spec = hound::WavSpec {
            channels: 2,
            sample_rate: 44_100,
            bits_per_sample: 16,
            sample_format: hound::SampleFormat::Int,
        };
        let mut w = hound::WavWriter::create(&path, spec).unwrap();
        for v in [i16::MIN, i16::MAX, 0, 16384] {
            w.write_sample(v).unwrap();
        }
        w.finalize().unwrap();
        let clip = read_wav(&path).unwrap();
        assert_eq!(clip.channels, 2);
        assert_eq!(clip.frames(), 2);
        assert_eq!(clip.samples[0], -1.0);
        assert!((clip.samples[1] - 32767.0 / 32768.0).abs() < 1e-7);
        assert_eq!(clip.samples[3], 0.5);
        std::fs::remove_file(path).ok();
    }

    #[test]
    fn float_round_trip_is_exact() {
        let path = tmp("f32.wav");
        let samples: Vec<f32> = (0..1000).map(|i| (i as f32 * 0.01).sin() * 0.9).collect();
        write_wav_mono(&path, &samples, 16_000).unwrap();
        let clip = read_wav(&path).unwrap();
        assert_eq!(clip.samples, samples);
        assert_eq!(clip.sample_rate, 16_000);
        std::fs::remove_file(path).ok();
    }

    #[test]
    fn nan_sample_is_named() {
        let path = tmp("nan.wav");
        write_wav_mono(&path, &[0.0, 0.1, f32::NAN, 0.0], 16_000).unwrap();
        let err = read_wav(&path).unwrap_err().to_string();
        assert!(err.contains("sample 2 of channel 0"), "{err}");
        assert!(err.contains("NaN"), "{err}");
        std::fs::remove_file(path).ok();
    }

    #[test]
    fn garbage_and_missing_files_are_errors() {
        let path = tmp("garbage.wav");
        std::fs::write(&path, b"RIFF\x10\0\0\0WAVEnope").unwrap();
        let err = read_wav(&path).unwrap_err().to_string();
        assert!(err.contains("not a readable WAV file"), "{err}");
        std::fs::remove_file(&path).ok();
        assert!(read_wav(Path::new("/nonexistent/x.wav")).is_err());
    }
}
