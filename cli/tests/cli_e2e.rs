//! The `facecast` binary end to end on the fixtures' small random models: convert the checkpoints,
//! bundle them, render, edit, and stream to a UDP socket in the test.

mod common;

use std::net::UdpSocket;
use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::{facecast, facecast_fails, facecast_output, model_dir};

use facecast_protocol::osc::{Decoder, OscConfig};
use facecast_protocol::{GroupKind, Recording};

#[test]
fn render_then_edit_keeps_the_kept_frames() {
    let (bundle, wav) = model_dir("render");
    let dir = bundle.parent().unwrap();
    let a = dir.join("a.json");
    let (b, w, s) = (
        bundle.to_str().unwrap(),
        wav.to_str().unwrap(),
        a.to_str().unwrap(),
    );
    facecast(&[
        "render",
        w,
        "-o",
        s,
        "--model",
        b,
        "--seed",
        "3",
        "--csv",
        dir.join("a.csv").to_str().unwrap(),
    ]);
    let rec = Recording::load(&a).unwrap();
    assert_eq!(rec.frames().len(), 66);
    assert_eq!(rec.layout().len(), 33);
    assert_eq!(rec.header().seed, Some(3));
    let csv =
        Recording::from_csv_str(&std::fs::read_to_string(dir.join("a.csv")).unwrap()).unwrap();
    assert_eq!(csv.frames(), rec.frames());

    let e = dir.join("e.json");
    facecast(&[
        "edit",
        s,
        "--audio",
        w,
        "--keep",
        "0-0.5,1.8-2.2",
        "--part",
        "both",
        "-o",
        e.to_str().unwrap(),
        "--model",
        b,
        "--seed",
        "4",
    ]);
    let ed = Recording::load(&e).unwrap();
    assert_eq!(ed.frames().len(), 66);
    for f in 0..66 {
        let same = ed.frames()[f].values() == rec.frames()[f].values();
        if f <= 15 || f >= 54 {
            assert!(same, "kept frame {f} changed");
        }
    }
    assert_ne!(ed.frames()[30].values(), rec.frames()[30].values());
    // Both name the model by the digest of its files.
    let digest = |r: &Recording| r.header().model.as_ref().unwrap().sha256.clone().unwrap();
    let d = digest(&rec);
    assert!(
        d.len() == 64
            && d.bytes()
                .all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase()),
        "{d}"
    );
    assert_eq!(digest(&ed), d);
}

#[test]
fn render_cuts_long_clips_into_the_windows_asked_for() {
    let (bundle, wav) = model_dir("windows");
    let dir = bundle.parent().unwrap();
    let (b, w) = (bundle.to_str().unwrap(), wav.to_str().unwrap());
    let out = dir.join("w.json");
    facecast(&[
        "render",
        w,
        "-o",
        out.to_str().unwrap(),
        "--model",
        b,
        "--window",
        "32",
        "--overlap",
        "8",
    ]);
    let rec = Recording::load(&out).unwrap();
    assert_eq!(rec.frames().len(), 66);
    // 32-frame windows at 0, 24, 48; each new chunk starts after the 8 in-painted frames.
    assert_eq!(
        rec.header().metadata["chunk_starts"],
        serde_json::json!([0, 32, 56])
    );
    assert!(rec
        .frames()
        .iter()
        .all(|f| f.values().iter().all(|v| v.is_finite())));
    let err = facecast_fails(&[
        "render",
        w,
        "-o",
        "/dev/null",
        "--model",
        b,
        "--window",
        "1",
    ]);
    assert!(err.contains("--window 1"), "{err}");
}

/// `--head-gain` scales the head's rotations alone, offline and streamed, and nothing else.
#[test]
fn head_gain_scales_the_neck_and_leaves_the_face() {
    let (bundle, wav) = model_dir("head-gain");
    let dir = bundle.parent().unwrap();
    let (b, w) = (bundle.to_str().unwrap(), wav.to_str().unwrap());
    let neck_and_rest = |p: &Path| {
        let rec = Recording::load(p).unwrap();
        let n = rec.layout().range(GroupKind::Neck).unwrap();
        let necks: Vec<Vec<f32>> = rec
            .frames()
            .iter()
            .map(|f| f.values()[n.clone()].to_vec())
            .collect();
        let rest: Vec<Vec<f32>> = rec
            .frames()
            .iter()
            .map(|f| {
                let v = f.values();
                v[..n.start].iter().chain(&v[n.end..]).copied().collect()
            })
            .collect();
        (necks, rest)
    };
    for command in ["render", "stream"] {
        let mut runs = Vec::new();
        for gain in ["1", "0.5", "0"] {
            let out = dir.join(format!("{command}-{gain}.json"));
            let o = out.to_str().unwrap();
            let mut args = vec![command, w, "--model", b, "--head-gain", gain];
            if command == "render" {
                args.extend(["-o", o]);
            } else {
                args.extend(["--fast", "--quiet", "--to", "127.0.0.1:9", "--record", o]);
            }
            // Sends to the closed port 9 fail; the recording is what is compared.
            let _ = facecast_output(&args);
            runs.push(neck_and_rest(&out));
        }
        let (one, half, zero) = (&runs[0], &runs[1], &runs[2]);
        assert!(
            one.0.iter().flatten().any(|v| v.abs() > 1e-4),
            "{command}: a head that moves"
        );
        for (f, (a, h)) in one.0.iter().zip(&half.0).enumerate() {
            for (x, y) in a.iter().zip(h) {
                assert_eq!(*y, x * 0.5, "{command} frame {f}");
            }
        }
        assert!(
            zero.0.iter().flatten().all(|v| *v == 0.0),
            "{command}: held still"
        );
        assert_eq!(one.1, half.1, "{command}: the face is the same");
        assert_eq!(one.1, zero.1, "{command}: the face is the same");
    }
    let err = facecast_fails(&[
        "render",
        w,
        "-o",
        "/dev/null",
        "--model",
        b,
        "--head-gain",
        "5",
    ]);
    assert!(
        err.contains("--head-gain") && err.contains("0..=4"),
        "{err}"
    );
}

