//! The audio callback path must never allocate: a counting global allocator proves it.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::Ordering;

#[cfg(feature = "live")]
use facecast_engine::audio::live::push_block;
use facecast_engine::audio::{sanitize, ChannelSelect};
use facecast_engine::source::capture::{self, LiveCounters};

struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        let _ = ALLOCS.try_with(|a| a.set(a.get() + 1));
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
        let _ = ALLOCS.try_with(|a| a.set(a.get() + 1));
        unsafe { System.realloc(p, l, n) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_in(f: impl FnOnce()) -> u64 {
    let before = ALLOCS.with(|a| a.get());
    f();
    ALLOCS.with(|a| a.get()) - before
}

#[test]
fn the_counter_sees_allocations() {
    // Guards against a counter that never counts.
    let n = allocations_in(|| {
        let v: Vec<u8> = Vec::with_capacity(std::hint::black_box(64));
        std::hint::black_box(v);
    });
    assert!(n >= 1);
}

/// The device callback (cpal's sample conversion around the ring hand-over).
#[cfg(feature = "live")]
#[test]
fn capture_callback_never_allocates() {
    let (mut producer, mut consumer) = rtrb::RingBuffer::<f32>::new(4096);
    let counters = LiveCounters::default();
    let stereo_f32: Vec<f32> = (0..1024).map(|i| ((i as f32) * 0.01).sin()).collect();
    let mut bad = stereo_f32.clone();
    bad[7] = f32::NAN;
    bad[9] = 3.0;
    let mono_i16: Vec<i16> = (0..512)
        .map(|i| (i * 37 % 65_536 - 32_768) as i16)
        .collect();
    let n = allocations_in(|| {
        for round in 0..200 {
            push_block(
                &stereo_f32,
                2,
                ChannelSelect::Downmix,
                &mut producer,
                &counters,
            );
            push_block(&bad, 2, ChannelSelect::Channel(1), &mut producer, &counters);
            push_block(
                &mono_i16,
                1,
                ChannelSelect::Downmix,
                &mut producer,
                &counters,
            );
            if round % 3 == 0 {
                // The worker drains only sometimes, so the ring also runs full (drop path).
                while consumer.pop().is_ok() {}
            }
        }
    });
    assert_eq!(n, 0, "the capture callback allocated {n} times");
    assert!(
        counters.dropped.load(Ordering::Relaxed) > 0,
        "drop path not exercised"
    );
    assert!(counters.non_finite.load(Ordering::Relaxed) > 0);
}

/// The backend-independent hand-over, as a paced file's feeder and the device callback run it.
#[test]
fn ring_hand_over_never_allocates() {
    let (mut producer, mut consumer) = rtrb::RingBuffer::<f32>::new(2048);
    let counters = LiveCounters::default();
    let mut block: Vec<f32> = (0..256).map(|i| ((i as f32) * 0.01).sin()).collect();
    block[3] = f32::INFINITY;
    let n = allocations_in(|| {
        for round in 0..400 {
            capture::push_block(
                &block,
                1,
                ChannelSelect::Downmix,
                &mut producer,
                &counters,
                |s| s,
            );
            // Drained every tenth block only: the ring also runs full (drop path).
            if round % 10 == 0 {
                while consumer.pop().is_ok() {}
            }
        }
    });
    assert_eq!(n, 0, "the ring hand-over allocated {n} times");
    assert!(
        counters.dropped.load(Ordering::Relaxed) > 0,
        "drop path not exercised"
    );
    assert!(counters.non_finite.load(Ordering::Relaxed) > 0);
}

#[test]
fn sanitize_never_allocates() {
    let mut x: Vec<f32> = vec![f32::NAN, 1e-41, 2.0, 0.5, f32::NEG_INFINITY];
    let n = allocations_in(|| {
        for _ in 0..1000 {
            std::hint::black_box(sanitize(&mut x));
        }
    });
    assert_eq!(n, 0);
}
