//! What the file-reader fuzz targets share: the readers take a path, so each input is written to
//! a per-process scratch file on tmpfs (`/dev/shm` where there is one) and the real entry point
//! reads it from there.

use std::path::{Path, PathBuf};

/// A scratch file holding one fuzz input; removed when dropped.
pub struct Scratch {
    path: PathBuf,
}

impl Scratch {
    /// Writes `data` to `facecast-fuzz-<target>-<pid>.<ext>` (the extension picks the reader).
    pub fn new(target: &str, ext: &str, data: &[u8]) -> Scratch {
        let shm = Path::new("/dev/shm");
        let dir = if shm.is_dir() {
            shm.to_path_buf()
        } else {
            std::env::temp_dir()
        };
        let path = dir.join(format!(
            "facecast-fuzz-{target}-{}.{ext}",
            std::process::id()
        ));
        std::fs::write(&path, data).expect("cannot write the fuzz scratch file");
        Scratch { path }
    }

    /// The file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// An error must name the file it is about (every reader's errors do).
pub fn assert_names(err: &impl std::fmt::Display, path: &Path) {
    let msg = err.to_string();
    let name = path.file_name().unwrap().to_string_lossy();
    assert!(msg.contains(&*name), "error does not name {name}: {msg}");
}
