//! `facecast preview` end to end on the real binary: the default model's animation of
//! `assets/speech/hello.wav` drawn as PNG frames (closed lips on p/b/m show no mouth interior,
//! open ones do), as an MP4 with the audio (ffprobe: both streams start at 0, one video frame per
//! recording frame), without ffmpeg (frames and how to mux them), with an ffmpeg that fails, and
//! the named errors of bad inputs.
//!
//! The MP4 tests need `ffmpeg` and `ffprobe` on PATH (scripts/install-deps.sh installs them);
//! without them they fail, unless FACECAST_SKIP_FFMPEG=1 says to skip them.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use facecast_protocol::{Frame, Layout, LipChannels, Recording, RecordingHeader};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn hello_wav() -> PathBuf {
    repo().join("assets/speech/hello.wav")
}

/// `facecast ARGS` with PATH replaced by `path` when given; not checked.
fn run(args: &[&str], path: Option<&Path>) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_facecast"));
    c.args(args).env_remove("RUST_BACKTRACE");
    if let Some(p) = path {
        c.env("PATH", p);
    }
    c.output().expect("run facecast")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// The default model's animation of hello.wav (layout jaw, arkit, neck; 371 frames), rendered
/// once for all tests.
fn hello() -> &'static Path {
    static HELLO: OnceLock<PathBuf> = OnceLock::new();
    HELLO.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("facecast-preview-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let out = dir.join("hello.json");
        let model = repo().join("models/default/holistic.json");
        common::facecast(&[
            "render",
            s(&hello_wav()),
            "--model",
            s(&model),
            "-o",
            s(&out),
        ]);
        out
    })
}

/// The lip gap of every frame (`LipChannels::gap`, blendshape units).
fn lip_gaps(path: &Path) -> Vec<f32> {
    let rec = Recording::load(path).unwrap();
    let lips = LipChannels::of(rec.layout()).expect("an arkit group");
    rec.frames().iter().map(|f| lips.gap(f.values())).collect()
}

/// Pixels much darker than the lips and the skin (luma below 45 of 255) in the mouth region of
/// a PNG (the middle 40 % across, 55 % to 85 % down): the open mouth's interior.
fn dark_mouth_pixels(png: &Path) -> usize {
    let img = image::open(png).unwrap().to_rgb8();
    let (w, h) = img.dimensions();
    let (x0, x1) = (w * 30 / 100, w * 70 / 100);
    let (y0, y1) = (h * 55 / 100, h * 85 / 100);
    let mut n = 0;
    for y in y0..y1 {
        for x in x0..x1 {
            let [r, g, b] = img.get_pixel(x, y).0.map(f32::from);
            if 0.299 * r + 0.587 * g + 0.114 * b < 45.0 {
                n += 1;
            }
        }
    }
    n
}

/// The frames with the most closed and the most open lips: (closed, open), `k` of each.
fn closed_and_open(gaps: &[f32], k: usize) -> (Vec<usize>, Vec<usize>) {
    let mut order: Vec<usize> = (0..gaps.len()).collect();
    order.sort_by(|&a, &b| gaps[a].total_cmp(&gaps[b]));
    let closed = order[..k].to_vec();
    let open = order[order.len() - k..].to_vec();
    (closed, open)
}

