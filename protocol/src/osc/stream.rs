//! Stream ids: the sixth argument of the frame header (PROTOCOL.md §1.2). A sender starts a new
//! stream whenever its frame clock starts again (a DAW's transport restarts, the plugin is
//! re-activated, a new window geometry); frame indices are only comparable within one stream.
//! The id is an opaque 32-bit value compared for equality only.
//!
//! The receiver's rule ([`StreamTracker`]): per namespace, the stream seen last is current; a
//! stream replaced by another is *superseded*, and its datagrams are dropped from then on (the
//! paced tail of a stopped stream, still in flight, never interleaves with its successor).

use std::collections::hash_map::RandomState;
use std::collections::VecDeque;
use std::hash::{BuildHasher, Hasher};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::OnceLock;

/// A stream id no stream of this process has had yet. Ids are consecutive within a process
/// from a random start, so two processes (two plugin instances in different hosts, a restarted
/// `facecast stream`) are unlikely to share one (about 1 in 2³² per pair).
pub fn new_stream_id() -> u32 {
    static NEXT: OnceLock<AtomicU32> = OnceLock::new();
    NEXT.get_or_init(|| {
        // std's hasher keys are drawn from the OS's random source once per process.
        let mut h = RandomState::new().build_hasher();
        h.write_u32(std::process::id());
        AtomicU32::new(h.finish() as u32)
    })
    .fetch_add(1, Ordering::Relaxed)
}

/// Superseded stream ids remembered per namespace: older ones are forgotten (a stream that far
/// back has long stopped sending).
pub const MAX_SUPERSEDED: usize = 8;
/// Namespaces tracked at once; the one seen least recently is forgotten beyond this (so a
/// hostile sender cycling namespaces holds bounded memory).
pub const MAX_NAMESPACES: usize = 16;

/// What a datagram's stream id means to the receiver.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StreamVerdict {
    /// The namespace's current stream (or a header without a stream id): accept.
    Current,
    /// A stream the namespace had not seen: it is now current.
    Started {
        /// The stream current until now, if any: superseded from now on.
        replaced: Option<u32>,
    },
    /// A stream that was replaced: drop the datagram.
    Superseded,
}

struct Namespace {
    name: Option<String>,
    current: u32,
    superseded: VecDeque<u32>,
    /// When it was last seen, in datagrams checked (the lowest is forgotten first).
    seen: u64,
}

/// The receiver's stream rule, per namespace (`None` for VMC, which has none).
#[derive(Default)]
pub struct StreamTracker {
    namespaces: Vec<Namespace>,
    checked: u64,
}

impl StreamTracker {
    /// Classifies a datagram of `namespace` with stream id `stream` (`None`: a sender that sends
    /// no id, always accepted and never supersedes anything).
    pub fn check(&mut self, namespace: Option<&str>, stream: Option<u32>) -> StreamVerdict {
        let Some(id) = stream else {
            return StreamVerdict::Current;
        };
        self.checked += 1;
        let seen = self.checked;
        let Some(ns) = self
            .namespaces
            .iter_mut()
            .find(|n| n.name.as_deref() == namespace)
        else {
            if self.namespaces.len() >= MAX_NAMESPACES {
                if let Some(oldest) =
                    (0..self.namespaces.len()).min_by_key(|&i| self.namespaces[i].seen)
                {
                    self.namespaces.swap_remove(oldest);
                }
            }
            self.namespaces.push(Namespace {
                name: namespace.map(str::to_string),
                current: id,
                superseded: VecDeque::new(),
                seen,
            });
            return StreamVerdict::Started { replaced: None };
        };
        ns.seen = seen;
        if ns.current == id {
            return StreamVerdict::Current;
        }
        if ns.superseded.contains(&id) {
            return StreamVerdict::Superseded;
        }
        if ns.superseded.len() >= MAX_SUPERSEDED {
            ns.superseded.pop_front();
        }
        let replaced = std::mem::replace(&mut ns.current, id);
        ns.superseded.push_back(replaced);
        StreamVerdict::Started {
            replaced: Some(replaced),
        }
    }

    /// The current stream of `namespace`, if one with an id was seen.
    pub fn current(&self, namespace: Option<&str>) -> Option<u32> {
        self.namespaces
            .iter()
            .find(|n| n.name.as_deref() == namespace)
            .map(|n| n.current)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_differ_within_a_process() {
        let a = new_stream_id();
        let b = new_stream_id();
        assert_ne!(a, b);
        assert_eq!(b, a.wrapping_add(1));
    }

    #[test]
    fn the_newest_stream_wins_and_a_replaced_one_stays_out() {
        let mut t = StreamTracker::default();
        let ns = Some("/facecast/default");
        assert_eq!(
            t.check(ns, Some(7)),
            StreamVerdict::Started { replaced: None }
        );
        assert_eq!(t.check(ns, Some(7)), StreamVerdict::Current);
        assert_eq!(
            t.check(ns, Some(9)),
            StreamVerdict::Started { replaced: Some(7) }
        );
        // The old stream's paced tail, still in flight.
        assert_eq!(t.check(ns, Some(7)), StreamVerdict::Superseded);
        assert_eq!(t.check(ns, Some(9)), StreamVerdict::Current);
        assert_eq!(t.current(ns), Some(9));
        // Another namespace has its own streams; headers without an id are always accepted.
        assert_eq!(
            t.check(Some("/facecast/bob"), Some(7)),
            StreamVerdict::Started { replaced: None }
        );
        assert_eq!(t.check(ns, None), StreamVerdict::Current);
    }

    #[test]
    fn memory_is_bounded_whatever_arrives() {
        let mut t = StreamTracker::default();
        for id in 0..10_000u32 {
            t.check(Some("/a"), Some(id));
            t.check(Some(&format!("/n{}", id % 1000)), Some(id));
        }
        assert!(t.namespaces.len() <= MAX_NAMESPACES);
        assert!(t
            .namespaces
            .iter()
            .all(|n| n.superseded.len() <= MAX_SUPERSEDED));
        // The busiest namespace is still tracked: its recent streams stay superseded.
        assert_eq!(t.current(Some("/a")), Some(9999));
        assert_eq!(t.check(Some("/a"), Some(9998)), StreamVerdict::Superseded);
    }
}
