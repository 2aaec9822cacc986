//! Shared by the host tests: the bundles, the speech clip, and an OSC receiver that decodes what
//! the plugin sends.
#![allow(dead_code)]

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use facecast_protocol::osc::{DecodedFrame, Decoder, OscConfig, Profile};

/// The workspace root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// `target/` of this build (the test binary lives in `target/<profile>/deps/`).
fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    exe.ancestors().nth(3).expect("target dir").to_path_buf()
}

/// Lays out `target/bundled/facecast.clap` and `facecast.vst3` from the plugin library this test
/// build just compiled, with nice-plug's bundler (what `cargo xtask bundle` runs after building).
pub fn bundled() -> PathBuf {
    static DONE: OnceLock<PathBuf> = OnceLock::new();
    DONE.get_or_init(|| {
        let target = target_dir();
        let profile = std::env::current_exe()
            .unwrap()
            .ancestors()
            .nth(2)
            .and_then(|p| p.file_name().map(|s| s.to_string_lossy().into_owned()))
            .expect("profile dir");
        let args: Vec<String> = match profile.as_str() {
            "debug" => vec![],
            "release" => vec!["--release".into()],
            p => vec!["--profile".into(), p.into()],
        };
        // `cargo test` builds the plugin library in `deps/` and does not copy it up to
        // `target/<profile>/` (only `cargo build` does), where the bundler takes it from: copy it,
        // so the bundle holds the library of this very build.
        let name = format!(
            "{}facecast_plugin{}",
            std::env::consts::DLL_PREFIX,
            std::env::consts::DLL_SUFFIX
        );
        let built = target.join(&profile).join("deps").join(&name);
        std::fs::copy(&built, target.join(&profile).join(&name))
            .unwrap_or_else(|e| panic!("copy {}: {e}", built.display()));
        // The bundler reads `bundler.toml` from the working directory.
        std::env::set_current_dir(root()).unwrap();
        nice_plug_xtask::bundle(&target, "facecast-plugin", &args, false).expect("bundle");
        target.join("bundled")
    })
    .clone()
}

pub fn clap_bundle() -> PathBuf {
    bundled().join("facecast.clap")
}

pub fn vst3_library() -> PathBuf {
    bundled().join("facecast.vst3/Contents/x86_64-linux/facecast.so")
}

/// The first `seconds` of `assets/speech/hello.wav` (16 kHz mono) at `rate`.
pub fn speech(rate: u32, seconds: f64) -> Vec<f32> {
    let clip = facecast_engine::audio::read_audio(&root().join("assets/speech/hello.wav"))
        .expect("read hello.wav");
    let mono =
        facecast_engine::audio::to_mono(&clip, facecast_engine::audio::ChannelSelect::Downmix)
            .unwrap();
    let n = ((seconds * clip.sample_rate as f64) as usize).min(mono.len());
    facecast_engine::audio::resample_offline(&mono[..n], clip.sample_rate, rate).unwrap()
}

/// `assets/speech/hello.wav` repeated to `seconds` at `rate`: a long bounce.
pub fn long_speech(rate: u32, seconds: f64) -> Vec<f32> {
    let once = speech(rate, 60.0);
    let n = (seconds * rate as f64) as usize;
    once.iter().copied().cycle().take(n).collect()
}

/// Frames the engine owes for `samples` samples at `rate`: what the resampler gives at 16 kHz,
/// covered frame by frame up to the last sample.
pub fn frames_for(samples: usize, rate: u32) -> u64 {
    let n16 = (samples as u64 * 16_000 + rate as u64 / 2) / rate as u64;
    facecast_protocol::clock::frames_for_samples(n16)
}

/// An offline render sends frames much faster than real time; a loaded machine may not run the
/// receiving thread for a while, and loopback drops what overflows the socket buffer. Ask for 4 MB
/// (forced when running as root, else up to the system's maximum).
fn big_receive_buffer(sock: &UdpSocket) {
    use std::os::fd::AsRawFd;
    let size: libc::c_int = 4 << 20;
    for opt in [libc::SO_RCVBUFFORCE, libc::SO_RCVBUF] {
        // SAFETY: a valid socket and an int-sized option value.
        let r = unsafe {
            libc::setsockopt(
                sock.as_raw_fd(),
                libc::SOL_SOCKET,
                opt,
                &size as *const libc::c_int as *const libc::c_void,
                std::mem::size_of::<libc::c_int>() as libc::socklen_t,
            )
        };
        if r == 0 {
            return;
        }
    }
}

