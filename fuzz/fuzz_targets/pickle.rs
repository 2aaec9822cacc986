//! Arbitrary bytes as a PyTorch `.pt` checkpoint (zip + pickle) into `read_tensors` (the reader
//! `load_manifest` and `convert` use; it checks the declared sizes before candle's pickle reader
//! runs), then the weights' dtype check. Any panic is a bug; an error must name the file; every
//! tensor that loads fits in the file it came from (tensors may share a storage).
#![no_main]

use facecast_fuzz::{assert_names, Scratch};
use facecast_model::models::manifest::{check_weight_dtypes, read_tensors};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let file = Scratch::new("pickle", "pt", data);
    match read_tensors(file.path()) {
        Ok(tensors) => {
            for t in tensors.values() {
                let n = t.elem_count() * t.dtype().size_in_bytes();
                assert_eq!(t.dims().iter().product::<usize>(), t.elem_count());
                assert!(
                    n <= data.len(),
                    "{n} bytes of tensor from {} bytes",
                    data.len()
                );
            }
            if let Err(e) = check_weight_dtypes(&tensors, file.path()) {
                assert_names(&e, file.path());
            }
        }
        Err(e) => assert_names(&e, file.path()),
    }
});
