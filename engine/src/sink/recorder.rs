//! The recorder: keeps every committed frame and writes the protocol's JSON recording (and CSV).

use std::path::Path;

use facecast_protocol::{Frame, Layout, Recording, RecordingHeader};

use crate::{Error, Result};

/// The recording sink: every committed frame, and where each chunk started.
pub struct Recorder {
    recording: Recording,
    /// First frame of every chunk (window) the engine committed, for plots and the seam figure.
    chunk_starts: Vec<u64>,
}

impl Recorder {
    pub(crate) fn new(header: RecordingHeader) -> Result<Self> {
        Ok(Self {
            recording: Recording::new(header).map_err(|e| Error::InvalidInput(e.to_string()))?,
            chunk_starts: Vec::new(),
        })
    }

    /// A recorder for `layout` at the model clock.
    pub fn for_layout(layout: Layout) -> Result<Self> {
        Self::new(RecordingHeader::new(layout, facecast_protocol::FPS as f64))
    }

    pub(crate) fn push(&mut self, frame: Frame) -> Result<()> {
        self.recording
            .push(frame)
            .map_err(|e| Error::InvalidInput(e.to_string()))
    }

    /// Notes that a new chunk starts at `frame`; saved as the metadata `chunk_starts`.
    pub fn mark_chunk_start(&mut self, frame: u64) {
        self.chunk_starts.push(frame);
    }

    /// First frame of every chunk marked so far, in order.
    pub fn chunk_starts(&self) -> &[u64] {
        &self.chunk_starts
    }

    /// The frames recorded so far (the chunk starts are added to its metadata only by
    /// [`Self::save`]).
    pub fn recording(&self) -> &Recording {
        &self.recording
    }

    /// The recording, without the chunk starts.
    pub fn into_recording(self) -> Recording {
        self.recording
    }

    /// Writes JSON (with the chunk starts in the metadata), or CSV when the path ends in `.csv`.
    pub fn save(&mut self, path: &Path) -> Result<()> {
        if !self.chunk_starts.is_empty() {
            self.recording
                .metadata_mut()
                .insert("chunk_starts".into(), serde_json::json!(self.chunk_starts));
        }
        let io = |m: String| Error::File {
            path: path.to_path_buf(),
            message: m,
        };
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
        {
            let f = std::fs::File::create(path).map_err(|e| io(e.to_string()))?;
            self.recording
                .write_csv(std::io::BufWriter::new(f))
                .map_err(|e| io(e.to_string()))
        } else {
            self.recording.save(path).map_err(|e| io(e.to_string()))
        }
    }
}
