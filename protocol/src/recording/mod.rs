//! Recordings: a header (layout, fps, sample rate, model identity, seed, free-form metadata)
//! and frames. Stored as JSON ([`json`]) or CSV ([`csv`]); both round-trip bit-exactly.
//!
//! This is also the per-clip motion file of the training dataset, so the header is general:
//! anything specific to one use goes into `metadata`.
//!
//! [`RecordingWriter`] writes the same formats frame by frame, as a stream makes them, so a
//! recording never has to be held in memory and a crash leaves every frame written so far.

pub mod csv;
pub mod json;

use std::io::Write;
use std::path::Path;
use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::layout::Layout;

/// Value of the `format` field of a JSON recording and of the CSV header line.
pub const FORMAT_NAME: &str = "facecast-recording";
/// Current recording format version.
pub const FORMAT_VERSION: u32 = 1;

/// Which model (and which weights) produced a recording.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelIdentity {
    /// Model name, e.g. `facecast-default`.
    pub name: String,
    /// Model version or checkpoint tag.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub version: Option<String>,
    /// Hex SHA-256 naming the model's bytes (the CLI's: over every file its bundle reads).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sha256: Option<String>,
}

/// Everything about a recording except its frames.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RecordingHeader {
    /// Always [`FORMAT_NAME`].
    pub format: String,
    /// Format version ([`FORMAT_VERSION`]).
    pub version: u32,
    /// Layout of every frame.
    pub layout: Layout,
    /// Frames per second of the frame indices (30 for the model clock).
    pub fps: f64,
    /// Sample rate of the audio the motion was made from, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sample_rate: Option<u32>,
    /// The model that produced the motion, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<ModelIdentity>,
    /// Random seed of the sampler, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Free-form metadata (speaker, clip id, source audio, ...).
    #[serde(default, skip_serializing_if = "serde_json::Map::is_empty")]
    pub metadata: serde_json::Map<String, serde_json::Value>,
}

impl RecordingHeader {
    /// A header for `layout` at `fps` with no optional fields.
    pub fn new(layout: Layout, fps: f64) -> RecordingHeader {
        RecordingHeader {
            format: FORMAT_NAME.to_string(),
            version: FORMAT_VERSION,
            layout,
            fps,
            sample_rate: None,
            model: None,
            seed: None,
            metadata: serde_json::Map::new(),
        }
    }

    fn validate(&self, location: &str) -> Result<()> {
        if self.format != FORMAT_NAME {
            return Err(Error::recording(
                location,
                format!("format is `{}`, expected `{FORMAT_NAME}`", self.format),
            ));
        }
        if self.version != FORMAT_VERSION {
            return Err(Error::recording(
                location,
                format!(
                    "format version {} is not supported (this build reads {FORMAT_VERSION})",
                    self.version
                ),
            ));
        }
        if !(self.fps.is_finite() && self.fps > 0.0) {
            return Err(Error::recording(
                location,
                format!("fps is {}, expected a positive number", self.fps),
            ));
        }
        Ok(())
    }
}

/// A recording: a header and frames that all share the header's layout, with strictly
/// increasing frame indices and finite values.
#[derive(Clone, Debug, PartialEq)]
pub struct Recording {
    header: RecordingHeader,
    layout: Arc<Layout>,
    frames: Vec<Frame>,
}

impl Recording {
    /// An empty recording with this header. Errors if the header is invalid (fps, format).
    pub fn new(header: RecordingHeader) -> Result<Recording> {
        header.validate("header")?;
        let layout = Arc::new(header.layout.clone());
        Ok(Recording {
            header,
            layout,
            frames: Vec::new(),
        })
    }

    /// The header.
    pub fn header(&self) -> &RecordingHeader {
        &self.header
    }

    /// The header, mutable except for the layout (which every frame depends on).
    pub fn metadata_mut(&mut self) -> &mut serde_json::Map<String, serde_json::Value> {
        &mut self.header.metadata
    }

    /// Set sample rate, model identity and seed.
    pub fn set_provenance(
        &mut self,
        sample_rate: Option<u32>,
        model: Option<ModelIdentity>,
        seed: Option<u64>,
    ) {
        self.header.sample_rate = sample_rate;
        self.header.model = model;
        self.header.seed = seed;
    }

    /// The layout shared by all frames (use it to build frames to [`Self::push`]).
    pub fn layout(&self) -> &Arc<Layout> {
        &self.layout
    }

