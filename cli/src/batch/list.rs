//! What `facecast batch LIST` renders: the lines of a folder, a glob, or a CSV/JSON manifest.
//!
//! Every line gets a number (its position in the list, from 1) and an output name relative to
//! the output folder. A line that cannot be read (a bad CSV row, a bad seed) is kept, with its
//! error, so it appears in the report instead of stopping the batch.

use std::path::{Component, Path, PathBuf};

use anyhow::{anyhow, bail, Context, Result};
use facecast_model::diffusion::Sampling;
use facecast_model::synth::bundle::{GUIDANCE_RANGE, MAX_IDENTITY};
use serde_json::{Map, Value};

/// Extensions a folder listing takes as audio (the readers of `facecast_engine::audio`).
pub const AUDIO_EXTENSIONS: &[&str] = &["wav", "wave", "flac", "mp3", "ogg", "oga"];

/// Per-line choices that override the command line's.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Overrides {
    pub seed: Option<u64>,
    pub identity: Option<usize>,
    pub guidance: Option<f64>,
    pub steps: Option<String>,
}

#[derive(Debug, Clone)]
pub struct Line {
    /// Position in the list, from 1 (the report's `line`).
    pub number: usize,
    /// The file to read.
    pub audio: PathBuf,
    /// The audio as the list names it (written into the output's metadata).
    pub audio_label: String,
    /// Output file, relative to the output folder, with its extension.
    pub output: String,
    pub overrides: Overrides,
    /// Manifest columns that are not settings (`text`, ...), copied into the output.
    pub columns: Map<String, Value>,
    /// Why this line cannot be rendered, found while reading the list.
    pub error: Option<String>,
}

/// The output format of lines whose name does not say (`--format`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    Json,
    Csv,
}

impl Format {
    pub fn extension(self) -> &'static str {
        match self {
            Format::Json => "json",
            Format::Csv => "csv",
        }
    }
}

/// Reads LIST: a folder (its audio files, recursively), a manifest (`.csv` or `.json`), or a
/// glob pattern (`*`, `?`, `[...]`, `**`: the `glob` crate's syntax).
pub fn read(list: &str, format: Format) -> Result<Vec<Line>> {
    let path = Path::new(list);
    let mut lines = if path.is_dir() {
        let files = walk(path)?;
        if files.is_empty() {
            bail!(
                "{}: no audio files ({}) in this folder or below it",
                path.display(),
                AUDIO_EXTENSIONS.join(", ")
            );
        }
        from_files(path, files, format)
    } else if path.is_file() {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase());
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading the list {}", path.display()))?;
        let base = path.parent().unwrap_or(Path::new(""));
        match ext.as_deref() {
            Some("csv") => from_csv(&text, base, format)?,
            Some("json") => from_json(&text, base, format)
                .with_context(|| format!("the list {}", path.display()))?,
            _ => bail!(
                "{}: a list is a folder, a glob, or a manifest ending in .csv or .json",
                path.display()
            ),
        }
    } else if is_glob(list) {
        let (root, files) = glob(list)?;
        from_files(&root, files, format)
    } else {
        bail!("{list}: no such folder or manifest (and not a glob pattern)");
    };
    mark_duplicates(&mut lines);
    Ok(lines)
}

/// Audio files under `root`, sorted, hidden entries skipped (temporary outputs start with a
/// dot); symbolic links to folders are not followed (no loops).
fn walk(root: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let walk = walkdir::WalkDir::new(root)
        .min_depth(1)
        .into_iter()
        .filter_entry(|e| !is_hidden(e));
    for e in walk {
        let e = e.with_context(|| format!("listing {}", root.display()))?;
        if is_audio(e.path()) && e.path().is_file() {
            out.push(e.into_path());
        }
    }
    out.sort();
    Ok(out)
}

fn is_audio(p: &Path) -> bool {
    p.extension().is_some_and(|e| {
        AUDIO_EXTENSIONS
            .iter()
            .any(|a| e.to_string_lossy().eq_ignore_ascii_case(a))
    })
}

