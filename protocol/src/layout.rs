//! Layouts: which channel groups a frame carries, in which order. A layout is data (it is
//! serialised into recordings and model manifests), so a model declares what it outputs
//! without a Rust type per rig.

use serde::{Deserialize, Serialize};

use crate::arkit::{ARKIT_COUNT, ARKIT_NAMES};
use crate::error::{Error, Result};

/// Largest FLAME expression count a layout may declare (FLAME itself has 100; the margin is for
/// models with extended bases, the bound keeps untrusted files from asking for huge buffers).
pub const MAX_EXPRESSION: usize = 4096;
/// Largest vertex count a layout may declare (FLAME's mesh has 5023, BIWI's 23370).
pub const MAX_VERTICES: usize = 200_000;

/// The kind of a channel group. At most one group of each kind is in a layout.
///
/// The declaration order is the canonical order ([`Layout::canonical`]): FLAME's own pose order
/// (global, neck, jaw, eyes) after the expression coefficients, then ARKit, then vertices.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GroupKind {
    /// FLAME expression coefficients (`n` values, model-defined count).
    Expression,
    /// FLAME global (root) rotation, axis-angle radians (3 values).
    Global,
    /// FLAME neck joint rotation, axis-angle radians (3 values).
    Neck,
    /// FLAME jaw joint rotation, axis-angle radians (3 values).
    Jaw,
    /// FLAME eye rotations, axis-angle radians: left x, y, z then right x, y, z (6 values).
    Eyes,
    /// The 52 ARKit blendshape weights in canonical order, nominally in `[0, 1]`.
    Arkit,
    /// Raw vertex positions, `n` vertices × (x, y, z).
    Vertices,
}

impl GroupKind {
    /// Every kind, in canonical order.
    pub const ALL: [GroupKind; 7] = [
        GroupKind::Expression,
        GroupKind::Global,
        GroupKind::Neck,
        GroupKind::Jaw,
        GroupKind::Eyes,
        GroupKind::Arkit,
        GroupKind::Vertices,
    ];

    /// The group's name as used in JSON, CSV column prefixes and OSC addresses.
    pub fn name(self) -> &'static str {
        match self {
            GroupKind::Expression => "expression",
            GroupKind::Global => "global",
            GroupKind::Neck => "neck",
            GroupKind::Jaw => "jaw",
            GroupKind::Eyes => "eyes",
            GroupKind::Arkit => "arkit",
            GroupKind::Vertices => "vertices",
        }
    }

    /// The kind named `name` (exact, lower case), if any.
    pub fn from_name(name: &str) -> Option<GroupKind> {
        GroupKind::ALL.into_iter().find(|k| k.name() == name)
    }

    /// Whether the group is a FLAME rotation (axis-angle, radians).
    pub fn is_rotation(self) -> bool {
        matches!(
            self,
            GroupKind::Global | GroupKind::Neck | GroupKind::Jaw | GroupKind::Eyes
        )
    }
}

/// One channel group of a layout.
///
/// Serialised as `{"kind": "expression", "count": 50}`, `{"kind": "jaw"}`,
/// `{"kind": "vertices", "count": 5023}` (a vertex count; the group holds `3 × count` values).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Group {
    /// FLAME expression coefficients.
    Expression {
        /// Number of coefficients.
        count: usize,
    },
    /// FLAME global rotation (3).
    Global,
    /// FLAME neck rotation (3).
    Neck,
    /// FLAME jaw rotation (3).
    Jaw,
    /// FLAME eye rotations (6).
    Eyes,
    /// ARKit-52 blendshape weights (52).
    Arkit,
    /// Raw vertices.
    Vertices {
        /// Number of vertices (the group holds `3 × count` values).
        count: usize,
    },
}

impl Group {
    /// The group's kind.
    pub fn kind(&self) -> GroupKind {
        match self {
            Group::Expression { .. } => GroupKind::Expression,
            Group::Global => GroupKind::Global,
            Group::Neck => GroupKind::Neck,
            Group::Jaw => GroupKind::Jaw,
            Group::Eyes => GroupKind::Eyes,
            Group::Arkit => GroupKind::Arkit,
            Group::Vertices { .. } => GroupKind::Vertices,
        }
    }

    /// Number of f32 values the group occupies in a frame.
    pub fn len(&self) -> usize {
        match self {
            Group::Expression { count } => *count,
            Group::Global | Group::Neck | Group::Jaw => 3,
            Group::Eyes => 6,
            Group::Arkit => ARKIT_COUNT,
            Group::Vertices { count } => 3 * count,
        }
    }

