//! Arbitrary bytes as a `.safetensors` model file into `read_tensors` (the reader `load_manifest`,
//! `convert` and the wav2vec2 loader use), then the weights' dtype check. Any panic is a bug; an
//! error must name the file; whatever loads must fit in the file it came from.
#![no_main]

use facecast_fuzz::{assert_names, Scratch};
use facecast_model::models::manifest::{check_weight_dtypes, read_tensors};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let file = Scratch::new("safetensors", "safetensors", data);
    match read_tensors(file.path()) {
        Ok(tensors) => {
            let mut bytes = 0usize;
            for t in tensors.values() {
                let n = t.elem_count() * t.dtype().size_in_bytes();
                assert_eq!(t.dims().iter().product::<usize>(), t.elem_count());
                bytes += n;
            }
            assert!(
                bytes <= data.len(),
                "{bytes} bytes of tensors from {} bytes",
                data.len()
            );
            if let Err(e) = check_weight_dtypes(&tensors, file.path()) {
                assert_names(&e, file.path());
            }
        }
        Err(e) => assert_names(&e, file.path()),
    }
});
