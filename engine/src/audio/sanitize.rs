//! Live samples can be anything a driver or host hands over. The engine must keep running, so bad
//! samples are repaired and counted here, on the real-time thread, without allocating.

/// What [`sanitize`] repaired.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct SanitizeStats {
    /// NaN or infinite samples, replaced by 0.
    pub non_finite: u64,
    /// Subnormal samples, flushed to 0 (they cost 100× on some CPUs and carry no sound).
    pub subnormal: u64,
    /// Samples beyond ±1, clamped to ±1 (clipping upstream; the models were trained on [-1, 1]).
    pub clipped: u64,
}

impl SanitizeStats {
    /// Adds `other`'s counts to these.
    pub fn add(&mut self, other: SanitizeStats) {
        self.non_finite += other.non_finite;
        self.subnormal += other.subnormal;
        self.clipped += other.clipped;
    }
}

/// Repairs `samples` in place and returns what was repaired.
pub fn sanitize(samples: &mut [f32]) -> SanitizeStats {
    let mut st = SanitizeStats::default();
    for s in samples {
        if !s.is_finite() {
            *s = 0.0;
            st.non_finite += 1;
        } else if s.is_subnormal() {
            *s = 0.0;
            st.subnormal += 1;
        } else if s.abs() > 1.0 {
            *s = s.clamp(-1.0, 1.0);
            st.clipped += 1;
        }
    }
    st
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn repairs_and_counts() {
        let mut x = [
            0.5,
            f32::NAN,
            f32::INFINITY,
            -f32::INFINITY,
            1e-40,
            1.5,
            -2.0,
            -0.25,
        ];
        let st = sanitize(&mut x);
        assert_eq!(x, [0.5, 0.0, 0.0, 0.0, 0.0, 1.0, -1.0, -0.25]);
        assert_eq!(
            st,
            SanitizeStats {
                non_finite: 3,
                subnormal: 1,
                clipped: 2
            }
        );
    }
}