/// Lines for `files` under `root`: each output is the file's path below `root`, extension
/// replaced (`fr/intro/001.wav` → `fr/intro/001.json`).
fn from_files(root: &Path, files: Vec<PathBuf>, format: Format) -> Vec<Line> {
    files
        .into_iter()
        .enumerate()
        .map(|(i, f)| {
            let rel = f.strip_prefix(root).unwrap_or(&f).to_path_buf();
            let label = rel.to_string_lossy().into_owned();
            let output = rel
                .with_extension(format.extension())
                .to_string_lossy()
                .into_owned();
            Line {
                number: i + 1,
                audio: f,
                audio_label: label,
                output,
                overrides: Overrides::default(),
                columns: Map::new(),
                error: None,
            }
        })
        .collect()
}

/// The second and later lines writing the same output get an error naming the first.
fn mark_duplicates(lines: &mut [Line]) {
    let mut seen = std::collections::HashMap::new();
    for l in lines.iter_mut() {
        if l.error.is_some() {
            continue;
        }
        if let Some(first) = seen.get(&l.output) {
            l.error = Some(format!(
                "output {} is also line {first}'s: give each line its own output name",
                l.output
            ));
        } else {
            seen.insert(l.output.clone(), l.number);
        }
    }
}

/// The output name of a line: `given` (a relative path inside the output folder; `.json` or
/// `.csv` kept, anything else gets `format`'s extension) or the audio's name.
fn output_name(given: Option<&str>, audio: &str, format: Format) -> Result<String, String> {
    let name = match given {
        Some(g) => g.trim().to_string(),
        None => Path::new(audio)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default(),
    };
    if name.is_empty() {
        return Err("the output name is empty".into());
    }
    let p = Path::new(&name);
    if !p
        .components()
        .all(|c| matches!(c, Component::Normal(s) if !s.to_string_lossy().starts_with('.')))
    {
        return Err(format!(
            "output `{name}`: must be a relative path inside the output folder, without `..` or names starting with a dot"
        ));
    }
    // One spelling per file (`fr//x`, `fr/./x` and `fr/x/` are `fr/x`), so that duplicates and
    // shards see the same name.
    let name: String = p
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect::<Vec<_>>()
        .join("/");
    let keep = Path::new(&name)
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("json") || e.eq_ignore_ascii_case("csv"));
    Ok(if keep {
        name
    } else {
        format!("{name}.{}", format.extension())
    })
}

/// The setting a manifest column (or JSON key) is, if any.
fn setting_of(column: &str) -> Option<&'static str> {
    Some(match column.trim().to_ascii_lowercase().as_str() {
        "audio" | "path" | "file" => "audio",
        "output" | "name" => "output",
        "seed" => "seed",
        "identity" | "style" => "identity",
        "guidance" => "guidance",
        "steps" => "steps",
        _ => return None,
    })
}

/// One override from its text; errors name the column.
fn set_override(o: &mut Overrides, setting: &str, v: &str) -> Result<(), String> {
    let v = v.trim();
    if v.is_empty() {
        return Ok(());
    }
    match setting {
        "seed" => {
            o.seed = Some(
                v.parse()
                    .map_err(|e| format!("seed `{v}`: {e} (a whole number from 0)"))?,
            )
        }
        "identity" => {
            let i: usize = v
                .parse()
                .map_err(|e| format!("identity `{v}`: {e} (a style number from 0)"))?;
            if i > MAX_IDENTITY {
                return Err(format!(
                    "identity {i} is outside the accepted 0..={MAX_IDENTITY}"
                ));
            }
            o.identity = Some(i);
        }
        "guidance" => {
            let g: f64 = v.parse().map_err(|e| format!("guidance `{v}`: {e}"))?;
            if !GUIDANCE_RANGE.contains(&g) {
                return Err(format!(
                    "guidance {v} is outside the accepted {}..={}",
                    GUIDANCE_RANGE.start(),
                    GUIDANCE_RANGE.end()
                ));
            }
            o.guidance = Some(g);
        }
        "steps" => {
            Sampling::parse(v, 0.0).map_err(|e| format!("steps `{v}`: {e}"))?;
            o.steps = Some(v.to_string());
        }
        _ => unreachable!("only settings are overridden"),
    }
    Ok(())
}

/// An audio path from a manifest: relative ones are relative to the manifest's folder.
fn resolve(base: &Path, audio: &str) -> PathBuf {
    let p = Path::new(audio);
    if p.is_absolute() {
        p.to_path_buf()
    } else {
        base.join(p)
    }
}