    /// The frames in order.
    pub fn frames(&self) -> &[Frame] {
        &self.frames
    }

    /// Take the frames out.
    pub fn into_frames(self) -> Vec<Frame> {
        self.frames
    }

    /// Append a frame. Errors if its layout differs from the recording's, its index does not
    /// follow the last one, or a value is not finite (JSON cannot hold NaN or infinities).
    pub fn push(&mut self, frame: Frame) -> Result<()> {
        let location = format!("frame {}", self.frames.len());
        check_next(
            &self.layout,
            self.frames.last().map(Frame::index),
            &frame,
            location,
        )?;
        // Share one layout allocation across frames.
        let frame = if Arc::ptr_eq(frame.layout(), &self.layout) {
            frame
        } else {
            let (index, time) = (frame.index(), frame.time());
            Frame::new(self.layout.clone(), index, time, frame.into_values())?
        };
        self.frames.push(frame);
        Ok(())
    }

    /// Write to `path`: CSV if it ends in `.csv`, JSON otherwise.
    pub fn save(&self, path: &Path) -> Result<()> {
        let file = std::io::BufWriter::new(std::fs::File::create(path)?);
        if is_csv(path) {
            self.write_csv(file)
        } else {
            self.write_json(file)
        }
    }

    /// Read from `path`: CSV if it ends in `.csv`, JSON otherwise. Errors name the path.
    pub fn load(path: &Path) -> Result<Recording> {
        let file = std::io::BufReader::new(std::fs::File::open(path)?);
        let r = if is_csv(path) {
            Recording::read_csv(file)
        } else {
            Recording::read_json(file)
        };
        r.map_err(|e| match e {
            Error::Recording { location, message } => Error::Recording {
                location: format!("{} {location}", path.display()),
                message,
            },
            other => other,
        })
    }
}

/// Checks that `frame` can follow a frame with index `last` in a recording of `layout`.
fn check_next(layout: &Layout, last: Option<u64>, frame: &Frame, location: String) -> Result<()> {
    if **frame.layout() != *layout {
        return Err(Error::recording(
            location,
            "frame layout differs from the recording's layout",
        ));
    }
    if let Some(last) = last {
        if frame.index() <= last {
            return Err(Error::recording(
                location,
                format!(
                    "frame index {} does not follow the previous index {last}",
                    frame.index()
                ),
            ));
        }
    }
    frame
        .check_finite()
        .map_err(|e| Error::recording(location, e.to_string()))
}

/// Writes a recording frame by frame, as it is made: the header first, then each frame as it
/// is [pushed](Self::push), one line each, then (at [`Self::finish`]) the closing part. The
/// frames are checked as [`Recording::push`] checks them.
///
/// - JSON: the same text as [`Recording::write_json`], except that `"metadata"` (if any) comes
///   after `"frames"`, written by [`Self::finish`], so it may change until then (a JSON object's
///   fields may come in any order; every reader takes them so). The first line is the header
///   and `"frames":[`, then one frame per line.
/// - CSV: the same text as [`Recording::write_csv`]. The header line, with the metadata, is
///   written at the start; [`replace_csv_header`](csv::replace_csv_header) rewrites it.
///
/// Each frame reaches `out` in one `write_all` call; [`Self::flush`] passes it on.
pub struct RecordingWriter<W: Write> {
    out: W,
    header: RecordingHeader,
    csv: bool,
    frames: usize,
    last_index: Option<u64>,
    line: String,
}

impl<W: Write> RecordingWriter<W> {
    /// A JSON recording to `out`: writes the header (all but the metadata) at once.
    pub fn json(mut out: W, header: RecordingHeader) -> Result<Self> {
        header.validate("header")?;
        json::write_head(&mut out, &header, false)?;
        Ok(Self::new(out, header, false))
    }

    /// A CSV recording to `out`: writes the header line and the column names at once.
    pub fn csv(mut out: W, header: RecordingHeader) -> Result<Self> {
        header.validate("header")?;
        csv::write_head(&mut out, &header)?;
        Ok(Self::new(out, header, true))
    }

    /// A JSON or CSV recording, by `path`'s extension (CSV if it ends in `.csv`), as
    /// [`Recording::save`] chooses.
    pub fn for_path(out: W, header: RecordingHeader, path: &Path) -> Result<Self> {
        if is_csv(path) {
            Self::csv(out, header)
        } else {
            Self::json(out, header)
        }
    }

