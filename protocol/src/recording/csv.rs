//! CSV recordings: an optional first line `# facecast-recording {header JSON}`, then a row of
//! column names (`frame,time,` then one named column per channel), then one row per frame.
//!
//! Without the header line (a CSV from elsewhere) the layout is rebuilt from the column names
//! and fps is taken as 30.

use std::io::{BufRead, Write};

use super::json::json_error;
use super::{fmt_f32, fmt_f64, Recording, RecordingHeader, FORMAT_NAME};
use crate::clock::FPS;
use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::layout::Layout;

/// The header line `# facecast-recording {header JSON}` (with its newline).
fn header_line(header: &RecordingHeader) -> Result<String> {
    let json =
        serde_json::to_string(header).map_err(|e| Error::recording("header", e.to_string()))?;
    Ok(format!("# {FORMAT_NAME} {json}\n"))
}

/// The header line and the column names.
pub(crate) fn write_head<W: Write>(out: &mut W, header: &RecordingHeader) -> Result<()> {
    out.write_all(header_line(header)?.as_bytes())?;
    write!(out, "frame,time")?;
    for name in header.layout.channel_names() {
        write!(out, ",{name}")?;
    }
    out.write_all(b"\n")?;
    Ok(())
}

/// One frame's row, with its newline.
pub(crate) fn row(line: &mut String, f: &Frame) {
    line.push_str(&f.index().to_string());
    line.push(',');
    line.push_str(&fmt_f64(f.time()));
    for v in f.values() {
        line.push(',');
        line.push_str(&fmt_f32(*v));
    }
    line.push('\n');
}

/// Copies a CSV recording from `input` to `out` with its header line replaced by `header`'s
/// (e.g. metadata known only at the end of a [`super::RecordingWriter`]). The layout must stay
/// the same; the rest of the file is copied unchanged. Returns the bytes copied after the
/// header line.
pub fn replace_csv_header<R: BufRead, W: Write>(
    mut input: R,
    header: &RecordingHeader,
    mut out: W,
) -> Result<u64> {
    let mut first = String::new();
    input.read_line(&mut first)?;
    let old = first
        .strip_prefix('#')
        .map(str::trim_start)
        .and_then(|r| r.strip_prefix(FORMAT_NAME))
        .ok_or_else(|| {
            Error::recording("line 1", format!("not a `# {FORMAT_NAME}` header line"))
        })?;
    let old: RecordingHeader = serde_json::from_str(old.trim())
        .map_err(|e| Error::recording("line 1 (header JSON)", json_error(e).to_string()))?;
    if old.layout != header.layout {
        return Err(Error::recording(
            "line 1",
            "the new header's layout differs from the file's",
        ));
    }
    out.write_all(header_line(header)?.as_bytes())?;
    let n = std::io::copy(&mut input, &mut out)?;
    out.flush()?;
    Ok(n)
}

impl Recording {
    /// Write the recording as CSV (header line, column names, one row per frame).
    pub fn write_csv<W: Write>(&self, mut out: W) -> Result<()> {
        write_head(&mut out, self.header())?;
        let mut line = String::new();
        for f in self.frames() {
            line.clear();
            row(&mut line, f);
            out.write_all(line.as_bytes())?;
        }
        out.flush()?;
        Ok(())
    }

    /// The recording as a CSV string.
    pub fn to_csv_string(&self) -> Result<String> {
        let mut buf = Vec::new();
        self.write_csv(&mut buf)?;
        String::from_utf8(buf).map_err(|e| Error::recording("CSV", e.to_string()))
    }