/// A line from a manifest entry's `(column, text)` cells; `number` from 1.
fn line_of(
    number: usize,
    cells: Vec<(String, Value)>,
    base: &Path,
    format: Format,
    error: Option<String>,
) -> Line {
    let mut audio = None;
    let mut output = None;
    let mut overrides = Overrides::default();
    let mut columns = Map::new();
    let mut errors: Vec<String> = error.into_iter().collect();
    for (col, v) in cells {
        let text = match &v {
            Value::String(s) => s.clone(),
            Value::Null => String::new(),
            other => other.to_string(),
        };
        match setting_of(&col) {
            Some("audio") => audio = Some(text.trim().to_string()).filter(|s| !s.is_empty()),
            Some("output") => output = Some(text).filter(|s| !s.trim().is_empty()),
            Some(s) => {
                if let Err(e) = set_override(&mut overrides, s, &text) {
                    errors.push(e);
                }
            }
            None => {
                columns.insert(col, v);
            }
        }
    }
    let audio_label = audio.clone().unwrap_or_default();
    if audio.is_none() && errors.is_empty() {
        errors.push("no audio given".into());
    }
    let out = output_name(output.as_deref(), &audio_label, format);
    let output = match out {
        Ok(o) => o,
        Err(e) => {
            if audio.is_some() {
                errors.push(e);
            }
            format!("line-{number}.{}", format.extension())
        }
    };
    Line {
        number,
        audio: resolve(base, &audio_label),
        audio_label,
        output,
        overrides,
        columns,
        error: (!errors.is_empty()).then(|| errors.join("; ")),
    }
}

const STRAY_QUOTE: &str =
    "a quote inside an unquoted field (quote the whole field and double the quote)";

/// The records of a CSV manifest (RFC 4180, read by the `csv` crate), each with the file line
/// it starts on (from 1). Rows may have any number of fields: the caller checks them against
/// the header, so a short row is that line's error. A leading UTF-8 byte-order mark is dropped.
fn csv_records(text: &str) -> Vec<(usize, Result<Vec<String>, String>)> {
    let text = text.strip_prefix('\u{feff}').unwrap_or(text);
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(false)
        .flexible(true)
        .from_reader(text.as_bytes());
    let mut out = Vec::new();
    let mut record = csv::StringRecord::new();
    loop {
        // Where the reader stands: the end of the previous record, so before any blank lines
        // (which the crate skips) and the rest of a CRLF.
        let before = reader.position().clone();
        let read = reader.read_record(&mut record);
        if matches!(read, Ok(false)) {
            break;
        }
        let at = before.byte() as usize;
        let gap = text.as_bytes()[at..]
            .iter()
            .take_while(|&&b| b == b'\r' || b == b'\n')
            .count();
        let start = at + gap;
        let line = before.line() as usize + text[at..start].matches('\n').count();
        let end = reader.position().byte() as usize;
        out.push((
            line,
            match read {
                // The crate reads a stray quote as text, and a quoted field left open as running
                // to the end of the file: an odd count of quotes in a record says either (only
                // the last record can be the second).
                Ok(_) if text.get(start..end).unwrap_or("").matches('"').count() % 2 == 1 => {
                    Err(if end < text.len() {
                        format!("manifest line {line}: {STRAY_QUOTE}")
                    } else {
                        format!(
                            "manifest line {line}: a quoted field is not closed, or {STRAY_QUOTE}"
                        )
                    })
                }
                Ok(_) => Ok(record.iter().map(str::to_string).collect()),
                Err(e) => Err(format!("manifest line {line}: {e}")),
            },
        ));
    }
    out
}

