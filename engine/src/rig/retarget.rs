//! Linear retargeting from any layout to any other: `y = clamp(M x + c)`, with rows and columns
//! named by channel (`arkit.jawOpen`, `expression.3`, `jaw.x`; see
//! `facecast_protocol::Group::channel_name`), read from JSON or CSV. The blendshape name tables
//! receivers use (ARKit, Perfect Sync, VRM0 presets) are `facecast_protocol::osc::NameTable`.
//!
//! JSON:
//! ```json
//! {"format": "facecast-map", "version": 1,
//!  "rows": ["arkit.jawOpen", "arkit.mouthFunnel"],
//!  "columns": ["jaw.x", "expression.0"],
//!  "matrix": [[2.5, 0.0], [0.0, 0.8]],
//!  "offset": [0.0, 0.0],
//!  "pass": ["neck"]}
//! ```
//! CSV: a header `target,offset,<column>...`, then one line per row: `arkit.jawOpen,0,2.5,0`.
//!
//! The output layout holds every group a row names (channels of it no row names are 0) plus the
//! `pass` groups, copied unchanged from the input (e.g. the head's neck rotation). ARKit
//! channels are clamped to `[0, 1]`; rotations and expression coefficients are not bounded.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;

use facecast_protocol::osc::{NameTable, VRM0_VOWELS};
use facecast_protocol::{Frame, Group, GroupKind, Layout, ARKIT_NAMES};
use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// The `format` field of a JSON map file.
pub const MAP_FORMAT: &str = "facecast-map";

/// A map file as read or written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapFile {
    /// Always [`MAP_FORMAT`].
    pub format: String,
    /// File format version, 1.
    pub version: u32,
    /// Output channel of each row of `matrix` (e.g. `arkit.jawOpen`).
    pub rows: Vec<String>,
    /// Input channel of each column of `matrix` (e.g. `jaw.x`).
    pub columns: Vec<String>,
    /// `M`: one row per entry of `rows`, one value per entry of `columns`.
    pub matrix: Vec<Vec<f32>>,
    /// `c`, one per row; empty means zeros.
    #[serde(default)]
    pub offset: Vec<f32>,
    /// Groups copied from input to output unchanged.
    #[serde(default)]
    pub pass: Vec<String>,
    /// Free-form notes (how it was made, fit error).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub metadata: BTreeMap<String, serde_json::Value>,
}

/// The group and index inside it of a channel name, e.g. `arkit.jawOpen` → (Arkit, 17).
/// `count` (expression coefficients, vertices) comes from the largest index seen.
fn parse_channel(name: &str) -> Option<(GroupKind, usize)> {
    let (prefix, rest) = name.split_once('.')?;
    let kind = GroupKind::from_name(prefix)?;
    const XYZ: [&str; 3] = ["x", "y", "z"];
    const EYES: [&str; 6] = [
        "left_x", "left_y", "left_z", "right_x", "right_y", "right_z",
    ];
    let i = match kind {
        GroupKind::Expression => rest.parse().ok()?,
        GroupKind::Global | GroupKind::Neck | GroupKind::Jaw => {
            XYZ.iter().position(|s| *s == rest)?
        }
        GroupKind::Eyes => EYES.iter().position(|s| *s == rest)?,
        GroupKind::Arkit => ARKIT_NAMES
            .iter()
            .position(|s| s.eq_ignore_ascii_case(rest))?,
        GroupKind::Vertices => {
            let (v, c) = rest.split_once('.')?;
            // A vertex index past any layout's is not a channel (and 3 × it may overflow).
            v.parse::<usize>()
                .ok()?
                .checked_mul(3)?
                .checked_add(XYZ.iter().position(|s| *s == c)?)?
        }
    };
    Some((kind, i))
}

fn group_for(kind: GroupKind, count: usize) -> Group {
    match kind {
        GroupKind::Expression => Group::Expression { count },
        GroupKind::Global => Group::Global,
        GroupKind::Neck => Group::Neck,
        GroupKind::Jaw => Group::Jaw,
        GroupKind::Eyes => Group::Eyes,
        GroupKind::Arkit => Group::Arkit,
        GroupKind::Vertices => Group::Vertices {
            count: count.div_ceil(3),
        },
    }
}