    /// Read a CSV recording. Errors name the line and the column.
    pub fn read_csv<R: BufRead>(input: R) -> Result<Recording> {
        let mut lines = input.lines().enumerate();
        let mut next_line = || -> Result<Option<(usize, String)>> {
            for (i, l) in lines.by_ref() {
                let l =
                    l.map_err(|e| Error::recording(format!("line {}", i + 1), e.to_string()))?;
                let l = l.trim_end_matches('\r').to_string();
                if !l.trim().is_empty() {
                    return Ok(Some((i + 1, l)));
                }
            }
            Ok(None)
        };

        let (mut lineno, mut line) =
            next_line()?.ok_or_else(|| Error::recording("line 1", "the file is empty"))?;
        let mut header: Option<RecordingHeader> = None;
        if let Some(rest) = line.strip_prefix('#') {
            let rest = rest.trim_start();
            let json = rest.strip_prefix(FORMAT_NAME).ok_or_else(|| {
                Error::recording(
                    format!("line {lineno}"),
                    format!("a header line must start with `# {FORMAT_NAME}`"),
                )
            })?;
            let h: RecordingHeader = serde_json::from_str(json.trim()).map_err(|e| {
                let inner = json_error(e);
                Error::recording(format!("line {lineno} (header JSON)"), inner.to_string())
            })?;
            header = Some(h);
            (lineno, line) = next_line()?.ok_or_else(|| {
                Error::recording(format!("line {}", lineno + 1), "column names are missing")
            })?;
        }

        let columns: Vec<&str> = line.split(',').map(str::trim).collect();
        if columns.len() < 3 || columns[0] != "frame" || columns[1] != "time" {
            return Err(Error::recording(
                format!("line {lineno}"),
                "column names must start with `frame,time,` followed by channel columns",
            ));
        }
        let layout = Layout::from_channel_names(&columns[2..])
            .map_err(|e| Error::recording(format!("line {lineno}"), e.to_string()))?;
        let header = match header {
            Some(h) => {
                if h.layout != layout {
                    return Err(Error::recording(
                        format!("line {lineno}"),
                        "the columns do not match the layout in the header line",
                    ));
                }
                h
            }
            None => RecordingHeader::new(layout, FPS as f64),
        };
        let names: Vec<String> = columns.iter().map(|s| s.to_string()).collect();
        let mut rec = Recording::new(header)?;
        let layout = rec.layout().clone();

        while let Some((lineno, line)) = next_line()? {
            let fields: Vec<&str> = line.split(',').map(str::trim).collect();
            if fields.len() != names.len() {
                return Err(Error::recording(
                    format!("line {lineno}"),
                    format!("{} fields, expected {}", fields.len(), names.len()),
                ));
            }
            let at = |c: usize| format!("line {lineno} column {} `{}`", c + 1, names[c]);
            let index: u64 = fields[0].parse().map_err(|_| {
                Error::recording(at(0), format!("`{}` is not a frame index", fields[0]))
            })?;
            let time: f64 = fields[1]
                .parse()
                .map_err(|_| Error::recording(at(1), format!("`{}` is not a number", fields[1])))?;
            let mut values = Vec::with_capacity(layout.len());
            for (c, s) in fields.iter().enumerate().skip(2) {
                let v: f32 = s
                    .parse()
                    .map_err(|_| Error::recording(at(c), format!("`{s}` is not a number")))?;
                if !v.is_finite() {
                    return Err(Error::recording(at(c), format!("`{s}` is not finite")));
                }
                values.push(v);
            }
            let frame = Frame::new(layout.clone(), index, time, values)
                .map_err(|e| Error::recording(at(1), e.to_string()))?;
            rec.push(frame).map_err(|e| match e {
                Error::Recording { message, .. } => {
                    Error::recording(format!("line {lineno}"), message)
                }
                other => other,
            })?;
        }
        Ok(rec)
    }