    fn new(out: W, header: RecordingHeader, csv: bool) -> Self {
        Self {
            out,
            header,
            csv,
            frames: 0,
            last_index: None,
            line: String::new(),
        }
    }

    /// The header (its metadata as it will be written, for JSON).
    pub fn header(&self) -> &RecordingHeader {
        &self.header
    }

    /// The metadata. JSON: written by [`Self::finish`], so changes made until then are kept.
    /// CSV: it was written in the first line at the start; later changes are not written.
    pub fn metadata_mut(&mut self) -> &mut serde_json::Map<String, serde_json::Value> {
        &mut self.header.metadata
    }

    /// Whether this writes CSV.
    pub fn is_csv(&self) -> bool {
        self.csv
    }

    /// Frames written so far.
    pub fn frames(&self) -> usize {
        self.frames
    }

    /// Appends a frame (one line, in one `write_all` call). Errors as [`Recording::push`] if
    /// the frame cannot follow the last one; then nothing is written.
    pub fn push(&mut self, frame: &Frame) -> Result<()> {
        let location = format!("frame {}", self.frames);
        check_next(&self.header.layout, self.last_index, frame, location)?;
        self.line.clear();
        if self.csv {
            csv::row(&mut self.line, frame);
        } else {
            json::frame_line(&mut self.line, frame, self.frames == 0);
        }
        self.out.write_all(self.line.as_bytes())?;
        self.frames += 1;
        self.last_index = Some(frame.index());
        Ok(())
    }

    /// Flushes `out`.
    pub fn flush(&mut self) -> Result<()> {
        self.out.flush()?;
        Ok(())
    }

    /// `out`, mutably (e.g. to sync it).
    pub fn get_mut(&mut self) -> &mut W {
        &mut self.out
    }

    /// Writes the closing part (JSON: `]`, the metadata, `}`), flushes and returns `out`.
    pub fn finish(mut self) -> Result<W> {
        if !self.csv {
            json::write_tail(&mut self.out, &self.header.metadata)?;
        }
        self.out.flush()?;
        Ok(self.out)
    }
}

fn is_csv(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
}

/// Format an f32 so that parsing it (as f32, or as f64 then rounding to f32) gives back the
/// same bits. The shortest form almost always does; when rounding through f64 could land on
/// an f32 tie, fall back to the exact f64 form of the value.
pub(crate) fn fmt_f32(x: f32) -> String {
    let s = format!("{x:?}");
    match s.parse::<f64>() {
        Ok(d) if (d as f32).to_bits() == x.to_bits() => s,
        _ => format!("{:?}", x as f64),
    }
}

/// Format an f64 in its shortest round-trip form.
pub(crate) fn fmt_f64(x: f64) -> String {
    format!("{x:?}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn f32_formatting_is_exact() {
        for x in [
            0.1f32,
            -0.0,
            1e-30,
            3.4028235e38,
            1.0e-45,
            16777216.0,
            0.33333334,
        ] {
            let s = fmt_f32(x);
            assert_eq!(s.parse::<f32>().unwrap().to_bits(), x.to_bits(), "{s}");
            assert_eq!((s.parse::<f64>().unwrap() as f32).to_bits(), x.to_bits());
        }
    }

    #[test]
    fn push_checks_order_layout_and_values() {
        let mut r = Recording::new(RecordingHeader::new(Layout::arkit(), 30.0)).unwrap();
        let l = r.layout().clone();
        r.push(Frame::zeros(l.clone(), 5, 0.0).unwrap()).unwrap();
        assert!(r.push(Frame::zeros(l.clone(), 5, 0.0).unwrap()).is_err());
        let mut bad = Frame::zeros(l, 6, 0.0).unwrap();
        bad.values_mut()[0] = f32::NAN;
        let e = r.push(bad).unwrap_err().to_string();
        assert!(e.contains("arkit.eyeBlinkLeft"), "{e}");
        let other = Arc::new(Layout::flame(10).unwrap());
        assert!(r.push(Frame::zeros(other, 9, 0.0).unwrap()).is_err());
        let mut h = RecordingHeader::new(Layout::arkit(), 0.0);
        assert!(Recording::new(h.clone()).is_err());
        h.fps = 30.0;
        h.version = 9;
        assert!(Recording::new(h).is_err());
    }
}