/// A linear map bound to an input layout.
#[derive(Debug, Clone)]
pub struct LinearMap {
    input: Arc<Layout>,
    output: Arc<Layout>,
    /// Dense `out_rows × in_cols` over the named channels only.
    matrix: Vec<f32>,
    offset: Vec<f32>,
    /// Input value index of each column.
    cols: Vec<usize>,
    /// Output value index of each row.
    rows: Vec<usize>,
    /// (input range, output range) of each pass-through group.
    pass: Vec<(std::ops::Range<usize>, std::ops::Range<usize>)>,
    /// Output indices clamped to [0, 1].
    bounded: Vec<bool>,
}

impl MapFile {
    /// Reads a map: CSV when the extension is `.csv`, JSON otherwise (checking format and
    /// version).
    pub fn read(path: &Path) -> Result<MapFile> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        let bad = |m: String| Error::File {
            path: path.to_path_buf(),
            message: m,
        };
        if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
        {
            MapFile::from_csv(&text).map_err(|e| bad(e.to_string()))
        } else {
            let m: MapFile = serde_json::from_str(&text).map_err(|e| bad(e.to_string()))?;
            if m.format != MAP_FORMAT || m.version != 1 {
                return Err(bad(format!(
                    "format `{}` version {}: expected `{MAP_FORMAT}` version 1",
                    m.format, m.version
                )));
            }
            Ok(m)
        }
    }

    /// CSV: header `target,offset,<columns>`, one line per output channel.
    pub fn from_csv(text: &str) -> Result<MapFile> {
        let mut lines = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'));
        let header: Vec<&str> = lines
            .next()
            .ok_or_else(|| Error::InvalidInput("map CSV is empty".into()))?
            .split(',')
            .map(str::trim)
            .collect();
        if header.len() < 3 || header[0] != "target" || header[1] != "offset" {
            return Err(Error::InvalidInput(
                "map CSV header must start with `target,offset,` followed by input channel names"
                    .into(),
            ));
        }
        let columns: Vec<String> = header[2..].iter().map(|s| s.to_string()).collect();
        let (mut rows, mut matrix, mut offset) = (Vec::new(), Vec::new(), Vec::new());
        for (ln, line) in lines.enumerate() {
            let cells: Vec<&str> = line.split(',').map(str::trim).collect();
            if cells.len() != header.len() {
                return Err(Error::InvalidInput(format!(
                    "map CSV row {} has {} cells, the header has {}",
                    ln + 2,
                    cells.len(),
                    header.len()
                )));
            }
            let num = |s: &str| -> Result<f32> {
                s.parse::<f32>()
                    .ok()
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| {
                        Error::InvalidInput(format!(
                            "map CSV row {}: `{s}` is not a number",
                            ln + 2
                        ))
                    })
            };
            rows.push(cells[0].to_string());
            offset.push(num(cells[1])?);
            matrix.push(
                cells[2..]
                    .iter()
                    .map(|c| num(c))
                    .collect::<Result<Vec<f32>>>()?,
            );
        }
        Ok(MapFile {
            format: MAP_FORMAT.into(),
            version: 1,
            rows,
            columns,
            matrix,
            offset,
            pass: Vec::new(),
            metadata: BTreeMap::new(),
        })
    }

    /// The CSV form (pass-through groups and metadata are JSON-only).
    pub fn to_csv(&self) -> String {
        let mut s = String::from("target,offset");
        for c in &self.columns {
            s.push(',');
            s.push_str(c);
        }
        s.push('\n');
        for (i, r) in self.rows.iter().enumerate() {
            s.push_str(r);
            s.push_str(&format!(",{}", self.offset.get(i).copied().unwrap_or(0.0)));
            for v in &self.matrix[i] {
                s.push_str(&format!(",{v}"));
            }
            s.push('\n');
        }
        s
    }

    /// Writes the map: CSV when the extension is `.csv`, pretty JSON otherwise.
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = if path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("csv"))
        {
            self.to_csv()
        } else {
            serde_json::to_string_pretty(self).map_err(|e| Error::InvalidInput(e.to_string()))?
        };
        std::fs::write(path, text).map_err(|e| Error::Io {
            path: path.to_path_buf(),
            source: e,
        })
    }
}

