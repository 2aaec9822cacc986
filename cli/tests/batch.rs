//! `facecast batch` end to end on the real binary, with the fixtures' small models (10
//! diffusion steps) and clips cut from the repository's generated speech
//! (`assets/speech/hello.wav`): manifests with bad lines, skipping what is complete, folders
//! and globs, shards, worker kinds, Ctrl-C, and the acceptance test: a 200-line list killed
//! three times at random points and restarted renders every line exactly once, into outputs
//! identical to an uninterrupted run.

mod common;

use std::collections::{BTreeMap, HashMap};
use std::os::unix::fs::MetadataExt;
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

use facecast_protocol::Recording;
use rand::{Rng, SeedableRng};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .output()
        .expect("run facecast")
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn scratch(name: &str) -> common::Scratch {
    common::scratch("batch", name)
}

/// The fixtures' models, converted and bundled once for all tests.
fn model() -> &'static Path {
    static M: OnceLock<PathBuf> = OnceLock::new();
    M.get_or_init(|| common::model_dir("batch").0)
}

/// `seconds` of the generated speech from `start` s, as a 16-bit WAV at its own rate.
fn clip(path: &Path, start: f64, seconds: f64) {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/speech/hello.wav");
    let mut r = hound::WavReader::open(&src).unwrap();
    let spec = r.spec();
    let ch = spec.channels as usize;
    let skip = (start * spec.sample_rate as f64) as usize * ch;
    let n = (seconds * spec.sample_rate as f64) as usize * ch;
    let mut w = hound::WavWriter::create(path, spec).unwrap();
    for v in r.samples::<i16>().skip(skip).take(n) {
        w.write_sample(v.unwrap()).unwrap();
    }
    w.finalize().unwrap();
}

/// `n` different clips `line_NNN.wav` in `dir` (0.3–0.7 s from places across the speech).
fn clips(dir: &Path, n: usize) -> Vec<PathBuf> {
    std::fs::create_dir_all(dir).unwrap();
    (0..n)
        .map(|i| {
            let p = dir.join(format!("line_{i:03}.wav"));
            clip(&p, (i as f64 * 0.173) % 11.0, 0.3 + 0.1 * (i % 5) as f64);
            p
        })
        .collect()
}

/// `facecast batch LIST -o OUT` with the fixture model, `extra`, and 2 workers unless `extra`
/// says.
fn batch(list: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["batch", s(list), "-o", s(out), "--model", s(model())];
    if !extra.contains(&"--workers") {
        args.extend(["--workers", "2"]);
    }
    args.extend_from_slice(extra);
    run(&args)
}

/// The report's rows (CSV) by line number: column name → value.
fn report(path: &Path) -> BTreeMap<usize, HashMap<String, String>> {
    let mut reader = csv::Reader::from_path(path).unwrap();
    let head: Vec<String> = reader.headers().unwrap().iter().map(String::from).collect();
    assert_eq!(
        head,
        [
            "line",
            "output",
            "audio",
            "status",
            "frames",
            "audio_seconds",
            "seconds",
            "error"
        ]
    );
    reader
        .records()
        .map(|r| {
            let row: HashMap<String, String> = head
                .iter()
                .cloned()
                .zip(r.unwrap().iter().map(String::from))
                .collect();
            (row["line"].parse().unwrap(), row)
        })
        .collect()
}

fn status_counts(rows: &BTreeMap<usize, HashMap<String, String>>) -> BTreeMap<String, usize> {
    let mut c = BTreeMap::new();
    for r in rows.values() {
        *c.entry(r["status"].clone()).or_insert(0) += 1;
    }
    c
}

/// Every output below `dir` (relative name → bytes), hidden files and reports left out.
fn outputs(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut m = BTreeMap::new();
    if !dir.exists() {
        return m;
    }
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let name = p.file_name().unwrap().to_string_lossy().into_owned();
            if p.is_dir() {
                stack.push(p);
            } else if !name.starts_with('.') && !name.starts_with("batch-report") {
                let rel = p.strip_prefix(dir).unwrap().to_string_lossy().into_owned();
                m.insert(rel, std::fs::read(&p).unwrap());
            }
        }
    }
    m
}

/// Inode of every output below `dir`: a file rendered again is a new file (atomic rename).
fn inodes(dir: &Path) -> BTreeMap<String, u64> {
    outputs(dir)
        .into_keys()
        .map(|k| {
            let ino = std::fs::metadata(dir.join(&k)).unwrap().ino();
            (k, ino)
        })
        .collect()
}

