//! Audio files: WAV (PCM 8–32-bit integer, 32/64-bit float, A-law, µ-law; also the WAV that ffmpeg
//! and sox write to a pipe, whose sizes are unknown), FLAC, MP3 and Ogg Vorbis, all through
//! symphonia; `-` reads the same formats from standard input.

use std::io::{Read, Seek, SeekFrom};
use std::path::Path;

use symphonia::core::codecs::audio::AudioDecoderOptions;
use symphonia::core::formats::probe::Hint;
use symphonia::core::formats::{FormatOptions, TrackType};
use symphonia::core::io::{MediaSource, MediaSourceStream, ReadOnlySource};
use symphonia::core::meta::MetadataOptions;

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

/// The formats [`read_audio`] reads, as its errors name them.
pub const AUDIO_FORMATS: &str = "WAV, FLAC, MP3 and Ogg Vorbis";

/// The path [`read_audio`] takes for standard input (`ffmpeg -i talk.m4a -f wav - | facecast render -`).
pub const STDIN_PATH: &str = "-";

/// Sample rates a header may declare: 4 kHz (telephone-band speech and below that nothing a
/// voice model can hear) to 768 kHz (the highest rate audio interfaces offer). A header outside
/// it is damaged or hostile: 1 Hz made an 80 kB file 5 GB after resampling to 16 kHz.
pub const SAMPLE_RATES: std::ops::RangeInclusive<u32> = 4_000..=768_000;
/// Channel counts a header may declare (speech is mono or stereo; multichannel recordings are
/// mixed or one is chosen). 26 is the most speaker positions symphonia's WAV reader knows.
pub const CHANNELS: std::ops::RangeInclusive<usize> = 1..=26;

