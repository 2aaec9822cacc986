//! Motion frames: one instant of animation, stored flat (one `Vec<f32>` laid out by a shared
//! [`Layout`]) so frames are cheap to copy and to hand between threads.

use std::sync::Arc;

use crate::error::{Error, Result};
use crate::layout::{Group, GroupKind, Layout};

/// One frame of motion: its index on the 30 fps model clock, its stream time in seconds, and one
/// value per channel of its layout.
///
/// Invariant: `values.len() == layout.len()` (checked by every constructor).
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    index: u64,
    time: f64,
    layout: Arc<Layout>,
    values: Vec<f32>,
}

impl Frame {
    /// A frame with the given values. Errors if the value count does not match the layout or
    /// the time is not finite.
    pub fn new(layout: Arc<Layout>, index: u64, time: f64, values: Vec<f32>) -> Result<Frame> {
        if values.len() != layout.len() {
            return Err(Error::Frame(format!(
                "frame {index} has {} values but its layout needs {}",
                values.len(),
                layout.len()
            )));
        }
        if !time.is_finite() {
            return Err(Error::Frame(format!("frame {index} has time {time}")));
        }
        Ok(Frame {
            index,
            time,
            layout,
            values,
        })
    }

    /// A frame of zeros (neutral pose, no blendshapes) at `time`.
    pub fn zeros(layout: Arc<Layout>, index: u64, time: f64) -> Result<Frame> {
        let n = layout.len();
        Frame::new(layout, index, time, vec![0.0; n])
    }

    /// Frame index on the 30 fps model clock.
    pub fn index(&self) -> u64 {
        self.index
    }

    /// Stream time in seconds.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Set the frame index and stream time (e.g. when re-timing a recording).
    pub fn set_position(&mut self, index: u64, time: f64) -> Result<()> {
        if !time.is_finite() {
            return Err(Error::Frame(format!("frame {index} has time {time}")));
        }
        self.index = index;
        self.time = time;
        Ok(())
    }

    /// The frame's layout.
    pub fn layout(&self) -> &Arc<Layout> {
        &self.layout
    }

    /// All values, in layout order.
    pub fn values(&self) -> &[f32] {
        &self.values
    }

    /// All values, mutable (the count cannot change).
    pub fn values_mut(&mut self) -> &mut [f32] {
        &mut self.values
    }

    /// Take the value vector out (e.g. to reuse its allocation).
    pub fn into_values(self) -> Vec<f32> {
        self.values
    }

    /// Values of the group of `kind`, if the layout has it.
    pub fn group(&self, kind: GroupKind) -> Option<&[f32]> {
        let r = self.layout.range(kind)?;
        Some(&self.values[r])
    }

    /// Mutable values of the group of `kind`, if the layout has it.
    pub fn group_mut(&mut self, kind: GroupKind) -> Option<&mut [f32]> {
        let r = self.layout.range(kind)?;
        Some(&mut self.values[r])
    }

    /// Clamps the ARKit weights (if the layout has them) to [0, 1], the range every ARKit
    /// receiver assumes (a regression model's weights stray slightly below 0).
    pub fn clamp_arkit(&mut self) {
        if let Some(g) = self.group_mut(GroupKind::Arkit) {
            g.iter_mut().for_each(|v| *v = v.clamp(0.0, 1.0));
        }
    }

    /// Scales the head's rotations (the `global` and `neck` groups, axis-angle vectors, so the
    /// angle scales and the axis stays) by `gain`: 0 holds the head at rest, 1 leaves it.
    pub fn scale_head(&mut self, gain: f32) {
        if gain == 1.0 {
            return;
        }
        for kind in [GroupKind::Global, GroupKind::Neck] {
            if let Some(g) = self.group_mut(kind) {
                g.iter_mut().for_each(|v| *v *= gain);
            }
        }
    }

    /// Values of the group named `name` (`"jaw"`, `"arkit"`, ...), if the layout has it.
    pub fn group_by_name(&self, name: &str) -> Option<&[f32]> {
        self.group(GroupKind::from_name(name)?)
    }

    /// Copy `values` into the group of `kind`. Errors if the layout lacks the group or the
    /// count differs.
    pub fn set_group(&mut self, kind: GroupKind, values: &[f32]) -> Result<()> {
        let index = self.index;
        let dst = self.group_mut(kind).ok_or_else(|| {
            Error::Frame(format!(
                "frame {index}: layout has no `{}` group",
                kind.name()
            ))
        })?;
        if dst.len() != values.len() {
            return Err(Error::Frame(format!(
                "frame {index}: group `{}` needs {} values, got {}",
                kind.name(),
                dst.len(),
                values.len()
            )));
        }
        dst.copy_from_slice(values);
        Ok(())
    }

