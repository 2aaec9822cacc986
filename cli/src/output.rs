//! The files the commands write. Every output is
//!
//! - checked before any work starts: no two outputs (and no output and input) are the same file,
//!   and each one's folder exists and takes a new file: its temporary file is created at once;
//! - written atomically ([`AtomicFile`]: a temporary file `.<name>.tmp-<pid>-<random>` next to
//!   it, renamed onto it when complete), so a full disk or a crash never leaves a broken file
//!   and never harms a previous one;
//! - named in every error.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
pub use facecast_engine::sink::AtomicFile;
use facecast_protocol::Recording;

/// Errors if two `outputs` (option, path) are the same file, or an output is one of `inputs`.
/// Paths are compared canonicalised (a file that does not exist yet: its folder's canonical
/// path and its name), and existing files also by identity (hard links).
pub fn check_distinct(outputs: &[(&str, &Path)], inputs: &[(&str, &Path)]) -> Result<()> {
    let ids: Vec<FileId> = outputs.iter().map(|(_, p)| FileId::of(p)).collect();
    for (i, (a, pa)) in outputs.iter().enumerate() {
        for (j, (b, _)) in outputs.iter().enumerate().skip(i + 1) {
            if ids[i] == ids[j] {
                bail!(
                    "{a} and {b} are the same file ({}): give each output its own path",
                    pa.display()
                );
            }
        }
        for (b, pb) in inputs {
            if ids[i] == FileId::of(pb) {
                bail!(
                    "{a} {} is {b}: writing it would replace the input",
                    pa.display()
                );
            }
        }
    }
    Ok(())
}

/// A file's identity for [`check_distinct`].
#[derive(Debug)]
struct FileId {
    path: PathBuf,
    /// Device and inode of an existing file.
    inode: Option<(u64, u64)>,
}

impl PartialEq for FileId {
    fn eq(&self, other: &Self) -> bool {
        self.path == other.path || (self.inode.is_some() && self.inode == other.inode)
    }
}

impl FileId {
    fn of(p: &Path) -> FileId {
        #[cfg(unix)]
        let inode = {
            use std::os::unix::fs::MetadataExt;
            std::fs::metadata(p).ok().map(|m| (m.dev(), m.ino()))
        };
        #[cfg(not(unix))]
        let inode = None;
        FileId {
            path: canonical(p),
            inode,
        }
    }
}

/// `p` canonicalised; for a file that does not exist yet, its folder canonicalised and its
/// name.
fn canonical(p: &Path) -> PathBuf {
    if let Ok(c) = p.canonicalize() {
        return c;
    }
    let abs = std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
    match (abs.parent(), abs.file_name()) {
        (Some(dir), Some(name)) => dir
            .canonicalize()
            .map(|d| d.join(name))
            .unwrap_or_else(|_| abs.clone()),
        _ => abs,
    }
}

/// The output `path` of `option`, its temporary file created now (so a missing or read-only
/// folder is an error before any work).
pub fn create(option: &str, path: &Path) -> Result<AtomicFile> {
    AtomicFile::create(path).with_context(|| format!("{option} {}", path.display()))
}

/// [`check_distinct`], then [`create`] for every output, in order.
pub fn create_all(outputs: &[(&str, &Path)], inputs: &[(&str, &Path)]) -> Result<Vec<AtomicFile>> {
    check_distinct(outputs, inputs)?;
    outputs.iter().map(|(o, p)| create(o, p)).collect()
}

/// Writes with `write`, then commits: the target is replaced only if everything was written.
/// Errors name the file (and say its previous contents are untouched).
pub fn write_with(
    mut file: AtomicFile,
    write: impl FnOnce(&mut AtomicFile) -> Result<()>,
) -> Result<()> {
    let path = file.path().to_path_buf();
    write(&mut file).with_context(|| format!("writing {}", path.display()))?;
    file.commit()?;
    Ok(())
}

/// `value` as pretty JSON.
pub fn write_json<T: serde::Serialize>(file: AtomicFile, value: &T) -> Result<()> {
    write_with(file, |f| {
        serde_json::to_writer_pretty(&mut *f, value).map_err(from_json)?;
        Ok(())
    })
}

/// `rec` as a recording: CSV when the target ends in `.csv` (or `csv` is set), JSON otherwise.
pub fn write_recording(file: AtomicFile, rec: &Recording, csv: bool) -> Result<()> {
    let csv = csv || is_csv(file.path());
    write_with(file, |f| {
        let r = if csv {
            rec.write_csv(&mut *f)
        } else {
            rec.write_json(&mut *f)
        };
        r.map_err(from_protocol)
    })
}

/// Whether `path` ends in `.csv`.
pub fn is_csv(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
}

/// A protocol error; an I/O error as itself (an [`AtomicFile`]'s names the file).
fn from_protocol(e: facecast_protocol::Error) -> anyhow::Error {
    match e {
        facecast_protocol::Error::Io(e) => e.into(),
        e => e.into(),
    }
}

/// A serde_json error; an I/O error as itself.
fn from_json(e: serde_json::Error) -> anyhow::Error {
    if e.is_io() {
        std::io::Error::from(e).into()
    } else {
        e.into()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_same_file_twice_is_an_error() {
        let d = std::env::temp_dir().join(format!("facecast-output-{}", std::process::id()));
        std::fs::create_dir_all(d.join("sub")).unwrap();
        let a = d.join("a.json");
        let same = d.join("sub/../a.json");
        let e = check_distinct(&[("--record", &a), ("--stats", &same)], &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("--record and --stats"), "{e}");
        check_distinct(&[("--record", &a), ("--stats", &d.join("b.json"))], &[]).unwrap();
        std::fs::write(&a, "x").unwrap();
        std::fs::hard_link(&a, d.join("link.json")).unwrap();
        assert!(check_distinct(&[("-o", &a), ("--csv", &d.join("link.json"))], &[]).is_err());
        let e = check_distinct(&[("-o", &a)], &[("the audio", &same)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("the audio"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }
}