impl LinearMap {
    /// Binds `map` to frames of `input`. Errors name the first row or column that does not fit.
    pub fn new(map: &MapFile, input: Arc<Layout>) -> Result<LinearMap> {
        let nr = map.rows.len();
        let nc = map.columns.len();
        if nr == 0 && map.pass.is_empty() {
            return Err(Error::InvalidInput(
                "map has no rows and no pass groups".into(),
            ));
        }
        if map.matrix.len() != nr {
            return Err(Error::InvalidInput(format!(
                "map has {nr} row names but {} matrix rows",
                map.matrix.len()
            )));
        }
        if let Some((i, r)) = map.matrix.iter().enumerate().find(|(_, r)| r.len() != nc) {
            return Err(Error::InvalidInput(format!(
                "map row {i} (`{}`) has {} values for {nc} columns",
                map.rows[i],
                r.len()
            )));
        }
        if !map.offset.is_empty() && map.offset.len() != nr {
            return Err(Error::InvalidInput(format!(
                "map has {} offsets for {nr} rows",
                map.offset.len()
            )));
        }
        if map
            .matrix
            .iter()
            .flatten()
            .chain(&map.offset)
            .any(|v| !v.is_finite())
        {
            return Err(Error::InvalidInput("map has a non-finite value".into()));
        }
        let mut cols = Vec::with_capacity(nc);
        for c in &map.columns {
            let (kind, i) = parse_channel(c).ok_or_else(|| {
                Error::InvalidInput(format!("map column `{c}` is not a channel name"))
            })?;
            let r = input.range(kind).ok_or_else(|| {
                Error::InvalidInput(format!(
                    "map column `{c}`: the input layout has no `{}` group",
                    kind.name()
                ))
            })?;
            if i >= r.len() {
                return Err(Error::InvalidInput(format!(
                    "map column `{c}`: the input's `{}` group has only {} channels",
                    kind.name(),
                    r.len()
                )));
            }
            cols.push(r.start + i);
        }
        // Output groups: those the rows name (sized by the largest index), then pass groups.
        let mut sizes: BTreeMap<GroupKind, usize> = BTreeMap::new();
        let mut parsed = Vec::with_capacity(nr);
        for r in &map.rows {
            let (kind, i) = parse_channel(r).ok_or_else(|| {
                Error::InvalidInput(format!("map row `{r}` is not a channel name"))
            })?;
            let e = sizes.entry(kind).or_insert(0);
            *e = (*e).max(i + 1);
            parsed.push((kind, i));
        }
        let mut groups: Vec<Group> = sizes.iter().map(|(k, n)| group_for(*k, *n)).collect();
        let mut pass_kinds = Vec::new();
        for p in &map.pass {
            let kind = GroupKind::from_name(p)
                .ok_or_else(|| Error::InvalidInput(format!("map pass group `{p}` is unknown")))?;
            if sizes.contains_key(&kind) {
                return Err(Error::InvalidInput(format!(
                    "map group `{p}` is both passed through and mapped"
                )));
            }
            match input.find(kind) {
                Some((g, _)) => {
                    groups.push(g);
                    pass_kinds.push(kind);
                }
                // A pass group the input lacks is simply absent (e.g. no head model).
                None => continue,
            }
        }
        let output =
            Arc::new(Layout::canonical(groups).map_err(|e| Error::InvalidInput(e.to_string()))?);
        let mut rows = Vec::with_capacity(nr);
        for (kind, i) in &parsed {
            let r = output.range(*kind).ok_or_else(|| {
                Error::InvalidInput(format!("map output has no `{}` group", kind.name()))
            })?;
            if rows.contains(&(r.start + i)) {
                return Err(Error::InvalidInput(format!(
                    "map row `{}.{}` appears twice",
                    kind.name(),
                    i
                )));
            }
            rows.push(r.start + i);
        }
        let pass = pass_kinds
            .iter()
            .filter_map(|k| Some((input.range(*k)?, output.range(*k)?)))
            .collect();
        let mut bounded = vec![false; output.len()];
        if let Some(r) = output.range(GroupKind::Arkit) {
            bounded[r].iter_mut().for_each(|b| *b = true);
        }
        Ok(LinearMap {
            input,
            output,
            matrix: map.matrix.iter().flatten().copied().collect(),
            offset: if map.offset.is_empty() {
                vec![0.0; nr]
            } else {
                map.offset.clone()
            },
            cols,
            rows,
            pass,
            bounded,
        })
    }