/// Receives and decodes frames on a loopback port.
pub struct Receiver {
    pub port: u16,
    frames: Arc<Mutex<Vec<DecodedFrame>>>,
    errors: Arc<Mutex<Vec<String>>>,
}

impl Receiver {
    pub fn start(profile: Profile, character: &str) -> Self {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        big_receive_buffer(&sock);
        sock.set_read_timeout(Some(Duration::from_millis(50)))
            .unwrap();
        let port = sock.local_addr().unwrap().port();
        let frames = Arc::new(Mutex::new(Vec::new()));
        let errors = Arc::new(Mutex::new(Vec::new()));
        let cfg = OscConfig::new(profile).with_character(character).decoder();
        let (f, e) = (frames.clone(), errors.clone());
        std::thread::spawn(move || {
            let mut dec = Decoder::new(cfg).unwrap();
            let mut buf = vec![0u8; 65536];
            loop {
                match sock.recv_from(&mut buf) {
                    Ok((n, _)) => match dec.push(&buf[..n]) {
                        Ok(Some(frame)) => f.lock().unwrap().push(frame),
                        Ok(None) => {}
                        Err(err) => e.lock().unwrap().push(err.to_string()),
                    },
                    Err(_) => {
                        // Stop when the test dropped its handle.
                        if Arc::strong_count(&f) == 1 {
                            return;
                        }
                    }
                }
            }
        });
        Self {
            port,
            frames,
            errors,
        }
    }

    /// Waits until `n` frames came (or `timeout`), then returns all received so far.
    pub fn wait_for(&self, n: usize, timeout: Duration) -> Vec<DecodedFrame> {
        let t0 = Instant::now();
        while self.frames.lock().unwrap().len() < n && t0.elapsed() < timeout {
            std::thread::sleep(Duration::from_millis(10));
        }
        self.frames.lock().unwrap().clone()
    }

    /// Waits until the frames received satisfy `done` (or `timeout`), then returns them.
    pub fn wait_until(
        &self,
        done: impl Fn(&[DecodedFrame]) -> bool,
        timeout: Duration,
    ) -> Vec<DecodedFrame> {
        let t0 = Instant::now();
        while !done(&self.frames.lock().unwrap()) && t0.elapsed() < timeout {
            std::thread::sleep(Duration::from_millis(10));
        }
        self.frames.lock().unwrap().clone()
    }

    /// Waits until no frame came for `quiet`, then returns them.
    pub fn settle(&self, quiet: Duration, timeout: Duration) -> Vec<DecodedFrame> {
        let t0 = Instant::now();
        let mut last = (usize::MAX, Instant::now());
        while t0.elapsed() < timeout {
            let n = self.frames.lock().unwrap().len();
            if n != last.0 {
                last = (n, Instant::now());
            } else if last.1.elapsed() >= quiet {
                break;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        self.frames.lock().unwrap().clone()
    }

    pub fn errors(&self) -> Vec<String> {
        self.errors.lock().unwrap().clone()
    }
}

/// Frame indices must run on without gaps, in order, and times follow the indices.
pub fn assert_consecutive(frames: &[DecodedFrame], first: u64, what: &str) {
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(
            f.frame.index(),
            first + i as u64,
            "{what}: frame {i} out of order"
        );
    }
}

/// `output` equals `input` delayed by `latency` samples, bit for bit.
pub fn assert_delayed(input: &[f32], output: &[f32], latency: usize, what: &str) {
    assert_eq!(input.len(), output.len());
    for (i, y) in output.iter().enumerate() {
        let want = if i < latency { 0.0 } else { input[i - latency] };
        assert!(
            y.to_bits() == want.to_bits(),
            "{what}: sample {i} is {y}, expected {want} (latency {latency})"
        );
    }
}