fn from_csv(text: &str, base: &Path, format: Format) -> Result<Vec<Line>> {
    let mut records = csv_records(text).into_iter();
    let header = match records.next() {
        Some((_, Ok(h))) => h,
        Some((_, Err(e))) => bail!("the manifest's header row: {e}"),
        None => bail!("the manifest is empty: its first row names the columns (audio, output, seed, identity, guidance, steps, text)"),
    };
    let names: Vec<String> = header.iter().map(|s| s.trim().to_string()).collect();
    if !names.iter().any(|n| setting_of(n) == Some("audio")) {
        bail!(
            "the manifest has no `audio` column (its columns: {})",
            names.join(", ")
        );
    }
    let mut lines = Vec::new();
    for (file_line, r) in records {
        let number = lines.len() + 1;
        let line = match r {
            Ok(fields) if fields.len() == 1 && fields[0].trim().is_empty() => continue,
            Ok(fields) if fields.len() != names.len() => line_of(
                number,
                vec![],
                base,
                format,
                Some(format!(
                    "manifest line {file_line}: {} fields, the header has {}",
                    fields.len(),
                    names.len()
                )),
            ),
            Ok(fields) => line_of(
                number,
                names
                    .iter()
                    .cloned()
                    .zip(fields.into_iter().map(Value::String))
                    .collect(),
                base,
                format,
                None,
            ),
            Err(e) => line_of(number, vec![], base, format, Some(e)),
        };
        lines.push(line);
    }
    Ok(lines)
}

fn from_json(text: &str, base: &Path, format: Format) -> Result<Vec<Line>> {
    let v: Value = serde_json::from_str(text).context("not valid JSON")?;
    let entries = match v {
        Value::Array(a) => a,
        Value::Object(mut o) => match o.remove("lines") {
            Some(Value::Array(a)) => a,
            _ => bail!("a JSON manifest is an array of lines, or an object with a `lines` array"),
        },
        _ => bail!("a JSON manifest is an array of lines, or an object with a `lines` array"),
    };
    Ok(entries
        .into_iter()
        .enumerate()
        .map(|(i, e)| match e {
            Value::Object(o) => line_of(i + 1, o.into_iter().collect(), base, format, None),
            other => line_of(
                i + 1,
                vec![],
                base,
                format,
                Some(format!(
                    "line {}: an object with `audio` was expected, not {other}",
                    i + 1
                )),
            ),
        })
        .collect())
}

/// Whether `s` holds a glob metacharacter (those `glob::Pattern::escape` escapes).
fn is_glob(s: &str) -> bool {
    glob::Pattern::escape(s) != s
}

/// Whether a walked entry's name starts with a dot (the walk's root excepted).
fn is_hidden(e: &walkdir::DirEntry) -> bool {
    e.depth() > 0 && e.file_name().as_encoded_bytes().starts_with(b".")
}