    /// Whether the group holds no values (never true for a group inside a valid [`Layout`]).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The name of channel `i` of this group, e.g. `jaw.x`, `eyes.right_y`, `arkit.jawOpen`,
    /// `expression.7`, `vertices.12.z`. These are the CSV column names.
    pub fn channel_name(&self, i: usize) -> String {
        const XYZ: [&str; 3] = ["x", "y", "z"];
        const EYES: [&str; 6] = [
            "left_x", "left_y", "left_z", "right_x", "right_y", "right_z",
        ];
        let prefix = self.kind().name();
        match self {
            Group::Expression { .. } => format!("{prefix}.{i}"),
            Group::Global | Group::Neck | Group::Jaw => format!("{prefix}.{}", XYZ[i % 3]),
            Group::Eyes => format!("{prefix}.{}", EYES[i % 6]),
            Group::Arkit => format!("{prefix}.{}", ARKIT_NAMES[i % ARKIT_COUNT]),
            Group::Vertices { .. } => format!("{prefix}.{}.{}", i / 3, XYZ[i % 3]),
        }
    }

    fn validate(&self) -> Result<()> {
        match *self {
            Group::Expression { count } if count == 0 || count > MAX_EXPRESSION => {
                Err(Error::Layout(format!(
                    "expression count {count} is outside 1..={MAX_EXPRESSION}"
                )))
            }
            Group::Vertices { count } if count == 0 || count > MAX_VERTICES => Err(Error::Layout(
                format!("vertex count {count} is outside 1..={MAX_VERTICES}"),
            )),
            _ => Ok(()),
        }
    }
}

/// An ordered set of channel groups with their offsets into a frame's flat value vector.
///
/// Serialised as `{"groups": [...]}`; deserialising validates it like [`Layout::new`].
#[derive(Clone, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(try_from = "LayoutSpec", into = "LayoutSpec")]
pub struct Layout {
    groups: Vec<Group>,
    offsets: Vec<usize>,
    len: usize,
}

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct LayoutSpec {
    groups: Vec<Group>,
}

impl TryFrom<LayoutSpec> for Layout {
    type Error = Error;
    fn try_from(spec: LayoutSpec) -> Result<Layout> {
        Layout::new(spec.groups)
    }
}

impl From<Layout> for LayoutSpec {
    fn from(layout: Layout) -> LayoutSpec {
        LayoutSpec {
            groups: layout.groups,
        }
    }
}

impl Layout {
    /// A layout of `groups` in the given order. Errors if it is empty, repeats a kind, or a
    /// group's count is zero or above its bound.
    pub fn new(groups: Vec<Group>) -> Result<Layout> {
        if groups.is_empty() {
            return Err(Error::Layout("a layout needs at least one group".into()));
        }
        let mut offsets = Vec::with_capacity(groups.len());
        let mut len = 0usize;
        for (i, g) in groups.iter().enumerate() {
            g.validate()?;
            if groups[..i].iter().any(|h| h.kind() == g.kind()) {
                return Err(Error::Layout(format!(
                    "group `{}` appears more than once",
                    g.kind().name()
                )));
            }
            offsets.push(len);
            len += g.len();
        }
        Ok(Layout {
            groups,
            offsets,
            len,
        })
    }

    /// `groups` sorted into canonical order ([`GroupKind`] declaration order).
    pub fn canonical(mut groups: Vec<Group>) -> Result<Layout> {
        groups.sort_by_key(|g| g.kind());
        Layout::new(groups)
    }

    /// The full FLAME parameter set: `expression[n]`, global, neck, jaw, eyes.
    pub fn flame(expression: usize) -> Result<Layout> {
        Layout::new(vec![
            Group::Expression { count: expression },
            Group::Global,
            Group::Neck,
            Group::Jaw,
            Group::Eyes,
        ])
    }

    /// Only the 52 ARKit blendshapes.
    pub fn arkit() -> Layout {
        Layout {
            groups: vec![Group::Arkit],
            offsets: vec![0],
            len: ARKIT_COUNT,
        }
    }

    /// The groups, in frame order.
    pub fn groups(&self) -> &[Group] {
        &self.groups
    }

    /// Total number of f32 values in a frame of this layout.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Always false: a valid layout has at least one non-empty group.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The group of `kind` and its value range in the flat frame vector.
    pub fn find(&self, kind: GroupKind) -> Option<(Group, std::ops::Range<usize>)> {
        let i = self.groups.iter().position(|g| g.kind() == kind)?;
        let start = self.offsets[i];
        Some((self.groups[i], start..start + self.groups[i].len()))
    }

    /// Value range of the group of `kind`, if the layout has one.
    pub fn range(&self, kind: GroupKind) -> Option<std::ops::Range<usize>> {
        self.find(kind).map(|(_, r)| r)
    }

    /// Whether the layout has a group of `kind`.
    pub fn contains(&self, kind: GroupKind) -> bool {
        self.groups.iter().any(|g| g.kind() == kind)
    }

