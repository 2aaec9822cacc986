//! Output files that are never left half-written: [`AtomicFile`] writes a temporary file next to
//! the target and renames it onto the target only when everything is written.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};

/// A file written in full or not at all.
///
/// [`AtomicFile::create`] creates the temporary file `.<name>.tmp-<pid>-<random>` in the
/// target's folder at once, so a folder that does not exist or cannot be written to is found
/// before any work is done. Writes are buffered. [`AtomicFile::commit`] flushes, syncs the
/// file to disk, renames it onto the target (so a reader sees the old file or the new one,
/// never part of one) and syncs the folder. Dropped without a commit (an error, a panic), the
/// temporary file is removed and the target keeps its previous contents; after a crash or a
/// kill the temporary file stays, with everything written to it so far.
///
/// Every error starts with the target's path (`PATH: what happened`) and says that its previous
/// contents are untouched. A target that is a symbolic link is replaced through the link (the
/// file it points to is replaced); a target that exists keeps its permissions.
pub struct AtomicFile {
    /// The path as given (for messages).
    target: PathBuf,
    /// Where the rename goes: `target`, or the file a symbolic link points to.
    dest: PathBuf,
    existed: bool,
    /// Open until committed.
    file: Option<BufWriter<File>>,
    /// Removes the temporary file when dropped (unless persisted).
    temp: Option<tempfile::TempPath>,
}

impl AtomicFile {
    /// Creates the temporary file next to `path`. Errors name `path`: its folder does not
    /// exist, is not writable, or `path` is a folder.
    pub fn create(path: impl AsRef<Path>) -> io::Result<AtomicFile> {
        let target = path.as_ref().to_path_buf();
        let fail = |kind: io::ErrorKind, why: String| {
            io::Error::new(
                kind,
                format!("{}: cannot be written: {why}", target.display()),
            )
        };
        // Write through a symbolic link, as File::create would.
        let is_link = std::fs::symlink_metadata(&target).is_ok_and(|m| m.file_type().is_symlink());
        let dest = if is_link {
            std::fs::canonicalize(&target).unwrap_or_else(|_| target.clone())
        } else {
            target.clone()
        };
        let name = dest
            .file_name()
            .filter(|_| !dest.as_os_str().to_string_lossy().ends_with('/'))
            .ok_or_else(|| {
                fail(
                    io::ErrorKind::InvalidInput,
                    "the path does not name a file".into(),
                )
            })?
            .to_string_lossy()
            .into_owned();
        let dir = match dest.parent() {
            Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
            _ => PathBuf::from("."),
        };
        if !dir.is_dir() {
            return Err(fail(
                io::ErrorKind::NotFound,
                format!("the folder {} does not exist", dir.display()),
            ));
        }
        let old = std::fs::metadata(&dest).ok();
        if old.as_ref().is_some_and(|m| m.is_dir()) {
            return Err(fail(
                io::ErrorKind::InvalidInput,
                "it is a folder; name a file".into(),
            ));
        }
        let existed = old.is_some();
        let prefix = format!(".{name}.tmp-{}-", std::process::id());
        let mut b = tempfile::Builder::new();
        b.prefix(&prefix).rand_bytes(4);
        match old {
            Some(m) => {
                b.permissions(m.permissions());
            }
            None => default_permissions(&mut b),
        }
        let tmp = b.tempfile_in(&dir).map_err(|e| {
            let why = match e.kind() {
                io::ErrorKind::PermissionDenied => {
                    format!("no permission to create files in {}", dir.display())
                }
                _ => format!("cannot create a file in {}: {e}", dir.display()),
            };
            fail(e.kind(), why)
        })?;
        let (file, temp) = tmp.into_parts();
        Ok(AtomicFile {
            existed,
            target,
            dest,
            file: Some(BufWriter::with_capacity(64 * 1024, file)),
            temp: Some(temp),
        })
    }

    /// The target, as given to [`Self::create`].
    pub fn path(&self) -> &Path {
        &self.target
    }

    /// The temporary file being written.
    pub fn temp_path(&self) -> &Path {
        self.temp.as_deref().unwrap_or(Path::new(""))
    }

    /// `e` with the target named first, and what became of it.
    fn error(&self, doing: &str, e: io::Error) -> io::Error {
        let kept = if self.existed {
            "the file keeps its previous contents"
        } else {
            "the file was not created"
        };
        io::Error::new(
            e.kind(),
            format!("{}: {doing}{e}; {kept}", self.target.display()),
        )
    }

