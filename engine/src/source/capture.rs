//! The capture side of a ring: what an audio callback (a device's, or a file fed at real-time
//! pace) does with a block. Allocation-free, lock-free, and independent of any audio backend.

use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use crate::audio::{sanitize, ChannelSelect};

/// Counters shared with the callback (atomics only).
#[derive(Debug, Default)]
pub struct LiveCounters {
    pub(crate) frames: AtomicU64,
    /// Frames the ring had no room for.
    pub dropped: AtomicU64,
    /// Samples repaired: NaN, infinite or subnormal, replaced by 0.
    pub non_finite: AtomicU64,
    pub(crate) clipped: AtomicU64,
    pub(crate) callbacks: AtomicU64,
    /// Set when the device reports that it is gone; the message is in [`LiveInput::failure`].
    pub lost: AtomicBool,
}

/// Mixes or selects the channel of an interleaved block, repairs bad samples and hands the result
/// to the ring; what does not fit is counted as dropped. `to_f32` converts one sample.
pub fn push_block<T: Copy>(
    data: &[T],
    channels: usize,
    select: ChannelSelect,
    producer: &mut rtrb::Producer<f32>,
    counters: &LiveCounters,
    to_f32: impl Fn(T) -> f32,
) {
    let frames = data.len() / channels;
    counters.callbacks.fetch_add(1, Ordering::Relaxed);
    counters.frames.fetch_add(frames as u64, Ordering::Relaxed);
    let room = producer.slots().min(frames);
    if room < frames {
        counters
            .dropped
            .fetch_add((frames - room) as u64, Ordering::Relaxed);
    }
    if room == 0 {
        return;
    }
    let Ok(mut chunk) = producer.write_chunk(room) else {
        return;
    };
    let inv = 1.0 / channels as f32;
    let (a, b) = chunk.as_mut_slices();
    let mut frames_in = data.chunks_exact(channels);
    for slot in a.iter_mut().chain(b.iter_mut()) {
        let Some(f) = frames_in.next() else { break };
        *slot = match select {
            ChannelSelect::Channel(c) => to_f32(f[c]),
            ChannelSelect::Downmix => f.iter().map(|&s| to_f32(s)).sum::<f32>() * inv,
        };
    }
    let st = sanitize(a);
    let st2 = sanitize(b);
    chunk.commit_all();
    let bad = st.non_finite + st2.non_finite + st.subnormal + st2.subnormal;
    if bad > 0 {
        counters.non_finite.fetch_add(bad, Ordering::Relaxed);
    }
    if st.clipped + st2.clipped > 0 {
        counters
            .clipped
            .fetch_add(st.clipped + st2.clipped, Ordering::Relaxed);
    }
}
