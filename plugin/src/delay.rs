//! The latency-compensation delay: audio leaves the plugin exactly `delay` samples after it came
//! in, so that with the host's compensation the sound heard lines up with the animation sent.

/// One ring per channel, allocated once (in `activate`) for the longest delay and block.
pub struct DelayLine {
    rings: Vec<Vec<f32>>,
    write: usize,
    delay: usize,
    max_delay: usize,
}

impl DelayLine {
    /// Room for delays up to `max_delay` samples with blocks up to `max_block` samples.
    pub fn new(channels: usize, max_delay: usize, max_block: usize) -> Self {
        let len = max_delay + max_block.max(1);
        Self {
            rings: (0..channels).map(|_| vec![0.0; len]).collect(),
            write: 0,
            delay: 0,
            max_delay,
        }
    }

    #[cfg(test)]
    pub fn delay(&self) -> usize {
        self.delay
    }

    /// Changes the delay (clamped to the maximum it was built for); no allocation.
    pub fn set_delay(&mut self, delay: usize) {
        self.delay = delay.min(self.max_delay);
    }

    /// Silence in every ring (a new stream: nothing from before a reset comes out).
    pub fn clear(&mut self) {
        for r in &mut self.rings {
            r.fill(0.0);
        }
    }

    /// Delays `channels` in place. Blocks longer than the `max_block` it was built for are
    /// processed in pieces, so any block size works.
    pub fn process(&mut self, channels: &mut [&mut [f32]]) {
        let Some(n) = channels.first().map(|c| c.len()) else {
            return;
        };
        let Some(len) = self.rings.first().map(|r| r.len()) else {
            return;
        };
        let piece = len - self.max_delay;
        let mut from = 0;
        while from < n {
            let m = piece.min(n - from);
            for (ch, ring) in channels.iter_mut().zip(&mut self.rings) {
                let block = &mut ch[from..from + m];
                // Write first, then read `delay` behind: with delay < m the read covers fresh input.
                copy_in(ring, self.write, block);
                let read = (self.write + len - self.delay) % len;
                copy_out(ring, read, block);
            }
            self.write = (self.write + m) % len;
            from += m;
        }
    }
}

fn copy_in(ring: &mut [f32], at: usize, x: &[f32]) {
    let first = (ring.len() - at).min(x.len());
    ring[at..at + first].copy_from_slice(&x[..first]);
    ring[..x.len() - first].copy_from_slice(&x[first..]);
}

fn copy_out(ring: &[f32], at: usize, y: &mut [f32]) {
    let first = (ring.len() - at).min(y.len());
    y[..first].copy_from_slice(&ring[at..at + first]);
    let rest = y.len() - first;
    y[first..].copy_from_slice(&ring[..rest]);
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(delay: usize, max_block: usize, blocks: &[usize]) {
        let mut d = DelayLine::new(2, 1000, max_block);
        d.set_delay(delay);
        let total: usize = blocks.iter().sum();
        let input: Vec<f32> = (0..total).map(|i| (i + 1) as f32).collect();
        let mut out = Vec::new();
        let mut at = 0;
        for &b in blocks {
            let mut l = input[at..at + b].to_vec();
            let mut r: Vec<f32> = l.iter().map(|x| -x).collect();
            d.process(&mut [&mut l, &mut r]);
            assert!(l.iter().zip(&r).all(|(a, b)| *a == -*b));
            out.extend(l);
            at += b;
        }
        for (i, y) in out.iter().enumerate() {
            let want = if i < delay { 0.0 } else { input[i - delay] };
            assert_eq!(*y, want, "sample {i}, delay {delay}, blocks {blocks:?}");
        }
    }

    #[test]
    fn delays_exactly_whatever_the_blocks() {
        for delay in [0, 1, 7, 512, 999, 1000] {
            run(
                delay,
                64,
                &[1, 64, 3, 17, 64, 64, 5, 64, 64, 64, 64, 64, 64, 64, 64, 64],
            );
            run(delay, 8, &[8, 300, 1, 2000, 9]);
            run(delay, 4096, &[4096, 1, 4096, 333]);
        }
    }

    #[test]
    fn delay_is_clamped_to_what_was_allocated() {
        let mut d = DelayLine::new(1, 10, 4);
        d.set_delay(50);
        assert_eq!(d.delay(), 10);
    }
}