    fn file(&mut self) -> &mut BufWriter<File> {
        self.file
            .as_mut()
            .expect("an AtomicFile is open until committed")
    }

    /// Flushes what is buffered and syncs the temporary file's data to disk (not needed before
    /// [`Self::commit`], which does both).
    pub fn sync(&mut self) -> io::Result<()> {
        let r = self
            .file()
            .flush()
            .and_then(|()| self.file().get_ref().sync_data());
        r.map_err(|e| self.error("", e))
    }

    /// Flushes, syncs, and renames the temporary file onto the target; then syncs the folder
    /// (best effort). On error the temporary file is removed and the target is untouched.
    pub fn commit(mut self) -> io::Result<()> {
        let r = self
            .file()
            .flush()
            .and_then(|()| self.file().get_ref().sync_all());
        r.map_err(|e| self.error("", e))?;
        let (file, _) = self.file.take().expect("open").into_parts();
        drop(file);
        let temp = self.temp.take().expect("open");
        if let Err(e) = temp.persist(&self.dest) {
            // `e.path` is dropped here, which removes the temporary file.
            return Err(self.error("cannot rename the finished file onto it: ", e.error));
        }
        if let Some(dir) = self.dest.parent() {
            let dir = if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            };
            let _ = File::open(dir).and_then(|d| d.sync_all());
        }
        Ok(())
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.file().write(buf).map_err(|e| self.error("", e))
    }

    fn write_all(&mut self, buf: &[u8]) -> io::Result<()> {
        self.file().write_all(buf).map_err(|e| self.error("", e))
    }

    fn flush(&mut self) -> io::Result<()> {
        self.file().flush().map_err(|e| self.error("", e))
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        // Not committed: remove the temporary file without flushing into it.
        if let Some(f) = self.file.take() {
            drop(f.into_parts());
        }
        self.temp.take();
    }
}

impl std::fmt::Debug for AtomicFile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("AtomicFile")
            .field("target", &self.target)
            .field("temp", &self.temp_path())
            .finish()
    }
}

/// As `File::create`: 0666 less the umask (tempfile's own default is 0600).
#[cfg(unix)]
fn default_permissions(b: &mut tempfile::Builder) {
    use std::os::unix::fs::PermissionsExt;
    b.permissions(std::fs::Permissions::from_mode(0o666));
}

#[cfg(not(unix))]
fn default_permissions(_: &mut tempfile::Builder) {}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("facecast-atomic-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn entries(d: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn commit_replaces_and_drop_keeps_the_old_file() {
        let d = dir("commit");
        let p = d.join("out.json");
        std::fs::write(&p, "old").unwrap();
        let mut f = AtomicFile::create(&p).unwrap();
        let tmp = f.temp_path().to_path_buf();
        assert!(tmp
            .file_name()
            .unwrap()
            .to_string_lossy()
            .starts_with(&format!(".out.json.tmp-{}-", std::process::id())));
        f.write_all(b"new").unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "old");
        drop(f);
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "old");
        assert_eq!(entries(&d), ["out.json"]);
        let mut f = AtomicFile::create(&p).unwrap();
        f.write_all(b"new").unwrap();
        f.commit().unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "new");
        assert_eq!(entries(&d), ["out.json"]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn bad_targets_fail_at_create_and_name_the_path() {
        let d = dir("bad");
        let e = AtomicFile::create(d.join("no/such/dir/x.json")).unwrap_err();
        assert!(
            e.to_string().contains("no/such/dir/x.json")
                && e.to_string().contains("does not exist"),
            "{e}"
        );
        let e = AtomicFile::create(&d).unwrap_err();
        assert!(e.to_string().contains("folder"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[cfg(unix)]
    #[test]
    fn links_are_written_through_and_permissions_kept() {
        use std::os::unix::fs::PermissionsExt;
        let d = dir("link");
        let real = d.join("real.csv");
        std::fs::write(&real, "old").unwrap();
        std::fs::set_permissions(&real, std::fs::Permissions::from_mode(0o640)).unwrap();
        let link = d.join("link.csv");
        std::os::unix::fs::symlink(&real, &link).unwrap();
        let mut f = AtomicFile::create(&link).unwrap();
        f.write_all(b"new").unwrap();
        f.commit().unwrap();
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        assert_eq!(std::fs::read_to_string(&real).unwrap(), "new");
        let mode = std::fs::metadata(&real).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o640);
        std::fs::remove_dir_all(&d).unwrap();
    }
}