#[test]
fn stream_sends_every_frame_over_osc() {
    let (bundle, wav) = model_dir("stream");
    let dir = bundle.parent().unwrap();
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    let port = rx.local_addr().unwrap().port();
    let receiver = std::thread::spawn(move || {
        let mut dec = Decoder::new(OscConfig::flame().decoder()).unwrap();
        let mut buf = vec![0u8; 65_536];
        let mut got = vec![];
        while let Ok(n) = rx.recv(&mut buf) {
            if let Ok(Some(f)) = dec.push(&buf[..n]) {
                got.push(f.frame);
            }
        }
        got
    });
    let (rec, stats) = (dir.join("r.json"), dir.join("s.json"));
    facecast(&[
        "stream",
        wav.to_str().unwrap(),
        "--fast",
        "--quiet",
        "--encoder-context",
        "12",
        "--to",
        &format!("flame@127.0.0.1:{port}"),
        "--model",
        bundle.to_str().unwrap(),
        "--record",
        rec.to_str().unwrap(),
        "--stats",
        stats.to_str().unwrap(),
    ]);
    let got = receiver.join().unwrap();
    let recorded = Recording::load(&rec).unwrap();
    assert_eq!(recorded.frames().len(), 66);
    assert_eq!(got.len(), 66, "frames received over OSC");
    for (i, f) in got.iter().enumerate() {
        assert_eq!(f.index(), i as u64);
        assert_eq!(
            f.values(),
            recorded.frames()[i].values(),
            "frame {i} differs from the recording"
        );
    }
    // The recording marks where each window's new frames begin; `plot` draws them and
    // reports the seam figure.
    let starts = recorded.header().metadata["chunk_starts"]
        .as_array()
        .unwrap()
        .clone();
    assert_eq!(starts[0], 0);
    assert!(starts.len() > 5, "{starts:?}");
    let png = dir.join("curves.png");
    let out = facecast(&[
        "plot",
        rec.to_str().unwrap(),
        "-o",
        png.to_str().unwrap(),
        "--channels",
        "vertices.0.x,neck.y",
    ]);
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains("seam ratio"), "{said}");
    let img = std::fs::read(&png).unwrap();
    assert_eq!(&img[1..4], b"PNG");
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    assert_eq!(st["frames"], 66);
    assert_eq!(st["osc"]["frames_sent"], 66);
}

#[test]
fn bad_input_is_a_clear_error_not_a_panic() {
    let (bundle, _) = model_dir("bad");
    let dir = bundle.parent().unwrap();
    let junk = dir.join("junk.wav");
    std::fs::write(&junk, b"definitely not audio").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args([
            "render",
            junk.to_str().unwrap(),
            "-o",
            "/dev/null",
            "--model",
            bundle.to_str().unwrap(),
        ])
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("junk.wav")
            && err.contains("not an audio file facecast reads (WAV, FLAC, MP3 and Ogg Vorbis)"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    // Without --model the repository's default model is used; the missing file is named.
    let out = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args(["render", "missing.wav", "-o", "/dev/null"])
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("missing.wav") && !err.contains("panicked"),
        "{err}"
    );
}

#[test]
fn render_reads_flac_mp3_ogg_and_a_pipe() {
    let (bundle, _) = model_dir("formats");
    let dir = bundle.parent().unwrap();
    let audio = |name: &str| {
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../engine/tests/data/audio")
            .join(name)
    };
    let render = |input: &str, out: &std::path::Path, stdin: Option<&str>| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_facecast"));
        cmd.args(["render", input, "-o", out.to_str().unwrap()])
            .args(["--model", bundle.to_str().unwrap(), "--seed", "5"])
            .env_remove("RUST_BACKTRACE");
        if let Some(file) = stdin {
            cmd.stdin(std::fs::File::open(audio(file)).unwrap());
        }
        let o = cmd.output().unwrap();
        assert!(
            o.status.success(),
            "{input}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        Recording::load(out).unwrap()
    };
    let wav = render(
        audio("speech.wav").to_str().unwrap(),
        &dir.join("wav.json"),
        None,
    );
    assert_eq!(wav.frames().len(), 45);
    // Lossless FLAC, and the WAV ffmpeg writes to a pipe read from standard input: the same samples,
    // so the same animation.
    let flac = render(
        audio("speech.flac").to_str().unwrap(),
        &dir.join("flac.json"),
        None,
    );
    assert_eq!(flac.frames(), wav.frames());
    let piped = render("-", &dir.join("pipe.json"), Some("speech-ffmpeg-pipe.wav"));
    assert_eq!(piped.frames(), wav.frames());
    // Lossy codecs: the same length give or take their frame padding.
    for name in ["speech.mp3", "speech.ogg"] {
        let rec = render(
            audio(name).to_str().unwrap(),
            &dir.join(format!("{name}.json")),
            None,
        );
        assert!(
            rec.frames().len().abs_diff(45) <= 5,
            "{name}: {} frames",
            rec.frames().len()
        );
    }
}
