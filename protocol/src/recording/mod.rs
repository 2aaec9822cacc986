//! Recordings: a header (layout, fps, sample rate, model identity, seed, free-form metadata)
//! and frames. Stored as JSON ([`json`]) or CSV ([`csv`]); both round-trip bit-exactly.
//!
//! This is also the per-clip motion file of the training dataset, so the header is general:
//! anything specific to one use goes into `metadata`.

pub mod csv;
pub mod json;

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
    /// Hex SHA-256 of the weights file.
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
        if **frame.layout() != *self.layout {
            return Err(Error::recording(
                location,
                "frame layout differs from the recording's layout",
            ));
        }
        if let Some(last) = self.frames.last() {
            if frame.index() <= last.index() {
                return Err(Error::recording(
                    location,
                    format!(
                        "frame index {} does not follow the previous index {}",
                        frame.index(),
                        last.index()
                    ),
                ));
            }
        }
        frame
            .check_finite()
            .map_err(|e| Error::recording(location, e.to_string()))?;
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
