//! Arbitrary text into the JSON and CSV recording readers. Any panic is a bug.
#![no_main]

use facecast_protocol::Recording;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(s) = std::str::from_utf8(data) {
        if let Ok(r) = Recording::from_json_str(s) {
            // Whatever parses must write and parse back equal.
            let back = Recording::from_json_str(&r.to_json_string().unwrap()).unwrap();
            assert_eq!(back, r);
        }
        if let Ok(r) = Recording::from_csv_str(s) {
            let back = Recording::from_csv_str(&r.to_csv_string().unwrap()).unwrap();
            assert_eq!(back, r);
        }
    }
});