    /// The layout the map reads.
    pub fn input_layout(&self) -> &Arc<Layout> {
        &self.input
    }
    /// The layout it writes: the groups its rows name plus the `pass` groups.
    pub fn output_layout(&self) -> &Arc<Layout> {
        &self.output
    }

    /// Maps one frame (same index and time).
    pub fn apply(&self, frame: &Frame) -> Result<Frame> {
        if frame.layout().as_ref() != self.input.as_ref() {
            return Err(Error::InvalidInput(format!(
                "retarget map built for {} channels got a frame with {}",
                self.input.len(),
                frame.layout().len()
            )));
        }
        let x = frame.values();
        let mut y = vec![0.0f32; self.output.len()];
        let nc = self.cols.len();
        for (ri, &out) in self.rows.iter().enumerate() {
            let m = &self.matrix[ri * nc..(ri + 1) * nc];
            let mut s = self.offset[ri];
            for (w, &c) in m.iter().zip(&self.cols) {
                s += w * x[c];
            }
            y[out] = s;
        }
        for (src, dst) in &self.pass {
            y[dst.clone()].copy_from_slice(&x[src.clone()]);
        }
        for (v, b) in y.iter_mut().zip(&self.bounded) {
            if *b {
                *v = v.clamp(0.0, 1.0);
            }
        }
        Frame::new(self.output.clone(), frame.index(), frame.time(), y)
            .map_err(|e| Error::InvalidInput(e.to_string()))
    }
}

/// A map as users name one: `builtin:NAME` (see [`builtin_map`]) or a JSON/CSV file.
pub fn map_from_spec(spec: &str) -> Result<MapFile> {
    if let Some(name) = spec.strip_prefix("builtin:") {
        return builtin_map(name).ok_or_else(|| {
            Error::Config(format!(
                "map {spec}: unknown built-in map (arkit-vrm0, arkit-flame-jaw)"
            ))
        });
    }
    MapFile::read(std::path::Path::new(spec))
}

/// The spec of the built-in map that fills VRM0 presets into ARKit slots.
pub const VRM0_MAP: &str = "builtin:arkit-vrm0";

/// The blendshape names a receiver gets, given the names asked for and the map spec. The
/// [`VRM0_MAP`] fills VRM0 presets into ARKit slots (jawOpen carries "A"), which only a
/// receiver that takes shapes `by_name` can tell apart: there it selects the VRM0 names, and it
/// is refused where shapes go by position. VRM0 names without a map are refused too (they
/// would relabel unmapped ARKit motion). `receiver` names the receiver in the messages.
pub fn names_for_map(
    receiver: &str,
    by_name: bool,
    names: Option<NameTable>,
    map: Option<&str>,
) -> Result<Option<NameTable>> {
    let refuse = |why: String| Err(Error::Config(why));
    match (map == Some(VRM0_MAP), names) {
        (true, _) if !by_name => refuse(format!(
            "the map {VRM0_MAP} puts VRM0 presets (A I U E O, Blink_L/R) in ARKit slots, and a \
             {receiver} receiver takes shapes by position, so it would read \"A\" as jawOpen: \
             send to a vmc receiver, or arkit in per-shape mode, which get them by their VRM0 \
             names"
        )),
        (true, None | Some(NameTable::Vrm0)) => Ok(Some(NameTable::Vrm0)),
        (true, Some(other)) => refuse(format!(
            "the map {VRM0_MAP} fills VRM0 presets, but the {} names would send them under \
             ARKit names (jawOpen would carry \"A\"): use the vrm0 names or none",
            other.label()
        )),
        (false, Some(NameTable::Vrm0)) if map.is_none() => refuse(format!(
            "the vrm0 names send jawOpen as \"A\", mouthPucker as \"U\", …, which is right \
             only for motion mapped to VRM0 presets: add the map {VRM0_MAP}"
        )),
        (false, names) => Ok(names),
    }
}