fn file_err(path: &Path, message: impl Into<String>) -> Error {
    Error::File {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Reads an audio file ([`AUDIO_FORMATS`]), or standard input when `path` is [`STDIN_PATH`].
///
/// Damaged input is an error naming the file and where it went wrong, never silently repaired:
/// a header outside [`SAMPLE_RATES`]/[`CHANNELS`], a packet that does not decode, a stream whose
/// rate or channel count changes, non-finite samples (a file with NaN in it is damaged, and
/// zeroing it would hide that), or no audio at all. A file is read to its end, whatever size its
/// header declares: a WAV written to a pipe cannot know its own.
pub fn read_audio(path: &Path) -> Result<AudioClip> {
    if path.as_os_str() == STDIN_PATH {
        return read_audio_from(std::io::stdin(), Path::new("standard input"));
    }
    let io = |source| Error::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut file = std::fs::File::open(path).map_err(io)?;
    check_wav_head(&read_head(&mut file).map_err(io)?, path)?;
    file.seek(SeekFrom::Start(0)).map_err(io)?;
    let mut hint = Hint::new();
    if let Some(ext) = path.extension().and_then(|e| e.to_str()) {
        hint.with_extension(ext);
    }
    decode(Box::new(file), &hint, path)
}

/// Decodes audio from any reader (a pipe, bytes in memory); `origin` names it in errors.
pub fn read_audio_from(
    mut reader: impl Read + Send + Sync + 'static,
    origin: &Path,
) -> Result<AudioClip> {
    let head = read_head(&mut reader).map_err(|source| Error::Io {
        path: origin.to_path_buf(),
        source,
    })?;
    check_wav_head(&head, origin)?;
    let source = ReadOnlySource::new(std::io::Cursor::new(head).chain(reader));
    decode(Box::new(source), &Hint::new(), origin)
}

/// How much of a file's start [`check_wav_head`] looks at.
const HEAD_BYTES: usize = 4096;

/// The first [`HEAD_BYTES`] of `r` (fewer if it ends first).
fn read_head(r: &mut impl Read) -> std::io::Result<Vec<u8>> {
    let mut head = Vec::with_capacity(HEAD_BYTES);
    r.take(HEAD_BYTES as u64).read_to_end(&mut head)?;
    Ok(head)
}

/// Checks the channel count and rate of a WAV file's `fmt ` chunk, if `head` holds one, before
/// the decoder sees them: symphonia multiplies them unchecked (a u16 overflow for 65535 channels).
fn check_wav_head(head: &[u8], path: &Path) -> Result<()> {
    if head.len() < 12 || &head[..4] != b"RIFF" || &head[8..12] != b"WAVE" {
        return Ok(());
    }
    let u16_at = |i: usize| u16::from_le_bytes([head[i], head[i + 1]]);
    let u32_at = |i: usize| u32::from_le_bytes([head[i], head[i + 1], head[i + 2], head[i + 3]]);
    let mut at = 12;
    while at + 8 <= head.len() {
        let (id, len) = (&head[at..at + 4], u32_at(at + 4) as usize);
        if id == b"fmt " {
            // After the chunk's id and length: format tag, channels, sample rate.
            if at + 16 <= head.len() {
                check_channels(path, "WAV", u16_at(at + 10) as usize)?;
                check_rate(path, "WAV", u32_at(at + 12))?;
            }
            return Ok(());
        }
        // Chunks are padded to an even length.
        at = at
            .saturating_add(8)
            .saturating_add(len)
            .saturating_add(len & 1);
    }
    Ok(())
}

fn decode(source: Box<dyn MediaSource>, hint: &Hint, path: &Path) -> Result<AudioClip> {
    let mss = MediaSourceStream::new(source, Default::default());
    let mut format = symphonia::default::get_probe()
        .probe(
            hint,
            mss,
            FormatOptions::default(),
            MetadataOptions::default(),
        )
        .map_err(|e| match e {
            // No reader recognised the first bytes.
            symphonia::core::errors::Error::Unsupported(_) => file_err(
                path,
                format!("not an audio file facecast reads ({AUDIO_FORMATS}): {e}"),
            ),
            // A reader recognised its format and then refused the header.
            e => file_err(path, format!("cannot read the file's header: {e}")),
        })?;
    let kind = format_name(format.format_info().short_name);
    let track = format
        .default_track(TrackType::Audio)
        .ok_or_else(|| file_err(path, format!("the {kind} file holds no audio track")))?;
    let track_id = track.id;
    let params = track
        .codec_params
        .as_ref()
        .and_then(|p| p.audio())
        .ok_or_else(|| file_err(path, format!("the {kind} file's track is not audio")))?
        .clone();
    // The header's sizes are checked before anything is decoded or allocated from them.
    if let Some(rate) = params.sample_rate {
        check_rate(path, kind, rate)?;
    }
    if let Some(channels) = &params.channels {
        check_channels(path, kind, channels.count())?;
    }
    let mut decoder = symphonia::default::get_codecs()
        .make_audio_decoder(
            &params,
            // FLAC carries an MD5 of its audio: its demuxer skips a damaged frame, the check sees it.
            &AudioDecoderOptions::default().verify(true),
        )
        .map_err(|e| file_err(path, format!("cannot decode the {kind} file's audio: {e}")))?;

    let mut samples: Vec<f32> = Vec::new();
    let mut packet_samples: Vec<f32> = Vec::new();
    let mut spec: Option<(u32, usize)> = None;
    let at = |samples: &Vec<f32>, spec: Option<(u32, usize)>| match spec {
        Some((rate, channels)) => (samples.len() / channels) as f64 / rate as f64,
        None => 0.0,
    };
    loop {
        let packet = match format.next_packet() {
            Ok(Some(packet)) => packet,
            Ok(None) => break,
            // A WAV written to a pipe declares no size (0xFFFFFFFF) or one past its end
            // (sox: 0x7FFFF000), so the data ends where the file does.
            Err(symphonia::core::errors::Error::IoError(e))
                if e.kind() == std::io::ErrorKind::UnexpectedEof =>
            {
                break
            }
            Err(e) => {
                return Err(file_err(
                    path,
                    format!(
                        "reading the {kind} file at {:.3} s: {e}",
                        at(&samples, spec)
                    ),
                ))
            }
        };
        if packet.track_id != track_id {
            continue;
        }
        let buffer = decoder.decode(&packet).map_err(|e| {
            file_err(
                path,
                format!("damaged {kind} audio at {:.3} s: {e}", at(&samples, spec)),
            )
        })?;
        let this = (buffer.spec().rate(), buffer.spec().channels().count());
        match spec {
            None => {
                check_rate(path, kind, this.0)?;
                check_channels(path, kind, this.1)?;
                spec = Some(this);
            }
            Some(first) if first != this => {
                return Err(file_err(
                    path,
                    format!(
                        "the {kind} stream changes from {} Hz × {} channels to {} Hz × {} \
                         channels at {:.3} s",
                        first.0,
                        first.1,
                        this.0,
                        this.1,
                        at(&samples, spec)
                    ),
                ))
            }
            Some(_) => {}
        }
        buffer.copy_to_vec_interleaved(&mut packet_samples);
        samples.extend_from_slice(&packet_samples);
    }
    let Some((sample_rate, channels)) = spec else {
        return Err(file_err(
            path,
            format!("the {kind} file holds no audio samples"),
        ));
    };
    if decoder.finalize().verify_ok == Some(false) {
        return Err(file_err(
            path,
            format!(
                "the {kind} file is damaged: the checksum in its header does not match the {:.3} s \
                 of audio that could be decoded",
                (samples.len() / channels) as f64 / sample_rate as f64
            ),
        ));
    }
    if let Some(i) = samples.iter().position(|s| !s.is_finite()) {
        return Err(file_err(
            path,
            format!(
                "sample {} of channel {} (at {:.3} s) is {}",
                i / channels,
                i % channels,
                (i / channels) as f64 / sample_rate as f64,
                samples[i]
            ),
        ));
    }
    Ok(AudioClip {
        sample_rate,
        channels,
        samples,
    })
}

/// The name users know a container by (symphonia's short names are lower case, WAV's is "wave").
fn format_name(short_name: &'static str) -> &'static str {
    match short_name {
        "wave" => "WAV",
        "flac" => "FLAC",
        "mp3" => "MP3",
        "ogg" => "Ogg",
        other => other,
    }
}

fn check_rate(path: &Path, kind: &str, rate: u32) -> Result<()> {
    if SAMPLE_RATES.contains(&rate) {
        return Ok(());
    }
    Err(file_err(
        path,
        format!(
            "the {kind} header declares a sample rate of {rate} Hz, outside the accepted {}..={} Hz",
            SAMPLE_RATES.start(),
            SAMPLE_RATES.end()
        ),
    ))
}

fn check_channels(path: &Path, kind: &str, channels: usize) -> Result<()> {
    if CHANNELS.contains(&channels) {
        return Ok(());
    }
    Err(file_err(
        path,
        format!(
            "the {kind} header declares {channels} channels, outside the accepted {}..={}",
            CHANNELS.start(),
            CHANNELS.end()
        ),
    ))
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
        let clip = read_audio(&path).unwrap();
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
        let clip = read_audio(&path).unwrap();
        assert_eq!(clip.samples, samples);
        assert_eq!(clip.sample_rate, 16_000);
        std::fs::remove_file(path).ok();
    }

    #[test]
    fn nan_sample_is_named() {
        let path = tmp("nan.wav");
        write_wav_mono(&path, &[0.0, 0.1, f32::NAN, 0.0], 16_000).unwrap();
        let err = read_audio(&path).unwrap_err().to_string();
        assert!(err.contains("sample 2 of channel 0"), "{err}");
        assert!(err.contains("NaN"), "{err}");
        std::fs::remove_file(path).ok();
    }

    #[test]
    fn garbage_and_missing_files_are_errors() {
        let path = tmp("garbage.wav");
        // A WAV cut off in its header, and bytes no reader knows.
        std::fs::write(&path, b"RIFF\x10\0\0\0WAVEnope").unwrap();
        let err = read_audio(&path).unwrap_err().to_string();
        assert!(
            err.contains("garbage.wav: cannot read the file's header"),
            "{err}"
        );
        std::fs::write(&path, b"nothing audio here, not even a header").unwrap();
        let err = read_audio(&path).unwrap_err().to_string();
        assert!(
            err.contains("garbage.wav: not an audio file facecast reads"),
            "{err}"
        );
        std::fs::remove_file(&path).ok();
        assert!(read_audio(Path::new("/nonexistent/x.wav")).is_err());
    }
}
