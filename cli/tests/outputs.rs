//! Output files end to end, on the real binary and the embedded default model: a full disk
//! (a small tmpfs mounted here) never leaves a broken file nor harms the previous one, outputs
//! are checked before any work (the same file twice, a folder that does not exist), and a
//! stream killed with SIGKILL leaves its recording, frame by frame, in the temporary file.
//!
//! The full-disk tests mount a tmpfs, which needs root (as on CI); run by another user they
//! say so and pass without checking anything.

mod common;

use std::io::Write;
use std::net::UdpSocket;
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use facecast_protocol::osc::{Decoder, OscConfig};
use facecast_protocol::Recording;

use common::{facecast_fails as fails, facecast_output as run};

/// `facecast ARGS`, which must succeed.
fn ok(args: &[&str]) {
    let o = run(args);
    assert!(
        o.status.success(),
        "facecast {args:?} failed:\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn scratch(name: &str) -> common::Scratch {
    common::scratch("outputs", name)
}

/// Names of the temporary files (`.NAME.tmp-…`) in `dir`.
fn temp_files(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp-"))
        .collect()
}

/// A 256 kB tmpfs, unmounted when dropped (also when the test fails).
struct Tmpfs {
    dir: common::Scratch,
}

impl Tmpfs {
    /// `None` when not root (mounting is not allowed): the caller skips its test.
    fn mount(name: &str) -> Option<Tmpfs> {
        let dir = scratch(&format!("tmpfs-{name}"));
        let st = Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=256k", "tmpfs", s(&dir)])
            .stderr(Stdio::inherit())
            .status();
        if st.is_ok_and(|s| s.success()) {
            return Some(Tmpfs { dir });
        }
        let uid = Command::new("id").arg("-u").output().unwrap();
        if String::from_utf8_lossy(&uid.stdout).trim() == "0" {
            panic!("root cannot mount a tmpfs at {}", dir.display());
        }
        eprintln!("skipped: mounting a tmpfs needs root");
        None
    }

    /// Fills the file system up to all but `free` bytes (whole 4 kB pages).
    fn fill(&self, free: u64) {
        let p = self.dir.join("filler");
        let mut f = std::fs::File::create(&p).unwrap();
        let page = [0u8; 4096];
        while f.write_all(&page).is_ok() {}
        drop(f);
        let len = std::fs::metadata(&p).unwrap().len();
        let f = std::fs::OpenOptions::new().write(true).open(&p).unwrap();
        f.set_len(len.saturating_sub(free)).unwrap();
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&*self.dir).status();
    }
}

/// A small valid recording (JSON, or CSV by the extension), the "previous good file" an
/// output must not harm.
fn good_recording(path: &Path) -> Vec<u8> {
    let csv = "frame,time,jaw.x,jaw.y,jaw.z\n0,0.0,0.5,0.25,0.125\n";
    let json = "{\"format\":\"facecast-recording\",\"version\":1,\
        \"layout\":{\"groups\":[{\"kind\":\"jaw\"}]},\"fps\":30.0,\"frames\":[\n\
        {\"index\":0,\"time\":0.0,\"values\":[0.5,0.25,0.125]}\n]}\n";
    let text = if path.extension().unwrap() == "csv" {
        csv
    } else {
        json
    };
    std::fs::write(path, text).unwrap();
    Recording::load(path).unwrap();
    text.as_bytes().to_vec()
}

/// The failure of writing `target` on the full disk: the error names it and the lack of space,
/// the previous file is intact, and no temporary file is left.
fn check_full_disk(err: &str, target: &Path, before: &[u8]) {
    assert!(
        err.contains(s(target)),
        "the error does not name {target:?}:\n{err}"
    );
    assert!(
        err.to_lowercase().contains("no space"),
        "the error does not say the disk is full:\n{err}"
    );
    assert!(err.contains("previous contents"), "{err}");
    assert_eq!(
        std::fs::read(target).unwrap(),
        before,
        "{target:?} was changed"
    );
    let dir = target.parent().unwrap();
    assert!(temp_files(dir).is_empty(), "{:?}", temp_files(dir));
}

