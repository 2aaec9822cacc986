//! Tests that cross crates live in `tests/tests/` (the engine and sinks checked with the
//! protocol crate's decoder, on loopback UDP).