/// Built-in maps by name: `arkit-vrm0` (ARKit-52 → VRM0 presets carried in ARKit slots, see
/// [`VRM0_VOWELS`]; eyes, blinks pass; weights are a hand-made viseme approximation) and
/// `arkit-flame-jaw` (jawOpen → FLAME jaw pitch, 0.35 rad at 1, neck passed).
pub fn builtin_map(name: &str) -> Option<MapFile> {
    let a = |n: &str| format!("arkit.{n}");
    let (rows, columns, matrix, pass): (Vec<String>, Vec<String>, Vec<Vec<f32>>, Vec<String>) =
        match name {
            "arkit-vrm0" => {
                let cols = [
                    "jawOpen",
                    "mouthFunnel",
                    "mouthPucker",
                    "mouthStretchLeft",
                    "mouthStretchRight",
                    "mouthSmileLeft",
                    "mouthSmileRight",
                    "eyeBlinkLeft",
                    "eyeBlinkRight",
                ];
                // A: open; I: wide smile, little opening; U: pucker; E: stretch, half open;
                // O: funnel with opening. Rows in VRM0_VOWELS order, then blinks.
                let m = vec![
                    vec![1.0, -0.3, -0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    vec![-0.3, 0.0, 0.0, 0.5, 0.5, 0.5, 0.5, 0.0, 0.0],
                    vec![0.0, 0.3, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    vec![0.4, 0.0, 0.0, 0.5, 0.5, 0.0, 0.0, 0.0, 0.0],
                    vec![0.5, 1.0, 0.2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                    vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0],
                    vec![0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0],
                ];
                let mut rows: Vec<String> = VRM0_VOWELS.iter().map(|(c, _)| a(c)).collect();
                rows.push(a("eyeBlinkLeft"));
                rows.push(a("eyeBlinkRight"));
                (
                    rows,
                    cols.iter().map(|c| a(c)).collect(),
                    m,
                    vec!["global".into(), "neck".into(), "eyes".into()],
                )
            }
            "arkit-flame-jaw" => (
                vec!["jaw.x".into()],
                vec![a("jawOpen")],
                vec![vec![0.35]],
                vec!["global".into(), "neck".into(), "eyes".into()],
            ),
            _ => return None,
        };
    let offset = vec![0.0; rows.len()];
    Some(MapFile {
        format: MAP_FORMAT.into(),
        version: 1,
        rows,
        columns,
        matrix,
        offset,
        pass,
        metadata: BTreeMap::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channel_names_parse() {
        assert_eq!(parse_channel("arkit.jawOpen"), Some((GroupKind::Arkit, 17)));
        assert_eq!(parse_channel("arkit.JAWOPEN"), Some((GroupKind::Arkit, 17)));
        assert_eq!(
            parse_channel("expression.7"),
            Some((GroupKind::Expression, 7))
        );
        assert_eq!(parse_channel("eyes.right_y"), Some((GroupKind::Eyes, 4)));
        assert_eq!(
            parse_channel("vertices.2.z"),
            Some((GroupKind::Vertices, 8))
        );
        assert_eq!(parse_channel("jaw.w"), None);
        assert_eq!(parse_channel("ears.x"), None);
        // 3 × this index overflows to 2: it was read as `vertices.0.z`.
        assert_eq!(parse_channel("vertices.6148914691236517206.x"), None);
        assert_eq!(
            parse_channel(&format!("vertices.{}.z", usize::MAX / 3 - 1)),
            Some((GroupKind::Vertices, usize::MAX - 1))
        );
    }

    #[test]
    fn the_vrm0_map_selects_vrm0_names_where_shapes_go_by_name_only() {
        let n = |by_name, names, map| names_for_map("x", by_name, names, map);
        assert_eq!(
            n(true, None, Some(VRM0_MAP)).unwrap(),
            Some(NameTable::Vrm0)
        );
        let vrm0 = Some(NameTable::Vrm0);
        assert_eq!(n(true, vrm0, Some(VRM0_MAP)).unwrap(), vrm0);
        assert!(n(false, None, Some(VRM0_MAP)).is_err());
        assert!(n(true, Some(NameTable::PerfectSync), Some(VRM0_MAP)).is_err());
        assert!(n(true, vrm0, None).is_err());
        // Another map with VRM0 names is the user's choice; no map and no names pass.
        assert_eq!(n(true, vrm0, Some("my-map.json")).unwrap(), vrm0);
        assert_eq!(n(false, None, None).unwrap(), None);
        let ps = Some(NameTable::PerfectSync);
        assert_eq!(n(false, ps, Some("builtin:arkit-flame-jaw")).unwrap(), ps);
    }
}
