//! The recorder: the protocol's JSON recording (or CSV) of every committed frame, kept in memory
//! ([`Recorder::for_layout`]) or streamed to a file as the frames come ([`Recorder::to_file`]).

use std::io::{BufReader, Write};
use std::path::{Path, PathBuf};

use facecast_protocol::recording::csv::replace_csv_header;
use facecast_protocol::recording::RecordingWriter;
use facecast_protocol::{Frame, Layout, Recording, RecordingHeader};

use super::atomic::AtomicFile;
use crate::{Error, Result};

/// The recording sink: every committed frame, and where each chunk started.
pub struct Recorder {
    store: Store,
}

enum Store {
    Memory {
        recording: Box<Recording>,
        /// First frame of every chunk (window) the engine committed, for plots and the seam
        /// figure.
        chunk_starts: Vec<u64>,
    },
    File(Box<Streaming>),
}

/// A recording being written to a temporary file next to its target.
struct Streaming {
    /// `None` once finished, or after a write error.
    writer: Option<RecordingWriter<AtomicFile>>,
    /// The header, and no frames (for [`Recorder::recording`]).
    empty: Recording,
    chunk_starts: Vec<u64>,
    path: PathBuf,
    /// The first write error (the temporary file is gone, the target untouched).
    failed: Option<String>,
}

/// What [`Recorder::finish`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Finished {
    /// Frames recorded.
    pub frames: usize,
    /// The file written (none for a recorder in memory).
    pub path: Option<PathBuf>,
    /// Something the user should know although the recording was saved.
    pub warning: Option<String>,
}

impl Recorder {
    pub(crate) fn new(header: RecordingHeader) -> Result<Self> {
        Ok(Self {
            store: Store::Memory {
                recording: Box::new(
                    Recording::new(header).map_err(|e| Error::InvalidInput(e.to_string()))?,
                ),
                chunk_starts: Vec::new(),
            },
        })
    }

    /// A recorder for `layout` at the model clock, keeping the frames in memory.
    pub fn for_layout(layout: Layout) -> Result<Self> {
        Self::new(RecordingHeader::new(layout, facecast_protocol::FPS as f64))
    }

    /// A recorder for `layout` at the model clock that writes every frame to `file` as it
    /// comes (JSON, or CSV when the target ends in `.csv`): the header at once, then each
    /// frame, flushed to the system as soon as it is pushed, so a crash or a kill loses no
    /// frame pushed before it: the temporary file ([`AtomicFile::temp_path`]) then holds the
    /// header line and one complete frame per line (the last one possibly cut short).
    /// [`Self::finish`] writes the chunk starts and renames the file onto its target; so does
    /// dropping the recorder (a panic, an early return), ignoring errors.
    ///
    /// In JSON the chunk starts are the metadata after the frames (the one place a file written
    /// front to back can hold them); in CSV they go in the header line, which
    /// [`Self::finish`] rewrites (copying the file once; if that copy does not fit on the disk,
    /// the recording is kept without them and [`Finished::warning`] says so).
    pub fn to_file(file: AtomicFile, layout: Layout) -> Result<Self> {
        let header = RecordingHeader::new(layout, facecast_protocol::FPS as f64);
        let path = file.path().to_path_buf();
        let empty =
            Recording::new(header.clone()).map_err(|e| Error::InvalidInput(e.to_string()))?;
        let writer = RecordingWriter::for_path(file, header, &path)
            .and_then(|mut w| w.flush().map(|()| w))
            .map_err(|e| file_error(&path, e))?;
        Ok(Self {
            store: Store::File(Box::new(Streaming {
                writer: Some(writer),
                empty,
                chunk_starts: Vec::new(),
                path,
                failed: None,
            })),
        })
    }

    /// [`Self::to_file`] on a new [`AtomicFile`] at `path`.
    pub fn create(path: &Path, layout: Layout) -> Result<Self> {
        let file = AtomicFile::create(path).map_err(|e| file_error(path, e.into()))?;
        Self::to_file(file, layout)
    }

    pub(crate) fn push(&mut self, frame: Frame) -> Result<()> {
        match &mut self.store {
            Store::Memory { recording, .. } => recording
                .push(frame)
                .map_err(|e| Error::InvalidInput(e.to_string())),
            Store::File(s) => s.push(&frame),
        }
    }

    /// Notes that a new chunk starts at `frame`; saved as the metadata `chunk_starts`.
    pub fn mark_chunk_start(&mut self, frame: u64) {
        match &mut self.store {
            Store::Memory { chunk_starts, .. } => chunk_starts.push(frame),
            Store::File(s) => s.chunk_starts.push(frame),
        }
    }

    /// First frame of every chunk marked so far, in order.
    pub fn chunk_starts(&self) -> &[u64] {
        match &self.store {
            Store::Memory { chunk_starts, .. } => chunk_starts,
            Store::File(s) => &s.chunk_starts,
        }
    }