    /// Offset of each group's first value in the flat frame vector, parallel to [`Self::groups`].
    pub fn offsets(&self) -> &[usize] {
        &self.offsets
    }

    /// The name of every channel in frame order (see [`Group::channel_name`]).
    pub fn channel_names(&self) -> Vec<String> {
        let mut names = Vec::with_capacity(self.len);
        for g in &self.groups {
            for i in 0..g.len() {
                names.push(g.channel_name(i));
            }
        }
        names
    }

    /// Rebuild a layout from channel names as written by [`Self::channel_names`] (used when
    /// importing a CSV without a header line). Errors name the first column that does not fit.
    pub fn from_channel_names<S: AsRef<str>>(names: &[S]) -> Result<Layout> {
        let mut groups: Vec<Group> = Vec::new();
        let mut i = 0;
        while i < names.len() {
            let name = names[i].as_ref();
            let prefix = name.split('.').next().unwrap_or_default();
            let kind = GroupKind::from_name(prefix).ok_or_else(|| {
                Error::Layout(format!("column `{name}` does not name a known group"))
            })?;
            // Count the run of columns with this prefix, then check they are exactly the
            // names the group would have.
            let run = names[i..]
                .iter()
                .take_while(|n| n.as_ref().split('.').next() == Some(prefix))
                .count();
            let group = match kind {
                GroupKind::Expression => Group::Expression { count: run },
                GroupKind::Global => Group::Global,
                GroupKind::Neck => Group::Neck,
                GroupKind::Jaw => Group::Jaw,
                GroupKind::Eyes => Group::Eyes,
                GroupKind::Arkit => Group::Arkit,
                GroupKind::Vertices => Group::Vertices { count: run / 3 },
            };
            if group.len() != run {
                return Err(Error::Layout(format!(
                    "group `{prefix}` has {run} columns, expected {}",
                    group.len()
                )));
            }
            for (j, n) in names[i..i + run].iter().enumerate() {
                let want = group.channel_name(j);
                if n.as_ref() != want {
                    return Err(Error::Layout(format!(
                        "column `{}` found where `{want}` was expected",
                        n.as_ref()
                    )));
                }
            }
            groups.push(group);
            i += run;
        }
        Layout::new(groups)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_and_lengths() {
        let l = Layout::new(vec![Group::Arkit, Group::Jaw, Group::Neck]).unwrap();
        assert_eq!(l.len(), 58);
        assert_eq!(l.offsets(), &[0, 52, 55]);
        assert_eq!(l.range(GroupKind::Neck), Some(55..58));
        assert_eq!(l.range(GroupKind::Eyes), None);
    }

    #[test]
    fn rejects_bad_layouts() {
        assert!(Layout::new(vec![]).is_err());
        assert!(Layout::new(vec![Group::Jaw, Group::Jaw]).is_err());
        assert!(Layout::new(vec![Group::Expression { count: 0 }]).is_err());
        assert!(Layout::new(vec![Group::Vertices {
            count: MAX_VERTICES + 1
        }])
        .is_err());
    }

    #[test]
    fn serde_form_and_validation() {
        let l = Layout::flame(50).unwrap();
        let j = serde_json::to_string(&l).unwrap();
        assert_eq!(
            j,
            r#"{"groups":[{"kind":"expression","count":50},{"kind":"global"},{"kind":"neck"},{"kind":"jaw"},{"kind":"eyes"}]}"#
        );
        let back: Layout = serde_json::from_str(&j).unwrap();
        assert_eq!(back, l);
        let dup = r#"{"groups":[{"kind":"jaw"},{"kind":"jaw"}]}"#;
        let err = serde_json::from_str::<Layout>(dup).unwrap_err().to_string();
        assert!(err.contains("more than once"), "{err}");
        assert!(serde_json::from_str::<Layout>(r#"{"groups":[{"kind":"ears"}]}"#).is_err());
    }

    #[test]
    fn channel_names_round_trip() {
        let l = Layout::new(vec![
            Group::Eyes,
            Group::Arkit,
            Group::Vertices { count: 2 },
            Group::Expression { count: 3 },
        ])
        .unwrap();
        let names = l.channel_names();
        assert_eq!(names[0], "eyes.left_x");
        assert_eq!(names[6 + 17], "arkit.jawOpen");
        assert_eq!(names[58 + 5], "vertices.1.z");
        assert_eq!(Layout::from_channel_names(&names).unwrap(), l);
        let mut bad = names.clone();
        bad[3] = "eyes.right_q".into();
        assert!(Layout::from_channel_names(&bad).is_err());
        assert!(Layout::from_channel_names(&["ears.x"]).is_err());
    }
}
