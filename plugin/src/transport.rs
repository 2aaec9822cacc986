//! Follows the host's transport from block to block and says when the animation stream must start
//! again: play, stop, and jumps (a position that does not follow from the last block).

/// What changed at the start of a block.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Edge {
    None,
    /// Playback started at this host position (samples), when the host says.
    Started(Option<i64>),
    /// Playback jumped (loop, locate, scrub) to this position while playing.
    Jumped(i64),
    Stopped,
}

#[derive(Debug, Default)]
pub struct TransportTracker {
    playing: bool,
    /// Where the next block should start if nobody jumps.
    expected: Option<i64>,
}

impl TransportTracker {
    /// Call once per block with the host's view at the block start and the block's length.
    pub fn update(&mut self, playing: bool, pos: Option<i64>, samples: usize) -> Edge {
        let edge = match (self.playing, playing) {
            (false, true) => Edge::Started(pos),
            (true, false) => Edge::Stopped,
            (true, true) => match (self.expected, pos) {
                // A sample of slack: hosts that give seconds round them to samples.
                (Some(e), Some(p)) if (e - p).abs() > 1 => Edge::Jumped(p),
                _ => Edge::None,
            },
            (false, false) => Edge::None,
        };
        self.playing = playing;
        self.expected = if playing {
            pos.map(|p| p + samples as i64)
        } else {
            None
        };
        edge
    }

    /// Forget the history (after a reset the next playing block counts as a start).
    pub fn reset(&mut self) {
        *self = Self::default();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn play_jump_stop() {
        let mut t = TransportTracker::default();
        assert_eq!(t.update(false, None, 64), Edge::None);
        assert_eq!(t.update(true, Some(1000), 64), Edge::Started(Some(1000)));
        assert_eq!(t.update(true, Some(1064), 64), Edge::None);
        assert_eq!(t.update(true, Some(1128), 17), Edge::None);
        assert_eq!(t.update(true, Some(1146), 17), Edge::None);
        assert_eq!(t.update(true, Some(1163 + 2), 17), Edge::Jumped(1165));
        assert_eq!(t.update(true, Some(0), 64), Edge::Jumped(0));
        assert_eq!(t.update(true, Some(64), 64), Edge::None);
        assert_eq!(t.update(false, Some(128), 64), Edge::Stopped);
        assert_eq!(t.update(false, Some(5000), 64), Edge::None);
        assert_eq!(t.update(true, Some(5000), 64), Edge::Started(Some(5000)));
        // Hosts that give no position never look like they jumped.
        assert_eq!(t.update(true, None, 64), Edge::None);
        t.reset();
        assert_eq!(t.update(true, None, 64), Edge::Started(None));
    }
}