    /// Frames recorded so far.
    pub fn frames(&self) -> usize {
        match &self.store {
            Store::Memory { recording, .. } => recording.frames().len(),
            Store::File(s) => s.writer.as_ref().map_or(0, RecordingWriter::frames),
        }
    }

    /// The frames kept in memory: all of them for a recorder made by [`Self::for_layout`], none
    /// for one that writes a file ([`Self::to_file`]; see [`Self::frames`]). The chunk starts are
    /// added to the metadata only by [`Self::save`] and [`Self::finish`].
    pub fn recording(&self) -> &Recording {
        match &self.store {
            Store::Memory { recording, .. } => recording,
            Store::File(s) => &s.empty,
        }
    }

    /// The recording kept in memory, without the chunk starts (a file recorder: the header
    /// only; its file is finished as by dropping it).
    pub fn into_recording(self) -> Recording {
        match self.store {
            Store::Memory { recording, .. } => *recording,
            Store::File(s) => s.empty.clone(),
        }
    }

    /// Writes a recorder kept in memory to `path`, atomically (a temporary file renamed onto
    /// `path`): JSON (with the chunk starts in the metadata), or CSV when the path ends in
    /// `.csv`. A recorder that writes a file errors: use [`Self::finish`].
    pub fn save(&mut self, path: &Path) -> Result<()> {
        let Store::Memory {
            recording,
            chunk_starts,
        } = &mut self.store
        else {
            return Err(Error::InvalidInput(
                "this recorder writes its file as it records: finish it instead".into(),
            ));
        };
        if !chunk_starts.is_empty() {
            recording
                .metadata_mut()
                .insert("chunk_starts".into(), serde_json::json!(chunk_starts));
        }
        let mut file = AtomicFile::create(path).map_err(|e| file_error(path, e.into()))?;
        let csv = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
        let written = if csv {
            recording.write_csv(&mut file)
        } else {
            recording.write_json(&mut file)
        };
        written
            .and_then(|()| file.commit().map_err(Into::into))
            .map_err(|e| file_error(path, e))
    }

    /// Ends the recording. A file recorder writes the chunk starts and the closing part and
    /// renames the file onto its target; errors (a write that failed on the way, e.g. a full
    /// disk) name the file, whose previous contents are then untouched, and the temporary file
    /// is removed. A recorder in memory writes nothing.
    pub fn finish(self) -> Result<Finished> {
        match self.store {
            Store::Memory { recording, .. } => Ok(Finished {
                frames: recording.frames().len(),
                path: None,
                warning: None,
            }),
            Store::File(mut s) => s.close(),
        }
    }
}

impl Streaming {
    fn push(&mut self, frame: &Frame) -> Result<()> {
        if let Some(why) = &self.failed {
            return Err(Error::File {
                path: self.path.clone(),
                message: why.clone(),
            });
        }
        let w = self.writer.as_mut().ok_or_else(|| Error::File {
            path: self.path.clone(),
            message: "the recording is finished".into(),
        })?;
        match w.push(frame) {
            Ok(()) => {}
            // The frame does not fit the recording; nothing was written.
            Err(e @ facecast_protocol::Error::Recording { .. }) => {
                return Err(Error::InvalidInput(e.to_string()))
            }
            Err(e) => return Err(self.fail(e)),
        }
        // Every frame reaches the system at once: a crash after this loses nothing of it.
        match w.flush() {
            Ok(()) => Ok(()),
            Err(e) => Err(self.fail(e)),
        }
    }

    /// A write failed: the temporary file goes, later frames are refused with the same error.
    fn fail(&mut self, e: facecast_protocol::Error) -> Error {
        self.writer = None;
        let err = file_error(&self.path, e);
        if let Error::File { message, .. } = &err {
            self.failed = Some(message.clone());
        }
        err
    }

    fn close(&mut self) -> Result<Finished> {
        if let Some(why) = self.failed.take() {
            return Err(Error::File {
                path: self.path.clone(),
                message: why,
            });
        }
        let Some(mut w) = self.writer.take() else {
            return Err(Error::File {
                path: self.path.clone(),
                message: "the recording is already finished".into(),
            });
        };
        let frames = w.frames();
        let path = Some(self.path.clone());
        let starts = serde_json::json!(self.chunk_starts);
        if !self.chunk_starts.is_empty() {
            w.metadata_mut().insert("chunk_starts".into(), starts);
        }
        let csv = w.is_csv();
        let header = w.header().clone();
        let file = w.finish().map_err(|e| file_error(&self.path, e))?;
        if !csv || self.chunk_starts.is_empty() {
            file.commit()
                .map_err(|e| file_error(&self.path, e.into()))?;
            return Ok(Finished {
                frames,
                path,
                warning: None,
            });
        }
        // CSV: the chunk starts belong in the header line, written first; copy the file once
        // with the new header line.
        let rewritten = AtomicFile::create(&self.path).and_then(|mut out| {
            let input = BufReader::new(std::fs::File::open(file.temp_path())?);
            replace_csv_header(input, &header, &mut out).map_err(std::io::Error::other)?;
            out.flush()?;
            out.commit()
        });
        match rewritten {
            Ok(()) => Ok(Finished {
                frames,
                path,
                warning: None,
            }),
            Err(e) => {
                file.commit()
                    .map_err(|e| file_error(&self.path, e.into()))?;
                Ok(Finished {
                    frames,
                    path,
                    warning: Some(format!(
                        "{} was saved without its chunk starts: {e}",
                        self.path.display()
                    )),
                })
            }
        }
    }
}

