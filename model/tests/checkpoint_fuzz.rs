//! PyTorch checkpoints that the `pickle` fuzz target (fuzz/) found or that its review showed
//! candle's pickle reader cannot take: each is refused with an error naming the file and what
//! is wrong, instead of an abort, a hang or a panic. The inputs are committed under
//! tests/data/fuzz/ (`python3 scripts/fuzz_seeds.py fixtures` writes all but the fuzzer's own).

mod common;

use common::data;
use facecast_model::models::manifest::read_tensors;

fn message(name: &str) -> String {
    match read_tensors(&data(&format!("fuzz/{name}"))) {
        Ok(t) => panic!("{name} accepted with {} tensors", t.len()),
        Err(e) => e.to_string(),
    }
}

fn check(msg: &str, want: &[&str]) {
    for w in want {
        assert!(msg.contains(w), "expected `{w}` in: {msg}");
    }
}

#[test]
fn a_string_declaring_4_gb_is_refused_before_it_is_allocated() {
    check(
        &message("string_length_4gb.pt"),
        &[
            "string_length_4gb.pt",
            "`archive/data.pkl`: malformed pickle: a string of 4294967280 bytes at byte 8 runs \
             past the end of the pickle (3 bytes left) (opcode at byte 3)",
        ],
    );
    // What the fuzzer found (a mutated byte of a state dict's pickle): candle allocated
    // 4 211 081 218 bytes for a 2 kB file before reading the string; the whole pickle is now
    // read first, and its checksum no longer matches.
    check(
        &message("fuzzer_oom_string.pt"),
        &[
            "fuzzer_oom_string.pt",
            "cannot read `archive/data.pkl` in the checkpoint: Invalid checksum",
        ],
    );
}

#[test]
fn a_memo_bomb_is_refused() {
    // 64 × (BINPUT, BINGET, TUPLE2) in a 686-byte file: 2^64 objects once candle copies them.
    check(
        &message("memo_bomb.pt"),
        &[
            "memo_bomb.pt",
            "builds more than 1000000 objects (memo copies included)",
        ],
    );
}

#[test]
fn deep_nesting_is_refused() {
    check(
        &message("deep_nesting.pt"),
        &["deep_nesting.pt", "nests objects deeper than 256"],
    );
}

#[test]
fn a_long_of_more_than_8_bytes_is_refused() {
    check(
        &message("long_of_9_bytes.pt"),
        &[
            "long_of_9_bytes.pt",
            "a long of 9 bytes (at most 8 are read)",
        ],
    );
}

#[test]
fn a_panic_in_candles_reader_is_an_error_naming_the_file() {
    // `_rebuild_tensor_v2` with two arguments: candle's `Vec::remove(3)` panics.
    check(
        &message("rebuild_with_two_args.pt"),
        &[
            "rebuild_with_two_args.pt",
            "candle's pickle reader failed on malformed data (removal index (is 3) should be < len (is 2))",
        ],
    );
}

#[test]
fn a_view_at_a_storage_offset_loads() {
    // Refused before: the offset, already in bytes, was multiplied by the element size again.
    let t = read_tensors(&data("fuzz/storage_offset_view.pt")).unwrap();
    assert_eq!(
        t["tail"].to_vec2::<f32>().unwrap(),
        vec![vec![2.0, 3.0], vec![4.0, 5.0]]
    );
}

#[test]
fn checkpoints_torch_wrote_still_load() {
    for p in [
        "variants/head_layer_relu_identity_finalact.pt",
        "wav2vec2/tiny_group_bin/pytorch_model.bin",
    ] {
        let t = read_tensors(&data(p)).unwrap_or_else(|e| panic!("{p}: {e}"));
        assert!(t.len() > 10, "{p}: {} tensors", t.len());
    }
}