#[test]
fn render_on_a_full_disk_keeps_the_previous_file() {
    let d = scratch("render-full");
    let wav = common::hello_clip(&d, 2.0);
    let Some(fs) = Tmpfs::mount("render") else {
        return;
    };
    for (name, extra) in [("a.json", None), ("a.csv", None), ("b.json", Some("c.csv"))] {
        let target = fs.dir.join(name);
        let before = good_recording(&target);
        // 8 kB free: the ~40 kB animation starts to fit, then does not.
        fs.fill(8192);
        let mut args = vec!["render", s(&wav), "-o", s(&target)];
        let csv = extra.map(|c| fs.dir.join(c));
        if let Some(c) = &csv {
            args.extend(["--csv", s(c)]);
        }
        let err = fails(&args);
        check_full_disk(&err, &target, &before);
        assert!(csv.is_none_or(|c| !c.exists()));
        std::fs::remove_file(fs.dir.join("filler")).unwrap();
        std::fs::remove_file(&target).unwrap();
    }
}

#[test]
fn stream_record_on_a_full_disk_keeps_the_previous_file() {
    let d = scratch("record-full");
    let wav = common::hello_clip(&d, 2.0);
    let Some(fs) = Tmpfs::mount("record") else {
        return;
    };
    // The header fits, the frames stop fitting half-way through the stream.
    for name in ["r.json", "r.csv"] {
        let target = fs.dir.join(name);
        let before = good_recording(&target);
        fs.fill(8192);
        let err = fails(&["stream", s(&wav), "--fast", "-q", "--record", s(&target)]);
        check_full_disk(&err, &target, &before);
        assert!(err.contains("--record"), "{err}");
        std::fs::remove_file(fs.dir.join("filler")).unwrap();
        std::fs::remove_file(&target).unwrap();
    }
}

#[test]
fn stream_stats_on_a_full_disk_keeps_the_previous_file() {
    let d = scratch("stats-full");
    let wav = common::hello_clip(&d, 2.0);
    let Some(fs) = Tmpfs::mount("stats") else {
        return;
    };
    // No room at all.
    let target = fs.dir.join("stats.json");
    std::fs::write(&target, "{\"previous\": true}\n").unwrap();
    fs.fill(0);
    let err = fails(&["stream", s(&wav), "--fast", "-q", "--stats", s(&target)]);
    check_full_disk(&err, &target, b"{\"previous\": true}\n");
}

#[test]
fn plot_on_a_full_disk_keeps_the_previous_file() {
    let d = scratch("plot-full");
    let wav = common::hello_clip(&d, 2.0);
    let anim = d.join("a.json");
    ok(&["render", s(&wav), "-o", s(&anim)]);
    let Some(fs) = Tmpfs::mount("plot") else {
        return;
    };
    let png = fs.dir.join("curves.png");
    std::fs::write(&png, b"previous png").unwrap();
    fs.fill(0);
    let err = fails(&["plot", s(&anim), "-o", s(&png)]);
    check_full_disk(&err, &png, b"previous png");
}

#[test]
fn bundle_on_a_full_disk_keeps_the_previous_file() {
    let Some(fs) = Tmpfs::mount("bundle") else {
        return;
    };
    let models = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/default");
    let bundle = fs.dir.join("holistic.json");
    std::fs::write(&bundle, b"{\"previous\": true}").unwrap();
    fs.fill(0);
    let err = fails(&[
        "bundle",
        "--face",
        s(&models.join("face/manifest.json")),
        "--audio-encoder",
        s(&models.join("face/wav2vec2_config.json")),
        "--face-layout",
        "jaw,arkit",
        "-o",
        s(&bundle),
    ]);
    check_full_disk(&err, &bundle, b"{\"previous\": true}");
}