/// Files matching `pattern` (the `glob` crate's syntax), sorted, and the folder before its
/// first wildcard (outputs are named below it). As in shells, a wildcard does not match a
/// leading dot. The files are walkdir's, matched with `glob::Pattern`: `glob::glob` follows
/// symbolic links to folders, into loops (rust-lang/glob#62), and with its leading-dot option
/// panics on a name that is not UTF-8 (rust-lang/glob#162).
fn glob(pattern: &str) -> Result<(PathBuf, Vec<PathBuf>)> {
    let invalid = |e: glob::PatternError| {
        anyhow!(
            "{pattern}: not a valid glob pattern: {} (at character {})",
            e.msg,
            e.pos + 1
        )
    };
    glob::Pattern::new(pattern).map_err(invalid)?;
    let (mut root, mut rest) = (PathBuf::new(), PathBuf::new());
    for c in Path::new(pattern).components() {
        if rest.as_os_str().is_empty() && !is_glob(&c.as_os_str().to_string_lossy()) {
            root.push(c);
        } else {
            rest.push(c);
        }
    }
    let rest = rest.to_string_lossy().into_owned();
    let matcher = glob::Pattern::new(&rest).map_err(invalid)?;
    let options = glob::MatchOptions {
        case_sensitive: true,
        require_literal_separator: true,
        require_literal_leading_dot: true,
    };
    let parts: Vec<&str> = rest.split('/').collect();
    // Without `**`, no deeper than the pattern; hidden folders are walked only for a pattern
    // that names one.
    let depth = if parts.contains(&"**") {
        usize::MAX
    } else {
        parts.len()
    };
    let dots = parts.iter().any(|p| p.starts_with('.'));
    if root.as_os_str().is_empty() {
        root.push(".");
    }
    let mut out = Vec::new();
    let mut root_error = None;
    let walk = walkdir::WalkDir::new(&root)
        .min_depth(1)
        .max_depth(depth)
        .into_iter()
        .filter_entry(|e| dots || !is_hidden(e));
    for e in walk {
        let e = match e {
            Ok(e) => e,
            Err(e) => {
                // As in shells, a folder that cannot be read has no matches.
                if e.depth() == 0 {
                    root_error = Some(e);
                }
                continue;
            }
        };
        let path = e.path();
        let rel = path.strip_prefix(&root).unwrap_or(path);
        if matcher.matches_with(&rel.to_string_lossy(), options) && path.is_file() {
            out.push(e.into_path());
        }
    }
    out.sort();
    if out.is_empty() {
        match root_error {
            Some(e) => bail!("{pattern}: no file matches ({e})"),
            None => bail!("{pattern}: no file matches"),
        }
    }
    Ok((root, out))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn globs_match_below_their_root() {
        let d = std::env::temp_dir().join(format!("facecast-glob-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        for f in [
            "v/b.wav",
            "v/a.wav",
            "v/notes.txt",
            "v/.hidden.wav",
            "v/fr/line_07.wav",
            "v/fr/line_7.wav",
            "v/fr/intro/c1.wav",
            "v/.cache/x.wav",
        ] {
            let p = d.join(f);
            std::fs::create_dir_all(p.parent().unwrap()).unwrap();
            std::fs::write(p, b"").unwrap();
        }
        // A loop: a walk that followed links to folders would never end.
        std::os::unix::fs::symlink("..", d.join("v/fr/up")).unwrap();
        let g = |p: &str| {
            let pattern = format!("{}/{p}", d.display());
            glob(&pattern).map(|(root, files)| {
                let names: Vec<String> = files
                    .iter()
                    .map(|f| f.strip_prefix(&root).unwrap().display().to_string())
                    .collect();
                (root, names)
            })
        };
        let (root, names) = g("v/*").unwrap();
        assert_eq!(root, d.join("v"));
        assert_eq!(names, ["a.wav", "b.wav", "notes.txt"]);
        assert_eq!(
            g("v/**/*.wav").unwrap().1,
            [
                "a.wav",
                "b.wav",
                "fr/intro/c1.wav",
                "fr/line_07.wav",
                "fr/line_7.wav"
            ]
        );
        assert_eq!(g("v/fr/line_??.wav").unwrap().1, ["line_07.wav"]);
        assert_eq!(g("v/[!a]*.wav").unwrap().1, ["b.wav"]);
        assert_eq!(g("v/*/intro/*").unwrap().1, ["fr/intro/c1.wav"]);
        // A pattern that names a hidden entry finds it.
        assert_eq!(g("v/.cache/*.wav").unwrap().1, ["x.wav"]);
        assert_eq!(g("v/.*.wav").unwrap().1, [".hidden.wav"]);
        let e = g("v/*.flac").unwrap_err().to_string();
        assert!(e.ends_with("v/*.flac: no file matches"), "{e}");
        let e = g("missing/*.wav").unwrap_err().to_string();
        assert!(
            e.contains("no file matches (") && e.contains("missing"),
            "{e}"
        );
        for bad in ["v/x[.wav", "v/a**.wav"] {
            let e = g(bad).unwrap_err().to_string();
            assert!(e.contains("not a valid glob pattern"), "{e}");
        }
        std::fs::remove_dir_all(&d).unwrap();
        assert!(is_glob("a*") && is_glob("[ab]") && !is_glob("plain/path.wav"));
    }

    #[test]
    fn csv_records_and_their_lines() {
        let r = csv_records(
            "\u{feff}a,b\r\n\r\n\"x, y\",\"two\nlines\"\r\n\n\n\"say \"\"hi\"\"\",\nx\"y,z\nok,1\n\"open,2\nlost,3\n",
        );
        let ok = |i: usize| r[i].1.clone().unwrap();
        assert_eq!((r[0].0, ok(0)), (1, vec!["a".into(), "b".into()]));
        assert_eq!(r[1].0, 3);
        assert_eq!(ok(1), ["x, y", "two\nlines"]);
        assert_eq!(
            (r[2].0, ok(2)),
            (7, vec!["say \"hi\"".into(), String::new()])
        );
        let e = r[3].1.clone().unwrap_err();
        assert!(
            e.starts_with("manifest line 8: a quote inside an unquoted field"),
            "{e}"
        );
        assert_eq!((r[4].0, ok(4)), (9, vec!["ok".into(), "1".into()]));
        // An open quote runs to the end: one error, no line after it read as data.
        let e = r[5].1.clone().unwrap_err();
        assert!(
            e.starts_with("manifest line 10: a quoted field is not closed"),
            "{e}"
        );
        assert_eq!(r.len(), 6);
    }

    #[test]
    fn csv_manifest_lines_and_their_errors() {
        let text = "audio,output,seed,guidance,steps,text,character\n\
                    a.wav,,,,,\"Hello, world\",Ann\n\
                    /abs/b.wav,fr/b_take2,7,0.5,10,\"She said \"\"no\"\"\",Bob\n\
                    \n\
                    c.wav,c,x,,,,\n\
                    d.wav,../d,,,,,\n\
                    e.wav,e,,99,,,\n\
                    f.wav,f\n\
                    g.wav,a.json,,,ddim,,\n\
                    ,h,,,,,\n";
        let l = from_csv(text, Path::new("/lists"), Format::Json).unwrap();
        let mut l = l;
        mark_duplicates(&mut l);
        assert_eq!(l.len(), 8);
        assert_eq!(l[0].number, 1);
        assert_eq!(l[0].audio, Path::new("/lists/a.wav"));
        assert_eq!(l[0].output, "a.json");
        assert_eq!(l[0].columns["text"], "Hello, world");
        assert_eq!(l[0].columns["character"], "Ann");
        assert!(l[0].error.is_none());
        assert_eq!(l[1].audio, Path::new("/abs/b.wav"));
        assert_eq!(l[1].output, "fr/b_take2.json");
        assert_eq!(l[1].overrides.seed, Some(7));
        assert_eq!(l[1].overrides.guidance, Some(0.5));
        assert_eq!(l[1].overrides.steps.as_deref(), Some("10"));
        assert_eq!(l[1].columns["text"], "She said \"no\"");
        let err = |i: usize| l[i].error.clone().unwrap_or_default();
        assert!(err(2).contains("seed `x`"), "{}", err(2));
        assert!(err(3).contains("inside the output folder"), "{}", err(3));
        assert!(err(4).contains("guidance 99"), "{}", err(4));
        assert!(
            err(5).contains("manifest line 8: 2 fields, the header has 7"),
            "{}",
            err(5)
        );
        assert!(err(6).contains("steps `ddim`"), "{}", err(6));
        assert!(err(7).contains("no audio"), "{}", err(7));
        assert_eq!(l[7].number, 8);
    }

    #[test]
    fn duplicate_outputs_name_the_first_line() {
        let text = "audio,output\na.wav,x\nb.wav,x.json\n";
        let mut l = from_csv(text, Path::new(""), Format::Json).unwrap();
        mark_duplicates(&mut l);
        assert!(l[0].error.is_none());
        assert!(l[1].error.as_deref().unwrap().contains("also line 1's"));
        // Spellings of one file are one name: the later ones are duplicates.
        let text = "audio,output\na.wav,fr/y\nb.wav,fr//y\nc.wav,fr/./y/\n";
        let mut l = from_csv(text, Path::new(""), Format::Json).unwrap();
        mark_duplicates(&mut l);
        assert!(l.iter().all(|l| l.output == "fr/y.json"), "{l:?}");
        assert!(l[0].error.is_none());
        assert!(l[1..].iter().all(|l| l.error.is_some()));
    }

    #[test]
    fn json_manifest_lines() {
        let text = r#"{"lines": [{"audio": "a.wav", "seed": 3, "style": 1, "text": "hi"},
                                 {"audio": "b.wav", "output": "b.csv", "steps": 5},
                                 "c.wav"]}"#;
        let l = from_json(text, Path::new("m"), Format::Json).unwrap();
        assert_eq!(l[0].overrides.seed, Some(3));
        assert_eq!(l[0].overrides.identity, Some(1));
        assert_eq!(l[0].columns["text"], "hi");
        assert_eq!(l[1].output, "b.csv");
        assert_eq!(l[1].overrides.steps.as_deref(), Some("5"));
        assert!(l[2].error.as_deref().unwrap().contains("an object"));
        assert!(from_json("[", Path::new(""), Format::Json).is_err());
    }

    #[test]
    fn a_header_without_audio_is_refused() {
        let e = from_csv("file_name,text\n", Path::new(""), Format::Json).unwrap_err();
        assert!(e.to_string().contains("no `audio` column"), "{e}");
    }
}
