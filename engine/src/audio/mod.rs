//! Audio in: files, channel selection, resampling to the models' 16 kHz, and sanitising live samples.
//!
//! Everything here runs off the real-time thread except [`sanitize`], which is allocation-free.

mod file;
#[cfg(feature = "live")]
pub mod live;
mod mix;
mod noise;
mod resample;
mod sanitize;

pub use file::{
    read_audio, read_audio_from, write_wav_mono, AudioClip, AUDIO_FORMATS, CHANNELS, SAMPLE_RATES,
    STDIN_PATH,
};
pub use mix::{to_mono, ChannelSelect};
pub use noise::pink_noise;
pub use resample::{resample_offline, StreamResampler};
pub use sanitize::{sanitize, SanitizeStats};

/// Reads an audio file ([`read_audio`]) and returns it as mono samples at the model clock's rate (16 kHz), ready for the models.
pub fn load_for_model(path: &std::path::Path, channels: ChannelSelect) -> crate::Result<Vec<f32>> {
    let clip = read_audio(path)?;
    let mono = to_mono(&clip, channels)?;
    resample_offline(
        &mono,
        clip.sample_rate,
        facecast_protocol::clock::SAMPLE_RATE,
    )
}