#[test]
fn the_same_file_for_two_outputs_is_an_error_before_the_model_loads() {
    let d = scratch("same");
    let wav = common::hello_clip(&d, 2.0);
    std::fs::create_dir_all(d.join("sub")).unwrap();
    let (a, same) = (d.join("x.json"), d.join("sub/../x.json"));
    // A model that does not exist: the error must come before it is loaded.
    let no_model = d.join("no-such-model/holistic.json");
    for existing in [false, true] {
        if existing {
            std::fs::write(&a, "previous").unwrap();
        }
        let err = fails(&[
            "stream",
            s(&wav),
            "--fast",
            "--record",
            s(&a),
            "--stats",
            s(&same),
            "--model",
            s(&no_model),
        ]);
        assert!(
            err.contains("--record") && err.contains("--stats") && err.contains("same file"),
            "{err}"
        );
        assert!(
            !err.contains("no-such-model"),
            "the model was loaded first:\n{err}"
        );
    }
    assert_eq!(std::fs::read_to_string(&a).unwrap(), "previous");
    let err = fails(&[
        "render",
        s(&wav),
        "-o",
        s(&a),
        "--csv",
        s(&same),
        "--model",
        s(&no_model),
    ]);
    assert!(err.contains("-o and --csv are the same file"), "{err}");
    // An output over the input.
    let err = fails(&["render", s(&wav), "-o", s(&wav), "--model", s(&no_model)]);
    assert!(err.contains("the audio"), "{err}");
    assert!(temp_files(&d).is_empty() && temp_files(&d.join("sub")).is_empty());
}

#[test]
fn an_unwritable_output_is_an_error_before_any_work() {
    let d = scratch("unwritable");
    let wav = common::hello_clip(&d, 2.0);
    let no_model = d.join("no-such-model/holistic.json");
    let bad = "/nonexistent/dir/r.json";
    for (cmd, opt) in [
        ("stream", "--record"),
        ("stream", "--stats"),
        ("render", "-o"),
        ("render", "--csv"),
    ] {
        let mut args = vec![cmd, s(&wav), opt, bad, "--model", s(&no_model)];
        let ok_out = d.join("ok.json");
        if cmd == "stream" {
            args.push("--fast");
        } else if opt != "-o" {
            args.extend(["-o", s(&ok_out)]);
        }
        let err = fails(&args);
        assert!(
            err.contains(opt) && err.contains(bad) && err.contains("does not exist"),
            "{cmd} {opt}: {err}"
        );
        assert!(
            !err.contains("no-such-model"),
            "the model was loaded first:\n{err}"
        );
        assert!(!ok_out.exists());
    }
    // With the real model nothing is streamed either: no frame reaches the receiver.
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_millis(300)))
        .unwrap();
    let to = format!("127.0.0.1:{}", rx.local_addr().unwrap().port());
    let err = fails(&["stream", s(&wav), "--fast", "--to", &to, "--record", bad]);
    assert!(err.contains(bad), "{err}");
    assert!(rx.recv(&mut [0u8; 2048]).is_err(), "a frame was sent");
    let err = fails(&["plot", s(&wav), "-o", "/nonexistent/dir/c.png"]);
    assert!(err.contains("/nonexistent/dir/c.png"), "{err}");
    assert!(temp_files(&d).is_empty());
}

#[test]
fn a_finished_stream_renames_its_recording_and_leaves_no_temporary_file() {
    let d = scratch("finished");
    let wav = common::hello_clip(&d, 2.0);
    for name in ["r.json", "r.csv"] {
        let (rec, stats) = (d.join(name), d.join(format!("{name}.stats.json")));
        // Over a previous file, which the new one replaces.
        std::fs::write(&rec, "previous").unwrap();
        ok(&[
            "stream",
            s(&wav),
            "--fast",
            "-q",
            "--record",
            s(&rec),
            "--stats",
            s(&stats),
        ]);
        let r = Recording::load(&rec).unwrap();
        assert_eq!(r.frames().len(), 60);
        let starts = r.header().metadata["chunk_starts"].as_array().unwrap();
        assert_eq!(starts[0], 0);
        assert!(starts.len() > 5, "{starts:?}");
        let st: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&stats).unwrap()).unwrap();
        assert_eq!(st["frames"], 60);
    }
    assert!(temp_files(&d).is_empty(), "{:?}", temp_files(&d));
}