    /// Iterate over `(group, values)` in layout order.
    pub fn groups(&self) -> impl Iterator<Item = (Group, &[f32])> + '_ {
        self.layout
            .groups()
            .iter()
            .zip(self.layout.offsets())
            .map(move |(g, &o)| (*g, &self.values[o..o + g.len()]))
    }

    /// This frame re-expressed in `layout`: groups both layouts have are copied, groups only
    /// `layout` has are zero (neutral). Errors if a shared group has a different size
    /// (e.g. 50 vs 100 expression coefficients).
    pub fn project(&self, layout: Arc<Layout>) -> Result<Frame> {
        let mut out = Frame::zeros(layout.clone(), self.index, self.time)?;
        for g in layout.groups() {
            if let Some(src) = self.group(g.kind()) {
                out.set_group(g.kind(), src)?;
            }
        }
        Ok(out)
    }

    /// Check every value is finite and ARKit weights are within `[0, 1]`; the error names the
    /// first channel that is not. Encoders call the finite part; the range is advisory.
    pub fn check_ranges(&self) -> Result<()> {
        self.check_finite()?;
        if let Some(w) = self.group(GroupKind::Arkit) {
            if let Some(i) = w.iter().position(|v| !(0.0..=1.0).contains(v)) {
                return Err(Error::Frame(format!(
                    "frame {}: `{}` is {}, outside [0, 1]",
                    self.index,
                    Group::Arkit.channel_name(i),
                    w[i]
                )));
            }
        }
        Ok(())
    }

    /// Check every value is finite; the error names the first channel that is not.
    pub fn check_finite(&self) -> Result<()> {
        if let Some(i) = self.values.iter().position(|v| !v.is_finite()) {
            let name = self.channel_name(i);
            return Err(Error::Frame(format!(
                "frame {}: `{name}` is {}",
                self.index, self.values[i]
            )));
        }
        Ok(())
    }

    /// Name of flat value `i` (see [`Group::channel_name`]).
    pub fn channel_name(&self, i: usize) -> String {
        for (g, &o) in self.layout.groups().iter().zip(self.layout.offsets()) {
            if i >= o && i < o + g.len() {
                return g.channel_name(i - o);
            }
        }
        format!("value {i}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::clock::frame_time;

    fn layout() -> Arc<Layout> {
        Arc::new(Layout::new(vec![Group::Arkit, Group::Jaw, Group::Neck]).unwrap())
    }

    #[test]
    fn value_count_must_match() {
        let err = Frame::new(layout(), 3, 0.1, vec![0.0; 57]).unwrap_err();
        assert!(err.to_string().contains("57 values"), "{err}");
        assert!(Frame::new(layout(), 3, f64::NAN, vec![0.0; 58]).is_err());
        assert!(Frame::new(layout(), 3, 0.1, vec![0.0; 58]).is_ok());
    }

    #[test]
    fn group_access() {
        let mut f = Frame::zeros(layout(), 7, frame_time(7)).unwrap();
        f.set_group(GroupKind::Jaw, &[0.1, 0.2, 0.3]).unwrap();
        assert_eq!(f.group(GroupKind::Jaw), Some(&[0.1, 0.2, 0.3][..]));
        assert_eq!(f.group_by_name("jaw"), Some(&[0.1, 0.2, 0.3][..]));
        assert_eq!(f.values()[52..55], [0.1, 0.2, 0.3]);
        assert!(f.group(GroupKind::Eyes).is_none());
        assert!(f.set_group(GroupKind::Eyes, &[0.0; 6]).is_err());
        assert!(f.set_group(GroupKind::Jaw, &[0.0; 2]).is_err());
        assert_eq!(f.channel_name(53), "jaw.y");
    }

    #[test]
    fn projection_copies_shared_groups_and_zero_fills() {
        let mut f = Frame::zeros(layout(), 1, 0.0).unwrap();
        f.set_group(GroupKind::Neck, &[1.0, 2.0, 3.0]).unwrap();
        let target = Arc::new(Layout::new(vec![Group::Global, Group::Neck]).unwrap());
        let p = f.project(target).unwrap();
        assert_eq!(p.values(), &[0.0, 0.0, 0.0, 1.0, 2.0, 3.0]);
    }

    #[test]
    fn range_checks_name_the_channel() {
        let mut f = Frame::zeros(layout(), 1, 0.0).unwrap();
        f.values_mut()[17] = 1.5;
        let e = f.check_ranges().unwrap_err().to_string();
        assert!(e.contains("arkit.jawOpen"), "{e}");
        f.values_mut()[17] = 0.5;
        f.values_mut()[56] = f32::INFINITY;
        let e = f.check_finite().unwrap_err().to_string();
        assert!(e.contains("neck.y"), "{e}");
    }
}