    /// Read a CSV recording from a string.
    pub fn from_csv_str(s: &str) -> Result<Recording> {
        Recording::read_csv(s.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::Group;

    fn sample() -> Recording {
        let layout = Layout::new(vec![Group::Jaw, Group::Expression { count: 2 }]).unwrap();
        let mut r = Recording::new(RecordingHeader::new(layout, 30.0)).unwrap();
        r.set_provenance(Some(48000), None, Some(3));
        let l = r.layout().clone();
        r.push(Frame::new(l.clone(), 0, 0.0, vec![0.1, -0.0, 1e-30, 7.0, 0.5]).unwrap())
            .unwrap();
        r.push(Frame::new(l, 1, 1.0 / 30.0, vec![1.0, 2.0, 3.0, 4.0, 5.0]).unwrap())
            .unwrap();
        r
    }

    #[test]
    fn round_trip_and_columns() {
        let r = sample();
        let s = r.to_csv_string().unwrap();
        let lines: Vec<&str> = s.lines().collect();
        assert!(lines[0].starts_with("# facecast-recording {"));
        assert_eq!(
            lines[1],
            "frame,time,jaw.x,jaw.y,jaw.z,expression.0,expression.1"
        );
        assert_eq!(Recording::from_csv_str(&s).unwrap(), r);
    }

    #[test]
    fn a_writer_writes_what_write_csv_writes_and_the_header_can_be_replaced() {
        let r = sample();
        let mut w = super::super::RecordingWriter::csv(Vec::new(), r.header().clone()).unwrap();
        for f in r.frames() {
            w.push(f).unwrap();
        }
        let text = w.finish().unwrap();
        assert_eq!(
            String::from_utf8(text.clone()).unwrap(),
            r.to_csv_string().unwrap()
        );
        let mut h = r.header().clone();
        h.metadata
            .insert("chunk_starts".into(), serde_json::json!([0, 1]));
        let mut out = Vec::new();
        replace_csv_header(text.as_slice(), &h, &mut out).unwrap();
        let back = Recording::from_csv_str(std::str::from_utf8(&out).unwrap()).unwrap();
        assert_eq!(back.header(), &h);
        assert_eq!(back.frames(), r.frames());
        let mut other = h.clone();
        other.layout = Layout::new(vec![Group::Jaw]).unwrap();
        assert!(replace_csv_header(text.as_slice(), &other, Vec::new()).is_err());
    }

    #[test]
    fn import_without_header_line() {
        let s = "frame,time,jaw.x,jaw.y,jaw.z\n0,0.0,1,2,3\n\n1,0.0333,4,5,6\n";
        let r = Recording::from_csv_str(s).unwrap();
        assert_eq!(r.header().fps, 30.0);
        assert_eq!(r.frames()[1].values(), &[4.0, 5.0, 6.0]);
    }

    #[test]
    fn errors_name_line_and_column() {
        let e = |s: &str| Recording::from_csv_str(s).unwrap_err().to_string();
        let msg = e("frame,time,jaw.x,jaw.y,jaw.z\n0,0.0,1,zz,3\n");
        assert!(
            msg.contains("line 2 column 4 `jaw.y`") && msg.contains("zz"),
            "{msg}"
        );
        let msg = e("frame,time,jaw.x,jaw.y,jaw.z\n0,0.0,1,2\n");
        assert!(
            msg.contains("line 2") && msg.contains("4 fields, expected 5"),
            "{msg}"
        );
        let msg = e("frame,time,jaw.x,jaw.q,jaw.z\n");
        assert!(msg.contains("line 1") && msg.contains("jaw.q"), "{msg}");
        let msg = e("frame,time,jaw.x,jaw.y,jaw.z\n0,0.0,1,2,NaN\n");
        assert!(msg.contains("not finite"), "{msg}");
        let msg = e("frame,time,jaw.x,jaw.y,jaw.z\n1,0.0,1,2,3\n1,0.0,1,2,3\n");
        assert!(
            msg.contains("line 3") && msg.contains("does not follow"),
            "{msg}"
        );
        let msg = e("# facecast-recording {\"fps\":}\nframe,time,jaw.x,jaw.y,jaw.z\n");
        assert!(msg.contains("line 1 (header JSON)"), "{msg}");
        assert!(e("").contains("empty"));
    }
}
