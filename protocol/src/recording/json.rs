//! JSON recordings: the header fields, then `"frames": [{"index", "time", "values"}, ...]`,
//! one frame per line so large files stream and diff well.

use std::io::{Read, Write};

use serde::Deserialize;

use super::{fmt_f32, fmt_f64, ModelIdentity, Recording, RecordingHeader};
use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::layout::Layout;

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRecording {
    format: String,
    version: u32,
    layout: Layout,
    fps: f64,
    #[serde(default)]
    sample_rate: Option<u32>,
    #[serde(default)]
    model: Option<ModelIdentity>,
    #[serde(default)]
    seed: Option<u64>,
    #[serde(default)]
    metadata: serde_json::Map<String, serde_json::Value>,
    frames: Vec<RawFrame>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFrame {
    index: u64,
    time: f64,
    values: Vec<f32>,
}

pub(crate) fn json_error(e: serde_json::Error) -> Error {
    let full = e.to_string();
    // serde_json appends the position; it goes into `location` instead.
    let message = match full.rfind(" at line ") {
        Some(i) => full[..i].to_string(),
        None => full,
    };
    Error::recording(format!("line {} column {}", e.line(), e.column()), message)
}

/// [`json_error`] for a whole recording: a file that ends too early says it was cut off.
fn recording_error(e: serde_json::Error) -> Error {
    if e.classify() != serde_json::error::Category::Eof {
        return json_error(e);
    }
    Error::recording(
        format!("line {} column {}", e.line(), e.column()),
        "the file ends before the recording does (no closing `]}`): it was cut off, e.g. by \
         a crash while it was written; every complete line after the first is one frame \
         (PROTOCOL.md §8 says how to recover them)",
    )
}

/// The header's fields and `"frames":[` (the first line of the file); the metadata only if
/// `with_metadata` (a [`super::RecordingWriter`] writes it after the frames).
pub(crate) fn write_head<W: Write>(
    out: &mut W,
    h: &RecordingHeader,
    with_metadata: bool,
) -> Result<()> {
    let json = |v: &dyn erased::Ser| v.to_json();
    write!(out, "{{\"format\":{},", json(&h.format)?)?;
    write!(out, "\"version\":{},", h.version)?;
    write!(out, "\"layout\":{},", json(&h.layout)?)?;
    write!(out, "\"fps\":{},", fmt_f64(h.fps))?;
    if let Some(sr) = h.sample_rate {
        write!(out, "\"sample_rate\":{sr},")?;
    }
    if let Some(m) = &h.model {
        write!(out, "\"model\":{},", json(m)?)?;
    }
    if let Some(seed) = h.seed {
        write!(out, "\"seed\":{seed},")?;
    }
    if with_metadata && !h.metadata.is_empty() {
        write!(out, "\"metadata\":{},", json(&h.metadata)?)?;
    }
    write!(out, "\"frames\":[")?;
    Ok(())
}

/// One frame: a new line (after the previous frame's comma unless `first`) and the frame.
pub(crate) fn frame_line(line: &mut String, f: &Frame, first: bool) {
    use std::fmt::Write as _;
    line.push_str(if first { "\n" } else { ",\n" });
    let _ = write!(
        line,
        "{{\"index\":{},\"time\":{},\"values\":[",
        f.index(),
        fmt_f64(f.time())
    );
    for (j, v) in f.values().iter().enumerate() {
        if j > 0 {
            line.push(',');
        }
        line.push_str(&fmt_f32(*v));
    }
    line.push_str("]}");
}

/// The end of the frames list, the metadata if any (a [`super::RecordingWriter`]'s), and `}`.
pub(crate) fn write_tail<W: Write>(
    out: &mut W,
    metadata: &serde_json::Map<String, serde_json::Value>,
) -> Result<()> {
    out.write_all(b"\n]")?;
    if !metadata.is_empty() {
        let m = serde_json::to_string(metadata)
            .map_err(|e| Error::recording("metadata", e.to_string()))?;
        write!(out, ",\"metadata\":{m}")?;
    }
    out.write_all(b"}\n")?;
    Ok(())
}

impl Recording {
    /// Write the recording as JSON.
    pub fn write_json<W: Write>(&self, mut out: W) -> Result<()> {
        write_head(&mut out, self.header(), true)?;
        let mut line = String::new();
        for (i, f) in self.frames().iter().enumerate() {
            line.clear();
            frame_line(&mut line, f, i == 0);
            out.write_all(line.as_bytes())?;
        }
        write_tail(&mut out, &serde_json::Map::new())?;
        out.flush()?;
        Ok(())
    }

    /// The recording as a JSON string.
    pub fn to_json_string(&self) -> Result<String> {
        let mut buf = Vec::new();
        self.write_json(&mut buf)?;
        String::from_utf8(buf).map_err(|e| Error::recording("JSON", e.to_string()))
    }

    /// Read a JSON recording. Syntax errors name the line and column; content errors name the
    /// field (`frames[12]`, `header`).
    pub fn read_json<R: Read>(input: R) -> Result<Recording> {
        let raw: RawRecording = serde_json::from_reader(input).map_err(recording_error)?;
        Recording::from_raw(raw)
    }

    /// Read a JSON recording from a string.
    pub fn from_json_str(s: &str) -> Result<Recording> {
        let raw: RawRecording = serde_json::from_str(s).map_err(recording_error)?;
        Recording::from_raw(raw)
    }

    fn from_raw(raw: RawRecording) -> Result<Recording> {
        let header = RecordingHeader {
            format: raw.format,
            version: raw.version,
            layout: raw.layout,
            fps: raw.fps,
            sample_rate: raw.sample_rate,
            model: raw.model,
            seed: raw.seed,
            metadata: raw.metadata,
        };
        let mut rec = Recording::new(header)?;
        let layout = rec.layout().clone();
        rec.frames.reserve(raw.frames.len());
        for (i, f) in raw.frames.into_iter().enumerate() {
            let frame = Frame::new(layout.clone(), f.index, f.time, f.values)
                .map_err(|e| Error::recording(format!("frames[{i}]"), e.to_string()))?;
            rec.push(frame).map_err(|e| match e {
                Error::Recording { message, .. } => {
                    Error::recording(format!("frames[{i}]"), message)
                }
                other => other,
            })?;
        }
        Ok(rec)
    }
}

// A tiny object-safe wrapper so the header writer can serialise values of different types
// through one closure.
mod erased {
    use crate::error::{Error, Result};

    pub trait Ser {
        fn to_json(&self) -> Result<String>;
    }

    impl<T: serde::Serialize> Ser for T {
        fn to_json(&self) -> Result<String> {
            serde_json::to_string(self).map_err(|e| Error::recording("header", e.to_string()))
        }
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use super::*;
    use crate::layout::Group;

    fn sample() -> Recording {
        let layout = Layout::new(vec![Group::Arkit, Group::Jaw]).unwrap();
        let mut h = RecordingHeader::new(layout, 30.0);
        h.sample_rate = Some(16000);
        h.seed = Some(7);
        h.model = Some(ModelIdentity {
            name: "m".into(),
            version: Some("1".into()),
            sha256: None,
        });
        h.metadata.insert("speaker".into(), "a".into());
        let mut r = Recording::new(h).unwrap();
        let l: Arc<Layout> = r.layout().clone();
        for k in 0..3u64 {
            let vals = (0..55)
                .map(|i| (i as f32 * 0.37 + k as f32) / 100.0)
                .collect();
            r.push(Frame::new(l.clone(), k, k as f64 / 30.0, vals).unwrap())
                .unwrap();
        }
        r
    }

    #[test]
    fn round_trip() {
        let r = sample();
        let s = r.to_json_string().unwrap();
        assert_eq!(Recording::from_json_str(&s).unwrap(), r);
    }

    #[test]
    fn a_writer_writes_what_write_json_writes_with_the_metadata_last() {
        let r = sample();
        let mut w = super::super::RecordingWriter::json(Vec::new(), r.header().clone()).unwrap();
        for f in r.frames() {
            w.push(f).unwrap();
        }
        w.metadata_mut()
            .insert("chunk_starts".into(), serde_json::json!([0, 2]));
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        // The first line is the header, then one frame per line.
        let lines: Vec<&str> = text.lines().collect();
        assert!(lines[0].ends_with("\"frames\":[") && !lines[0].contains("metadata"));
        assert_eq!(lines.len(), 2 + r.frames().len());
        let back = Recording::from_json_str(&text).unwrap();
        let mut want = r.clone();
        want.metadata_mut()
            .insert("chunk_starts".into(), serde_json::json!([0, 2]));
        assert_eq!(back, want);
        assert_eq!(
            back.frames()
                .iter()
                .flat_map(|f| f.values().iter().map(|v| v.to_bits()))
                .collect::<Vec<_>>(),
            r.frames()
                .iter()
                .flat_map(|f| f.values().iter().map(|v| v.to_bits()))
                .collect::<Vec<_>>()
        );
        // Without metadata the text is write_json's, byte for byte.
        let mut h = r.header().clone();
        h.metadata.clear();
        let mut plain = Recording::new(h.clone()).unwrap();
        let mut w = super::super::RecordingWriter::json(Vec::new(), h).unwrap();
        for f in r.frames() {
            plain.push(f.clone()).unwrap();
            w.push(f).unwrap();
        }
        assert_eq!(
            String::from_utf8(w.finish().unwrap()).unwrap(),
            plain.to_json_string().unwrap()
        );
        // Frames out of order are refused and not written.
        let mut w = super::super::RecordingWriter::json(Vec::new(), r.header().clone()).unwrap();
        w.push(&r.frames()[1]).unwrap();
        let before = w.get_mut().len();
        assert!(w.push(&r.frames()[0]).is_err());
        assert_eq!(w.get_mut().len(), before);
        assert_eq!(w.frames(), 1);
    }

    #[test]
    fn a_cut_off_recording_says_so() {
        let s = sample().to_json_string().unwrap();
        for cut in [s.len() - 3, s.len() - 40, s.find("\n").unwrap() + 1] {
            let e = Recording::from_json_str(&s[..cut]).unwrap_err().to_string();
            assert!(e.contains("cut off") && e.contains("line "), "{e}");
            let e = Recording::read_json(&s.as_bytes()[..cut])
                .unwrap_err()
                .to_string();
            assert!(e.contains("cut off"), "{e}");
        }
    }

    #[test]
    fn errors_name_the_place() {
        let s = sample().to_json_string().unwrap();
        // A frame with one value too few.
        let bad = r#"{"format":"facecast-recording","version":1,"layout":{"groups":[{"kind":"jaw"}]},
            "fps":30.0,"frames":[{"index":0,"time":0.0,"values":[1,2,3]},
            {"index":1,"time":0.1,"values":[1,2]}]}"#;
        let e = Recording::from_json_str(bad).unwrap_err().to_string();
        assert!(e.contains("frames[1]") && e.contains("2 values"), "{e}");
        // Syntax error: line and column.
        let e = Recording::from_json_str(&s.replacen("\"values\":[", "\"values\":[x", 1))
            .unwrap_err()
            .to_string();
        assert!(e.contains("line 2 column"), "{e}");
        let e = Recording::from_json_str(&s.replacen("facecast-recording", "other", 1))
            .unwrap_err()
            .to_string();
        assert!(e.contains("format is `other`"), "{e}");
        let e = Recording::from_json_str(&s.replacen("\"time\"", "\"tim\"", 1))
            .unwrap_err()
            .to_string();
        assert!(e.contains("tim"), "{e}");
    }
}