fn key_of(path: &Path) -> String {
    let rec = Recording::load(path).unwrap();
    rec.header().metadata["batch"]["key"]
        .as_str()
        .unwrap()
        .to_string()
}

#[test]
fn a_manifest_renders_its_good_lines_reports_the_bad_ones_and_resumes() {
    let d = scratch("manifest");
    let audio = d.join("audio");
    clips(&audio, 2);
    std::fs::write(audio.join("noise.wav"), b"RIFF this is not a wave file").unwrap();
    let manifest = d.join("lines.csv");
    std::fs::write(
        &manifest,
        "audio,output,seed,guidance,text,character,style\n\
         audio/line_000.wav,greet,,,\"Hello, world\",Ann,\n\
         audio/line_001.wav,fr/b_take2,7,0.5,\"She said \"\"no\"\"\",Bob,\n\
         audio/missing.wav,missing,,,,,\n\
         audio/line_000.wav,short_row\n\
         audio/noise.wav,noise,,,,,\n\
         audio/line_001.wav,loud,,20,,,\n\
         audio/line_001.wav,greet,,,,,\n\
         audio/line_001.wav,style9,,,,,9\n",
    )
    .unwrap();
    let out = d.join("out");
    let o = batch(&manifest, &out, &[]);
    let err = stderr(&o);
    assert!(!o.status.success(), "bad lines must fail the run:\n{err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(err.contains("6 of 8 lines failed"), "{err}");
    let rows = report(&out.join("batch-report.csv"));
    let st = |l: usize| rows[&l]["status"].clone();
    let e = |l: usize| rows[&l]["error"].clone();
    assert_eq!((st(1), st(2)), ("rendered".into(), "rendered".into()));
    assert!(
        e(3).contains("missing.wav") && e(3).contains("No such file"),
        "{}",
        e(3)
    );
    assert!(
        e(4).contains("manifest line 5: 2 fields, the header has 7"),
        "{}",
        e(4)
    );
    assert!(e(5).contains("noise.wav"), "{}", e(5));
    assert!(e(6).contains("guidance 20 is outside"), "{}", e(6));
    assert!(e(7).contains("also line 1's"), "{}", e(7));
    assert!(
        e(8).contains("identity 9 is outside the model's 8 styles"),
        "{}",
        e(8)
    );
    for l in 3..=8 {
        assert_eq!(st(l), "failed", "line {l}");
    }
    assert_eq!(rows[&1]["output"], "greet.json");
    let greet = out.join("greet.json");
    let rec = Recording::load(&greet).unwrap();
    assert_eq!(rows[&1]["frames"], rec.frames().len().to_string());
    let meta = &rec.header().metadata;
    assert_eq!(meta["audio"], "audio/line_000.wav");
    assert_eq!(meta["batch"]["columns"]["text"], "Hello, world");
    assert_eq!(meta["batch"]["columns"]["character"], "Ann");
    assert_eq!(meta["batch"]["key"].as_str().unwrap().len(), 64);
    let take2 = Recording::load(&out.join("fr/b_take2.json")).unwrap();
    assert_eq!(take2.header().seed, Some(7));
    assert_eq!(
        take2.header().metadata["batch"]["settings"]["guidance"],
        0.5
    );
    assert_eq!(
        take2.header().metadata["batch"]["columns"]["text"],
        "She said \"no\""
    );

    // Again: both complete lines are skipped, their files untouched.
    let before = inodes(&out);
    let o = batch(&manifest, &out, &["--report", s(&d.join("again.json"))]);
    assert!(!o.status.success());
    let again: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("again.json")).unwrap()).unwrap();
    assert_eq!(
        (again["skipped"].as_u64(), again["failed"].as_u64()),
        (Some(2), Some(6))
    );
    assert_eq!(again["lines"][0]["status"], "skipped");
    assert_eq!(again["lines"][0]["frames"], rec.frames().len());
    assert_eq!(inodes(&out), before);

    // A changed setting, or changed audio content, renders that line (and only it) again.
    let text = std::fs::read_to_string(&manifest).unwrap();
    let good = "audio,output,seed,guidance,text,character,style\n";
    let keep: Vec<&str> = text.lines().skip(1).take(2).collect();
    std::fs::write(
        &manifest,
        format!("{good}{}\n{}\n", keep[0], keep[1].replace(",7,", ",8,")),
    )
    .unwrap();
    let key_before = key_of(&out.join("fr/b_take2.json"));
    let o = batch(&manifest, &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows = report(&out.join("batch-report.csv"));
    assert_eq!((st_of(&rows, 1), st_of(&rows, 2)), ("skipped", "rendered"));
    assert_ne!(key_of(&out.join("fr/b_take2.json")), key_before);
    clip(&audio.join("line_000.wav"), 5.0, 0.4);
    let o = batch(&manifest, &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows = report(&out.join("batch-report.csv"));
    assert_eq!((st_of(&rows, 1), st_of(&rows, 2)), ("rendered", "skipped"));
    // --force renders everything.
    let o = batch(&manifest, &out, &["--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows = report(&out.join("batch-report.csv"));
    assert_eq!(status_counts(&rows)["rendered"], 2);
}

fn st_of(rows: &BTreeMap<usize, HashMap<String, String>>, l: usize) -> &str {
    rows[&l]["status"].as_str()
}

#[test]
fn folders_and_globs_name_outputs_below_their_root() {
    let d = scratch("folders");
    let lib = d.join("lib");
    clips(&lib.join("fr/intro"), 2);
    clips(&lib, 1);
    clip(&lib.join(".hidden.wav"), 0.0, 0.3);
    std::fs::write(lib.join("notes.txt"), "not audio").unwrap();
    let out = d.join("out");
    let o = batch(&lib, &out, &["--format", "csv"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let got: Vec<String> = outputs(&out).into_keys().collect();
    assert_eq!(
        got,
        [
            "fr/intro/line_000.csv",
            "fr/intro/line_001.csv",
            "line_000.csv"
        ]
    );
    let rec = Recording::load(&out.join("fr/intro/line_001.csv")).unwrap();
    assert_eq!(rec.header().metadata["audio"], "fr/intro/line_001.wav");
    let pattern = format!("{}/**/line_00[1-9].wav", s(&lib));
    let out2 = d.join("out2");
    let o = batch(Path::new(&pattern), &out2, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let got: Vec<String> = outputs(&out2).into_keys().collect();
    assert_eq!(got, ["fr/intro/line_001.json"]);
    let o = batch(Path::new(&format!("{}/*.flac", s(&lib))), &out2, &[]);
    assert!(stderr(&o).contains("no file matches"), "{}", stderr(&o));
}

#[test]
fn shards_and_worker_kinds_make_the_same_bytes() {
    let d = scratch("shards");
    clips(&d.join("audio"), 7);
    let list = d.join("audio");
    let whole = d.join("whole");
    let o = batch(&list, &whole, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let reference = outputs(&whole);
    assert_eq!(reference.len(), 7);
    // Three shards into one folder: each renders its own lines, together all of them.
    let union = d.join("union");
    let mut seen = 0;
    for i in 0..3 {
        let o = batch(
            &list,
            &union,
            &["--shard", &format!("{i}/3"), "--workers", "1"],
        );
        assert!(o.status.success(), "{}", stderr(&o));
        let rows = report(&union.join(format!("batch-report-{i}-of-3.csv")));
        assert!(rows.values().all(|r| r["status"] == "rendered"));
        seen += rows.len();
    }
    assert_eq!(seen, 7);
    assert_eq!(outputs(&union), reference);
    // One thread worker on two threads, and two thread workers.
    for (kind, workers, threads) in [("thread", "1", "2"), ("thread", "2", "1")] {
        let out = d.join(format!("{kind}-{workers}"));
        let o = batch(
            &list,
            &out,
            &[
                "--worker-kind",
                kind,
                "--workers",
                workers,
                "--threads",
                threads,
            ],
        );
        assert!(o.status.success(), "{}", stderr(&o));
        assert_eq!(outputs(&out), reference, "{kind} × {workers}");
    }
    let o = batch(&list, &union, &["--shard", "3/3"]);
    assert!(stderr(&o).contains("need 0 ≤ I < N"), "{}", stderr(&o));
}

#[test]
fn a_model_that_does_not_load_stops_the_batch_with_its_error() {
    let d = scratch("badmodel");
    clips(&d.join("audio"), 1);
    let bad = d.join("holistic.json");
    std::fs::write(&bad, "{\"format\": \"something else\"}").unwrap();
    let o = run(&[
        "batch",
        s(&d.join("audio")),
        "-o",
        s(&d.join("out")),
        "--model",
        s(&bad),
    ]);
    assert!(!o.status.success());
    let err = stderr(&o);
    assert!(
        err.contains("holistic.json") && !err.contains("panicked"),
        "{err}"
    );
}

#[test]
fn the_list_and_the_audio_are_never_overwritten() {
    let d = scratch("inputs");
    let audio = clips(&d.join("audio"), 1);
    let list = d.join("lines.csv");
    let text = format!(
        "audio,output\n{},x\n{},../lines\n",
        s(&audio[0]),
        s(&audio[0])
    );
    std::fs::write(&list, &text).unwrap();
    // The report on the list: refused before anything is rendered.
    let o = batch(&list, &d, &["--report", s(&list)]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("the list"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&list).unwrap(), text);
    // An output name that leaves the output folder fails that line alone.
    let o = batch(&list, &d.join("out"), &[]);
    assert!(!o.status.success(), "a failed line makes the run fail");
    assert_eq!(std::fs::read_to_string(&list).unwrap(), text);
    assert!(d.join("out/x.json").exists());
}

/// SIGINT to the whole process group, as a terminal's Ctrl-C.
fn interrupt_group(pid: u32) {
    let st = Command::new("kill")
        .args(["-INT", "--", &format!("-{pid}")])
        .status()
        .unwrap();
    assert!(st.success());
}

#[test]
fn ctrl_c_finishes_the_lines_in_flight_and_keeps_the_report() {
    let d = scratch("ctrlc");
    clips(&d.join("audio"), 60);
    let out = d.join("out");
    let child = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args([
            "batch",
            s(&d.join("audio")),
            "-o",
            s(&out),
            "--model",
            s(model()),
            "--workers",
            "2",
        ])
        .process_group(0)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while outputs(&out).is_empty() {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "no output after 60 s"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    interrupt_group(child.id());
    let o = child.wait_with_output().unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(130), "{err}");
    assert!(err.contains("stopping after the lines in flight"), "{err}");
    let rows = report(&out.join("batch-report.csv"));
    let c = status_counts(&rows);
    assert!(c.get("pending").copied().unwrap_or(0) > 0, "{c:?}");
    assert!(!c.contains_key("failed"), "{c:?}: {err}");
    // Every line the report calls rendered is complete, and no other output or temporary
    // file exists: the lines in flight were finished, nothing was cut.
    let done: Vec<String> = rows
        .values()
        .filter(|r| r["status"] == "rendered")
        .map(|r| r["output"].clone())
        .collect();
    let files: Vec<String> = outputs(&out).into_keys().collect();
    assert_eq!(files, done);
    let hidden = std::fs::read_dir(&out)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with('.')
        })
        .count();
    assert_eq!(hidden, 0);
    let o = batch(&d.join("audio"), &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows = report(&out.join("batch-report.csv"));
    assert_eq!(status_counts(&rows)["skipped"], done.len());
    assert_eq!(outputs(&out).len(), 60);
}

#[test]
fn a_worker_process_killed_fails_its_line_and_the_rest_go_on() {
    let d = scratch("workerkill");
    clips(&d.join("audio"), 30);
    let out = d.join("out");
    let child = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args([
            "batch",
            s(&d.join("audio")),
            "-o",
            s(&out),
            "--model",
            s(model()),
        ])
        .args(["--workers", "1"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while outputs(&out).is_empty() {
        assert!(
            t.elapsed() < Duration::from_secs(60),
            "no output after 60 s"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    // As the out-of-memory killer would: SIGKILL to the worker process, not the batch.
    let pgrep = Command::new("pgrep")
        .args(["-P", &child.id().to_string()])
        .output()
        .unwrap();
    let workers = String::from_utf8_lossy(&pgrep.stdout).trim().to_string();
    assert_eq!(workers.lines().count(), 1, "worker processes: {workers:?}");
    let st = Command::new("kill")
        .args(["-KILL", &workers])
        .status()
        .unwrap();
    assert!(st.success());
    let o = child.wait_with_output().unwrap();
    let err = stderr(&o);
    assert!(err.contains("1 of 30 lines failed"), "{err}");
    let rows = report(&out.join("batch-report.csv"));
    let failed: Vec<_> = rows.values().filter(|r| r["status"] == "failed").collect();
    assert_eq!(failed.len(), 1);
    assert!(
        failed[0]["error"].contains("the worker process ended (signal: 9"),
        "{}",
        failed[0]["error"]
    );
    assert_eq!(status_counts(&rows)["rendered"], 29);
    // The failed line has no output, unless the worker died between writing it and saying so
    // (it is complete then, and the next run skips it).
    let files = outputs(&out);
    let failed_output = files.contains_key(&failed[0]["output"]);
    assert_eq!(files.len(), 29 + failed_output as usize);
    let o = batch(&d.join("audio"), &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows = report(&out.join("batch-report.csv"));
    assert_eq!(status_counts(&rows)["skipped"], 29 + failed_output as usize);
    assert_eq!(outputs(&out).len(), 30);
}

/// The acceptance test: 200 lines, the batch killed (SIGKILL, no chance to clean up) at three
/// random points and restarted each time. Every line is rendered exactly once (a file, once
/// written, is never written again: same inode) and the outputs equal an uninterrupted run's
/// byte for byte.
#[test]
fn killed_three_times_every_line_is_rendered_once_and_identically() {
    let d = scratch("kill");
    let audio = d.join("audio");
    let wavs = clips(&audio, 200);
    let manifest = d.join("lines.csv");
    let mut text = String::from("audio,output,text\n");
    for (i, w) in wavs.iter().enumerate() {
        text.push_str(&format!("{},take/{i:03},\"line {i}, take 1\"\n", s(w)));
    }
    std::fs::write(&manifest, text).unwrap();

    let reference_dir = d.join("reference");
    let t = Instant::now();
    let o = batch(&manifest, &reference_dir, &[]);
    let whole = t.elapsed();
    assert!(o.status.success(), "{}", stderr(&o));
    let reference = outputs(&reference_dir);
    assert_eq!(reference.len(), 200);

    let out = d.join("killed");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(26);
    let mut written: BTreeMap<String, u64> = BTreeMap::new();
    for k in 0..3 {
        let mut child = Command::new(env!("CARGO_BIN_EXE_facecast"))
            .args([
                "batch",
                s(&manifest),
                "-o",
                s(&out),
                "--model",
                s(model()),
                "--workers",
                "2",
            ])
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        // Somewhere in the first 20–30 % of an uninterrupted run's time: each run makes
        // progress and none gets to the end.
        let at = whole.mul_f64(rng.random_range(0.2..0.3));
        std::thread::sleep(at);
        child.kill().unwrap();
        child.wait().unwrap();
        // A line in flight whose worker was already renaming its output when the batch died
        // lands a moment later (once, complete); a restart comes later than that.
        std::thread::sleep(Duration::from_millis(300));
        let now = inodes(&out);
        for (name, ino) in &written {
            assert_eq!(
                now.get(name),
                Some(ino),
                "{name} was written again (kill {k})"
            );
        }
        assert!(now.len() > written.len(), "kill {k}: no progress");
        eprintln!("kill {k} after {at:?}: {} of 200 lines done", now.len());
        written = now;
    }
    assert!(
        written.len() < 200,
        "the kills came too late to test anything"
    );
    let o = batch(&manifest, &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let rows = report(&out.join("batch-report.csv"));
    let c = status_counts(&rows);
    assert_eq!(c.get("skipped").copied(), Some(written.len()), "{c:?}");
    assert_eq!(
        c.get("rendered").copied(),
        Some(200 - written.len()),
        "{c:?}"
    );
    let now = inodes(&out);
    for (name, ino) in &written {
        assert_eq!(now.get(name), Some(ino), "{name} was written again");
    }
    assert_eq!(outputs(&out), reference);
}

#[test]
fn a_line_with_its_own_settings_renders_as_a_freshly_loaded_model_would() {
    let d = scratch("restyle");
    clips(&d.join("audio"), 1);
    let lines = "audio,output,seed,guidance,style\n\
                 audio/line_000.wav,plain,,,\n\
                 audio/line_000.wav,styled,7,0.5,3\n";
    let both = d.join("both.csv");
    std::fs::write(&both, lines).unwrap();
    // One worker: the second line's seed, guidance and style are set on the model loaded for
    // the first.
    let o = batch(&both, &d.join("out"), &["--workers", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Alone, the same line is the first its worker loads a model for.
    let alone = d.join("alone.csv");
    std::fs::write(
        &alone,
        "audio,output,seed,guidance,style\naudio/line_000.wav,styled,7,0.5,3\n",
    )
    .unwrap();
    let o = batch(&alone, &d.join("fresh"), &["--workers", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let frames = |p: PathBuf| Recording::load(&p).unwrap().frames().to_vec();
    let styled = frames(d.join("out/styled.json"));
    assert_eq!(styled, frames(d.join("fresh/styled.json")));
    assert_ne!(styled, frames(d.join("out/plain.json")));
}
