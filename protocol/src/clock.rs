//! The model clock, defined once for every crate: the models hear audio at [`SAMPLE_RATE`] and
//! move at [`FPS`]. Frame `k` covers the audio `[k/FPS, (k+1)/FPS)` seconds, i.e. from sample
//! [`sample_of_frame`]`(k)`.

/// Audio samples per second the models consume (mono).
pub const SAMPLE_RATE: u32 = 16_000;

/// Motion frames per second of every facecast stream, recording and dataset.
pub const FPS: u32 = 30;

/// Stream time in seconds of frame `index`.
pub fn frame_time(index: u64) -> f64 {
    index as f64 / FPS as f64
}

/// First model-rate sample of frame `k`.
pub fn sample_of_frame(k: u64) -> u64 {
    k * SAMPLE_RATE as u64 / FPS as u64
}

/// Number of frames needed to cover `samples` model-rate samples: every frame whose start lies
/// before the last sample, so the animation runs from the first sample to the last.
pub fn frames_for_samples(samples: u64) -> u64 {
    (samples * FPS as u64).div_ceil(SAMPLE_RATE as u64)
}

/// Model-rate samples from the start of the stream to `seconds`, rounded down.
pub fn samples_at(seconds: f64) -> u64 {
    (seconds.max(0.0) * SAMPLE_RATE as f64) as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_and_samples_share_one_grid() {
        assert_eq!(sample_of_frame(0), 0);
        assert_eq!(sample_of_frame(3), 1600);
        assert_eq!(sample_of_frame(30), 16_000);
        // Frame 1 starts at sample 533: 533 samples need one frame, 534 need two.
        assert_eq!(frames_for_samples(0), 0);
        assert_eq!(frames_for_samples(1), 1);
        assert_eq!(frames_for_samples(16_001), 31);
        assert_eq!(frames_for_samples(533), 1);
        assert_eq!(frames_for_samples(534), 2);
        assert_eq!(frames_for_samples(16_000), 30);
        assert_eq!(frame_time(45), 1.5);
        assert_eq!(samples_at(0.5), 8000);
        assert_eq!(samples_at(-1.0), 0);
    }
}
