//! Arbitrary bytes as an audio file into `read_audio`, the reader every command uses (WAV,
//! including WAV written to a pipe, FLAC, MP3, Ogg Vorbis). The file's extension, which the
//! reader takes as a hint, is picked by the input's last byte (`.wav`, `.flac`, `.mp3`, `.ogg`
//! or one it does not know), so content and name agree or not. Any panic is a bug; an error must
//! name the file; a decoded clip is whole frames of finite samples at an accepted rate and
//! channel count.
#![no_main]

use facecast_engine::audio::{read_audio, CHANNELS, SAMPLE_RATES};
use facecast_fuzz::{assert_names, Scratch};
use libfuzzer_sys::fuzz_target;

const EXTENSIONS: [&str; 5] = ["wav", "flac", "mp3", "ogg", "bin"];

fuzz_target!(|data: &[u8]| {
    let ext = EXTENSIONS[data.last().map_or(0, |b| *b as usize % EXTENSIONS.len())];
    let file = Scratch::new("audio", ext, data);
    match read_audio(file.path()) {
        Ok(clip) => {
            assert!(
                SAMPLE_RATES.contains(&clip.sample_rate),
                "{}",
                clip.sample_rate
            );
            assert!(CHANNELS.contains(&clip.channels), "{}", clip.channels);
            assert_eq!(clip.samples.len() % clip.channels, 0);
            assert!(clip.samples.iter().all(|s| s.is_finite()));
        }
        Err(e) => assert_names(&e, file.path()),
    }
});