impl Drop for Streaming {
    fn drop(&mut self) {
        // Not finished (a panic, an early return): keep what was recorded.
        if self.writer.is_some() {
            let _ = self.close();
        }
    }
}

/// A write error on `path`. [`AtomicFile`]'s messages start with the path, which
/// [`Error::File`] prints itself.
fn file_error(path: &Path, e: facecast_protocol::Error) -> Error {
    let message = match e {
        facecast_protocol::Error::Io(e) => e.to_string(),
        other => other.to_string(),
    };
    let prefix = format!("{}: ", path.display());
    Error::File {
        path: path.to_path_buf(),
        message: message
            .strip_prefix(&prefix)
            .map(str::to_string)
            .unwrap_or(message),
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("facecast-recorder-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    fn frames(layout: &Arc<Layout>, n: u64) -> Vec<Frame> {
        (0..n)
            .map(|k| {
                let v = (0..layout.len())
                    .map(|i| (i as f32 * 0.37 + k as f32) / 7.0)
                    .collect();
                Frame::new(layout.clone(), k, facecast_protocol::frame_time(k), v).unwrap()
            })
            .collect()
    }

    /// Size of the temporary file of target `name` in `d`.
    fn temp_len(d: &Path, name: &str) -> u64 {
        let prefix = format!(".{name}.tmp-");
        let tmp = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| {
                p.file_name()
                    .unwrap()
                    .to_string_lossy()
                    .starts_with(&prefix)
            })
            .expect("the temporary file");
        std::fs::metadata(tmp).unwrap().len()
    }

    fn files(d: &Path) -> Vec<String> {
        let mut v: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    }

    #[test]
    fn a_file_recorder_writes_what_a_memory_recorder_saves() {
        let d = dir("same");
        let layout = Arc::new(Layout::new(vec![facecast_protocol::Group::Jaw]).unwrap());
        for name in ["r.json", "r.csv"] {
            let (p, q) = (d.join(name), d.join(format!("mem-{name}")));
            let mut file = Recorder::create(&p, (*layout).clone()).unwrap();
            let mut mem = Recorder::for_layout((*layout).clone()).unwrap();
            for f in frames(&layout, 9) {
                if f.index() % 4 == 0 {
                    file.mark_chunk_start(f.index());
                    mem.mark_chunk_start(f.index());
                }
                // Each frame is on disk as soon as it is pushed.
                let before = temp_len(&d, name);
                file.push(f.clone()).unwrap();
                assert!(temp_len(&d, name) > before);
                mem.push(f).unwrap();
            }
            assert!(!p.exists(), "the target appears only at the end");
            assert_eq!(file.frames(), 9);
            let done = file.finish().unwrap();
            assert_eq!((done.frames, done.warning), (9, None));
            mem.save(&q).unwrap();
            let (a, b) = (Recording::load(&p).unwrap(), Recording::load(&q).unwrap());
            assert_eq!(a, b);
            assert_eq!(
                a.header().metadata["chunk_starts"],
                serde_json::json!([0, 4, 8])
            );
        }
        assert_eq!(files(&d), ["mem-r.csv", "mem-r.json", "r.csv", "r.json"]);
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn dropping_a_file_recorder_keeps_the_recording() {
        let d = dir("drop");
        let layout = Arc::new(Layout::new(vec![facecast_protocol::Group::Neck]).unwrap());
        let p = d.join("r.json");
        let mut r = Recorder::create(&p, (*layout).clone()).unwrap();
        for f in frames(&layout, 3) {
            r.push(f).unwrap();
        }
        // A frame out of order is refused, and the recording goes on.
        assert!(r.push(frames(&layout, 1).remove(0)).is_err());
        drop(r);
        assert_eq!(Recording::load(&p).unwrap().frames().len(), 3);
        assert_eq!(files(&d), ["r.json"]);
        let e = Recorder::create(&d.join("nope/r.json"), (*layout).clone())
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("nope/r.json") && e.contains("does not exist"),
            "{e}"
        );
        std::fs::remove_dir_all(&d).unwrap();
    }
}
