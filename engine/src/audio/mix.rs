//! Turning any channel count into the one channel the models hear.

use super::AudioClip;
use crate::{Error, Result};

/// Which input channel(s) to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ChannelSelect {
    /// Average of all channels.
    #[default]
    Downmix,
    /// One channel, counted from 0.
    Channel(usize),
}

impl std::str::FromStr for ChannelSelect {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        if s.eq_ignore_ascii_case("mix") || s.eq_ignore_ascii_case("downmix") {
            return Ok(Self::Downmix);
        }
        s.parse::<usize>().map(Self::Channel).map_err(|_| {
            Error::InvalidInput(format!(
                "channel `{s}`: expected `mix` or a channel number counted from 0"
            ))
        })
    }
}

/// Mono samples from an interleaved clip.
pub fn to_mono(clip: &AudioClip, select: ChannelSelect) -> Result<Vec<f32>> {
    let n = clip.channels;
    match select {
        ChannelSelect::Channel(c) if c >= n => Err(Error::InvalidInput(format!(
            "channel {c} requested, but the audio has {n} channel(s) (0..{})",
            n.saturating_sub(1)
        ))),
        ChannelSelect::Channel(c) => Ok(clip.samples.iter().skip(c).step_by(n).copied().collect()),
        ChannelSelect::Downmix if n == 1 => Ok(clip.samples.clone()),
        ChannelSelect::Downmix => {
            let inv = 1.0 / n as f32;
            Ok(clip
                .samples
                .chunks_exact(n)
                .map(|f| f.iter().sum::<f32>() * inv)
                .collect())
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stereo() -> AudioClip {
        AudioClip {
            sample_rate: 48_000,
            channels: 2,
            samples: vec![1.0, 0.0, 0.5, -0.5, 0.25, 0.75],
        }
    }

    #[test]
    fn downmix_averages() {
        assert_eq!(
            to_mono(&stereo(), ChannelSelect::Downmix).unwrap(),
            vec![0.5, 0.0, 0.5]
        );
    }

    #[test]
    fn channel_selects() {
        assert_eq!(
            to_mono(&stereo(), ChannelSelect::Channel(1)).unwrap(),
            vec![0.0, -0.5, 0.75]
        );
        let err = to_mono(&stereo(), ChannelSelect::Channel(2)).unwrap_err();
        assert!(err.to_string().contains("has 2 channel"));
    }

    #[test]
    fn parses() {
        assert_eq!(
            "mix".parse::<ChannelSelect>().unwrap(),
            ChannelSelect::Downmix
        );
        assert_eq!(
            "3".parse::<ChannelSelect>().unwrap(),
            ChannelSelect::Channel(3)
        );
        assert!("left".parse::<ChannelSelect>().is_err());
    }
}