fn pngs(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn frames_of_hello_close_the_lips_on_p_b_m_and_show_an_open_mouth_dark() {
    let d = common::scratch("preview", "frames");
    let frames = d.join("frames");
    let out = run(&["preview", s(hello()), "--frames", s(&frames)], None);
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert!(
        text(&out.stderr).contains("ffmpeg -framerate 30 -i"),
        "{}",
        text(&out.stderr)
    );
    let gaps = lip_gaps(hello());
    let names = pngs(&frames);
    assert_eq!(names.len(), gaps.len(), "one PNG per recording frame");
    assert_eq!(names[0], "frame_00000.png");
    assert_eq!(
        names[gaps.len() - 1],
        format!("frame_{:05}.png", gaps.len() - 1)
    );

    let (closed, open) = closed_and_open(&gaps, 8);
    let dark = |i: usize| dark_mouth_pixels(&frames.join(&names[i]));
    let closed_dark: Vec<(usize, f32, usize)> =
        closed.iter().map(|&i| (i, gaps[i], dark(i))).collect();
    let open_dark: Vec<(usize, f32, usize)> = open.iter().map(|&i| (i, gaps[i], dark(i))).collect();
    eprintln!("closed (frame, lip gap, dark pixels): {closed_dark:?}");
    eprintln!("open (frame, lip gap, dark pixels): {open_dark:?}");
    for &(i, g, n) in &closed_dark {
        assert!(g < 0.01, "frame {i}: lip gap {g} is not closed");
        assert!(
            n <= 5,
            "frame {i} (lips closed, gap {g}): {n} dark pixels in the mouth"
        );
    }
    for &(i, g, n) in &open_dark {
        assert!(g > 0.5, "frame {i}: lip gap {g} is not open");
        assert!(
            n > 1000,
            "frame {i} (lips open, gap {g}): only {n} dark pixels in the mouth"
        );
    }
    // In between, the interior grows with the lip gap.
    let half: Vec<usize> = (0..gaps.len())
        .filter(|&i| (0.25..0.35).contains(&gaps[i]))
        .collect();
    let mid = dark(half[0]);
    let most_open = open_dark.iter().map(|x| x.2).min().unwrap();
    assert!(
        mid > 100 && mid < most_open,
        "frame {} (gap {}): {mid} dark pixels",
        half[0],
        gaps[half[0]]
    );
}

#[test]
fn size_sets_the_picture_and_an_earlier_preview_folder_is_replaced() {
    let d = common::scratch("preview", "size");
    let rec = synthetic(&d, "three.json", &[0.0, 1.0 / 30.0, 2.0 / 30.0]);
    let frames = d.join("frames");
    for _ in 0..2 {
        let out = run(
            &[
                "preview",
                s(&rec),
                "-o",
                &format!("{}/", s(&frames)),
                "--size",
                "256",
            ],
            None,
        );
        assert!(out.status.success(), "{}", text(&out.stderr));
        assert_eq!(pngs(&frames).len(), 3);
    }
    let img = image::open(frames.join("frame_00000.png")).unwrap();
    assert_eq!((img.width(), img.height()), (256, 256));
    // No temporary folder is left next to it.
    let left: Vec<String> = pngs(&d)
        .into_iter()
        .filter(|n| n.starts_with('.'))
        .collect();
    assert!(left.is_empty(), "{left:?}");
    // A folder holding something else is not overwritten.
    std::fs::write(frames.join("notes.txt"), "mine").unwrap();
    let out = run(&["preview", s(&rec), "--frames", s(&frames)], None);
    assert!(!out.status.success());
    let e = text(&out.stderr);
    assert!(e.contains("notes.txt") && e.contains("--frames"), "{e}");
    assert!(frames.join("notes.txt").exists());
    for bad in ["63", "511", "5000"] {
        let out = run(
            &["preview", s(&rec), "--frames", s(&frames), "--size", bad],
            None,
        );
        assert!(!out.status.success());
        assert!(
            text(&out.stderr).contains(&format!("--size {bad}")),
            "{}",
            text(&out.stderr)
        );
    }
}

#[test]
fn a_recording_that_starts_late_holds_its_first_frame_from_0_s() {
    let d = common::scratch("preview", "late");
    // Frames at 0.5 s, 0.5 s + 1/30, ...: video frames 0..=14 hold the first one.
    let times: Vec<f64> = (15..20).map(|i| i as f64 / 30.0).collect();
    let rec = synthetic(&d, "late.json", &times);
    let frames = d.join("frames");
    let out = run(
        &["preview", s(&rec), "--frames", s(&frames), "--size", "128"],
        None,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    assert_eq!(pngs(&frames).len(), 20);
    assert!(
        text(&out.stderr).contains("starts at 0.500 s"),
        "{}",
        text(&out.stderr)
    );
    let first = std::fs::read(frames.join("frame_00000.png")).unwrap();
    assert_eq!(
        first,
        std::fs::read(frames.join("frame_00015.png")).unwrap()
    );
}

/// Whether ffmpeg and ffprobe are on PATH; if not, fails (or skips with FACECAST_SKIP_FFMPEG=1).
fn have_ffmpeg(test: &str) -> bool {
    let ok = ["ffmpeg", "ffprobe"].iter().all(|t| {
        Command::new(t)
            .arg("-version")
            .output()
            .is_ok_and(|o| o.status.success())
    });
    if ok {
        return true;
    }
    if std::env::var_os("FACECAST_SKIP_FFMPEG").is_some_and(|v| v == "1") {
        eprintln!("{test}: skipped (no ffmpeg/ffprobe, FACECAST_SKIP_FFMPEG=1)");
        return false;
    }
    panic!(
        "{test} needs ffmpeg and ffprobe on PATH: install them (Debian/Ubuntu: apt-get install \
         ffmpeg, or scripts/install-deps.sh), or set FACECAST_SKIP_FFMPEG=1 to skip this test"
    );
}

fn ffprobe(args: &[&str], file: &Path) -> String {
    let out = Command::new("ffprobe")
        .args(["-v", "error"])
        .args(args)
        .args(["-of", "default=noprint_wrappers=1"])
        .arg(file)
        .output()
        .expect("run ffprobe");
    assert!(out.status.success(), "ffprobe: {}", text(&out.stderr));
    text(&out.stdout)
}

fn field(probe: &str, key: &str) -> String {
    probe
        .lines()
        .find_map(|l| l.strip_prefix(&format!("{key}=")))
        .unwrap_or_else(|| panic!("no {key} in {probe}"))
        .to_string()
}

#[test]
fn an_mp4_of_hello_has_the_audio_from_0_s_and_one_frame_per_recording_frame() {
    if !have_ffmpeg("an_mp4_of_hello_has_the_audio_from_0_s_and_one_frame_per_recording_frame") {
        return;
    }
    let d = common::scratch("preview", "mp4");
    let mp4 = d.join("hello.mp4");
    let wav = hello_wav();
    let out = run(
        &["preview", s(hello()), "--audio", s(&wav), "-o", s(&mp4)],
        None,
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    eprintln!("{}", text(&out.stdout));
    let gaps = lip_gaps(hello());

    let v = ffprobe(
        &[
            "-select_streams",
            "v:0",
            "-count_frames",
            "-show_entries",
            "stream=codec_name,pix_fmt,width,height,r_frame_rate,start_time,nb_read_frames",
        ],
        &mp4,
    );
    let a = ffprobe(
        &[
            "-select_streams",
            "a:0",
            "-show_entries",
            "stream=codec_name,start_time,duration",
        ],
        &mp4,
    );
    let f = ffprobe(&["-show_entries", "format=duration"], &mp4);
    eprintln!("video: {v}\naudio: {a}\nformat: {f}");
    assert_eq!(field(&v, "codec_name"), "h264");
    assert_eq!(field(&v, "pix_fmt"), "yuv420p");
    assert_eq!(
        (field(&v, "width"), field(&v, "height")),
        ("512".into(), "512".into())
    );
    assert_eq!(field(&v, "r_frame_rate"), "30/1");
    assert_eq!(field(&v, "nb_read_frames"), gaps.len().to_string());
    assert_eq!(field(&a, "codec_name"), "aac");
    let num = |p: &str, k: &str| field(p, k).parse::<f64>().unwrap();
    assert_eq!(num(&v, "start_time"), 0.0, "video starts at 0 s");
    assert_eq!(num(&a, "start_time"), 0.0, "audio starts at 0 s");
    let spec = hound::WavReader::open(&wav).unwrap();
    let audio_s = spec.duration() as f64 / spec.spec().sample_rate as f64;
    let dur = num(&f, "duration");
    assert!(
        (dur - audio_s).abs() < 0.1,
        "the MP4 lasts {dur} s, the audio {audio_s} s"
    );
    assert!((num(&a, "duration") - audio_s).abs() < 0.05, "{a}");

    // The decoded video shows each recording frame at its own time: closed and open lips at
    // the frames the recording has them.
    let (closed, open) = closed_and_open(&gaps, 3);
    for (i, want_open) in closed
        .iter()
        .map(|&i| (i, false))
        .chain(open.iter().map(|&i| (i, true)))
    {
        let png = d.join(format!("decoded-{i}.png"));
        // Video frame i (at i/30 s: 30 fps from 0 s, checked above).
        let select = format!("select=eq(n\\,{i})");
        let o = Command::new("ffmpeg")
            .args([
                "-v",
                "error",
                "-y",
                "-i",
                s(&mp4),
                "-vf",
                &select,
                "-frames:v",
                "1",
            ])
            .arg(&png)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", text(&o.stderr));
        let n = dark_mouth_pixels(&png);
        if want_open {
            assert!(n > 1000, "decoded frame {i} (open): {n} dark pixels");
        } else {
            assert!(n <= 20, "decoded frame {i} (closed): {n} dark pixels");
        }
    }
}

#[test]
fn without_ffmpeg_it_writes_frames_and_says_how_to_make_the_video() {
    let d = common::scratch("preview", "noffmpeg");
    let empty = d.join("bin");
    std::fs::create_dir(&empty).unwrap();
    let mp4 = d.join("out.mp4");
    let out = run(
        &[
            "preview",
            s(hello()),
            "--audio",
            s(&hello_wav()),
            "-o",
            s(&mp4),
        ],
        Some(&empty),
    );
    assert!(out.status.success(), "{}", text(&out.stderr));
    let e = text(&out.stderr);
    assert!(e.contains("ffmpeg was not found"), "{e}");
    assert!(
        e.contains("frame_%05d.png") && e.contains("out.mp4") && e.contains("hello.wav"),
        "{e}"
    );
    assert!(!mp4.exists());
    assert_eq!(pngs(&d.join("out-frames")).len(), lip_gaps(hello()).len());
}

#[test]
fn a_failing_ffmpeg_is_named_with_what_it_said_and_leaves_no_video() {
    let d = common::scratch("preview", "badffmpeg");
    let bin = d.join("bin");
    std::fs::create_dir(&bin).unwrap();
    let fake = bin.join("ffmpeg");
    std::fs::write(
        &fake,
        "#!/bin/sh\necho 'starting up' >&2\necho \"Unknown encoder 'libx264'\" >&2\nexit 1\n",
    )
    .unwrap();
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    }
    let mp4 = d.join("out.mp4");
    let out = run(&["preview", s(hello()), "-o", s(&mp4)], Some(&bin));
    assert!(!out.status.success());
    let e = text(&out.stderr);
    assert!(
        e.contains("ffmpeg failed") && e.contains("Unknown encoder 'libx264'"),
        "{e}"
    );
    assert!(e.contains("out.mp4"), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    let left: Vec<String> = pngs(&d).into_iter().filter(|n| n != "bin").collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}

#[test]
fn bad_inputs_are_named() {
    let d = common::scratch("preview", "bad");
    let fail = |args: &[&str]| {
        let out = run(args, None);
        assert!(!out.status.success(), "{args:?} succeeded");
        let e = text(&out.stderr);
        assert!(!e.contains("panicked"), "{e}");
        e
    };
    let frames = d.join("frames");
    let missing = d.join("missing.json");
    let e = fail(&["preview", s(&missing), "--frames", s(&frames)]);
    assert!(
        e.contains("missing.json") && e.contains("No such file"),
        "{e}"
    );

    // An expression-only FLAME recording has no ARKit weights to draw.
    let layout = Layout::flame(50).unwrap();
    let mut rec = Recording::new(RecordingHeader::new(layout, 30.0)).unwrap();
    rec.push(Frame::zeros(rec.layout().clone(), 0, 0.0).unwrap())
        .unwrap();
    let flame = d.join("flame.json");
    rec.save(&flame).unwrap();
    let e = fail(&["preview", s(&flame), "--frames", s(&frames)]);
    assert!(
        e.contains("flame.json") && e.contains("no `arkit` group") && e.contains("expression"),
        "{e}"
    );

    let empty = synthetic(&d, "empty.json", &[]);
    let e = fail(&["preview", s(&empty), "--frames", s(&frames)]);
    assert!(e.contains("empty.json") && e.contains("no frames"), "{e}");

    let e = fail(&[
        "preview",
        s(hello()),
        "--audio",
        s(&d.join("nope.wav")),
        "--frames",
        s(&frames),
    ]);
    assert!(
        e.contains("--audio") && e.contains("nope.wav") && e.contains("no such file"),
        "{e}"
    );

    let e = fail(&[
        "preview",
        s(hello()),
        "-o",
        s(&d.join("no/such/folder/x.mp4")),
    ]);
    assert!(e.contains("x.mp4") && e.contains("does not exist"), "{e}");
    let e = fail(&[
        "preview",
        s(hello()),
        "--frames",
        s(&d.join("no/such/frames")),
    ]);
    assert!(
        e.contains("--frames") && e.contains("does not exist"),
        "{e}"
    );
    assert!(!frames.exists(), "no frames folder after errors");
}

/// A recording (layout arkit, neck) with frames at `times`, the mouth opening and closing.
fn synthetic(dir: &Path, name: &str, times: &[f64]) -> PathBuf {
    let layout = Layout::new(vec![
        facecast_protocol::Group::Arkit,
        facecast_protocol::Group::Neck,
    ])
    .unwrap();
    let mut rec = Recording::new(RecordingHeader::new(layout, 30.0)).unwrap();
    let jaw = facecast_protocol::arkit_index("jawOpen").unwrap();
    for (k, &t) in times.iter().enumerate() {
        let mut f = Frame::zeros(rec.layout().clone(), (t * 30.0).round() as u64, t).unwrap();
        f.values_mut()[jaw] = (k % 2) as f32 * 0.6;
        rec.push(f).unwrap();
    }
    let p = dir.join(name);
    rec.save(&p).unwrap();
    p
}