/// Frame indices received over OSC by a thread, until the socket stays quiet.
fn receiver() -> (String, Arc<Mutex<Vec<u64>>>) {
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(30))).unwrap();
    let to = format!("127.0.0.1:{}", rx.local_addr().unwrap().port());
    let got = Arc::new(Mutex::new(Vec::new()));
    let g = got.clone();
    std::thread::spawn(move || {
        let mut dec = Decoder::new(OscConfig::arkit().decoder()).unwrap();
        let mut buf = vec![0u8; 65_536];
        while let Ok(n) = rx.recv(&mut buf) {
            if let Ok(Some(f)) = dec.push(&buf[..n]) {
                g.lock().unwrap().push(f.frame.index());
            }
        }
    });
    (to, got)
}

#[test]
fn a_killed_stream_leaves_every_frame_sent_in_the_temporary_file() {
    let d = scratch("killed");
    let wav = common::hello_clip(&d, 6.0);
    let rec = d.join("r.json");
    let (to, got) = receiver();
    // Paced (real time): 6 s of speech; killed once 2 s of frames have left.
    let mut child = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args(["stream", s(&wav), "-q", "--to", &to, "--record", s(&rec)])
        .env_remove("RUST_BACKTRACE")
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while got.lock().unwrap().len() < 60 {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "no frames arrive: {:?}",
            child.try_wait()
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "the stream ended early"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    // Datagrams still on their way were sent (so recorded) before the kill.
    std::thread::sleep(Duration::from_millis(200));
    let sent = got.lock().unwrap().clone();
    assert!(
        !rec.exists(),
        "the target appears only when the recording is complete"
    );
    let temps = temp_files(&d);
    let prefix = format!(".r.json.tmp-{}-", child.id());
    assert!(
        temps.len() == 1 && temps[0].starts_with(&prefix),
        "{temps:?}"
    );
    let text = std::fs::read_to_string(d.join(&temps[0])).unwrap();
    // A cut-off recording does not load, and says why.
    let e = Recording::load(&d.join(&temps[0])).unwrap_err().to_string();
    assert!(e.contains("cut off"), "{e}");

    // The first line is the header, then one complete frame per line (the last one may have
    // been cut short by the kill).
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines[0].ends_with("\"frames\":["), "{}", lines[0]);
    let header = Recording::from_json_str(&format!("{}]}}", lines[0])).unwrap();
    let mut frames = Vec::new();
    for (i, l) in lines[1..].iter().enumerate() {
        match serde_json::from_str::<serde_json::Value>(l.trim_end_matches(',')) {
            Ok(v) => frames.push(v),
            Err(e) => assert_eq!(i, lines.len() - 2, "line {}: {e}", i + 2),
        }
    }
    for (k, f) in frames.iter().enumerate() {
        assert_eq!(f["index"], k as u64);
        assert_eq!(f["values"].as_array().unwrap().len(), header.layout().len());
    }
    // Every frame that left over OSC is in the file (frames are recorded before they are
    // sent), so at most the frames still queued for pacing (well under a second) are lost.
    let last_sent = *sent.iter().max().unwrap();
    assert!(
        frames.len() as u64 > last_sent,
        "{} frames recorded, frame {last_sent} was sent",
        frames.len()
    );

    // Recovered as PROTOCOL.md §8 says: complete lines, the last one's comma dropped, `]}`.
    let mut fixed = lines[..frames.len() + 1].join("\n");
    if fixed.ends_with(',') {
        fixed.pop();
    }
    fixed.push_str("\n]}\n");
    let r = Recording::from_json_str(&fixed).unwrap();
    assert_eq!(r.frames().len(), frames.len());
}
