//! NTP time tags (seconds since 1900-01-01 UTC plus a 32-bit binary fraction), as OSC bundles
//! carry them. facecast puts the wall-clock time at which a frame's audio was played or
//! captured into the tag; the caller supplies it.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crate::error::{Error, Result};

const TWO_POW_32: f64 = 4_294_967_296.0;

/// An NTP timestamp (era 0: 1900-01-01 to 2036-02-07).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct NtpTime {
    /// Whole seconds since 1900-01-01 00:00:00 UTC.
    pub seconds: u32,
    /// Fraction of a second in units of 2^-32 s.
    pub fraction: u32,
}

impl NtpTime {
    /// The special OSC time tag meaning "immediately" (63 zero bits then a one).
    pub const IMMEDIATELY: NtpTime = NtpTime {
        seconds: 0,
        fraction: 1,
    };

    /// Seconds from the NTP epoch (1900) to the Unix epoch (1970), RFC 5905.
    pub const UNIX_OFFSET_SECS: u64 = 2_208_988_800;

    /// The current wall-clock time.
    pub fn now() -> Result<NtpTime> {
        NtpTime::from_system_time(SystemTime::now())
    }

    /// Convert a `SystemTime` (exact to within 2^-32 s). Errors outside NTP era 0 (before 1900
    /// or after 2036-02-07).
    pub fn from_system_time(t: SystemTime) -> Result<NtpTime> {
        let unix_ns: i128 = match t.duration_since(UNIX_EPOCH) {
            Ok(d) => d.as_nanos() as i128,
            Err(e) => -(e.duration().as_nanos() as i128),
        };
        let ns = unix_ns + Self::UNIX_OFFSET_SECS as i128 * 1_000_000_000;
        // Units of 2^-32 s, rounded to nearest.
        let units = (ns * (1i128 << 32) + 500_000_000) / 1_000_000_000;
        if !(0..(1i128 << 64)).contains(&units) {
            return Err(Error::Config(
                "time is outside the NTP era 0 range (1900 to 2036)".into(),
            ));
        }
        Ok(NtpTime {
            seconds: (units >> 32) as u32,
            fraction: (units & 0xffff_ffff) as u32,
        })
    }

    /// Convert back to a `SystemTime` (to the nearest nanosecond).
    pub fn to_system_time(self) -> SystemTime {
        let units = ((self.seconds as i128) << 32) | self.fraction as i128;
        let ns = (units * 1_000_000_000 + (1i128 << 31)) >> 32;
        let unix_ns = ns - Self::UNIX_OFFSET_SECS as i128 * 1_000_000_000;
        let d = |n: i128| Duration::new((n / 1_000_000_000) as u64, (n % 1_000_000_000) as u32);
        if unix_ns >= 0 {
            UNIX_EPOCH + d(unix_ns)
        } else {
            UNIX_EPOCH - d(-unix_ns)
        }
    }

    /// From seconds since the NTP epoch (1900). Errors if negative, not finite, or past era 0.
    pub fn from_secs_f64(secs: f64) -> Result<NtpTime> {
        if !(0.0..TWO_POW_32).contains(&secs) {
            return Err(Error::Config(format!(
                "{secs} s since 1900 is outside the NTP era 0 range"
            )));
        }
        let mut seconds = secs.floor();
        let mut fraction = ((secs - seconds) * TWO_POW_32).round();
        if fraction >= TWO_POW_32 {
            // Rounding reached the next second.
            seconds += 1.0;
            fraction = 0.0;
            if seconds >= TWO_POW_32 {
                return Err(Error::Config(format!(
                    "{secs} s since 1900 is outside the NTP era 0 range"
                )));
            }
        }
        Ok(NtpTime {
            seconds: seconds as u32,
            fraction: fraction as u32,
        })
    }

    /// Seconds since the NTP epoch (1900) as f64 (about 0.5 µs resolution today).
    pub fn as_secs_f64(self) -> f64 {
        self.seconds as f64 + self.fraction as f64 / TWO_POW_32
    }

    /// From Unix seconds (since 1970) as f64.
    pub fn from_unix_secs_f64(unix: f64) -> Result<NtpTime> {
        NtpTime::from_secs_f64(unix + Self::UNIX_OFFSET_SECS as f64)
    }

    /// Unix seconds (since 1970) as f64.
    pub fn as_unix_secs_f64(self) -> f64 {
        self.as_secs_f64() - Self::UNIX_OFFSET_SECS as f64
    }

    /// This time plus `secs` (may be negative), e.g. a stream's start time plus a frame's
    /// stream time. Computed in integer units of 2^-32 s so adding small steps does not drift.
    pub fn add_secs_f64(self, secs: f64) -> Result<NtpTime> {
        let units = (secs * TWO_POW_32).round();
        let base = ((self.seconds as i128) << 32) | self.fraction as i128;
        if !units.is_finite() || units.abs() >= 2f64.powi(70) {
            return Err(Error::Config(format!("cannot add {secs} s to a time tag")));
        }
        let total = base + units as i128;
        if !(0..(1i128 << 64)).contains(&total) {
            return Err(Error::Config(format!(
                "adding {secs} s leaves the NTP era 0 range"
            )));
        }
        Ok(NtpTime {
            seconds: (total >> 32) as u32,
            fraction: (total & 0xffff_ffff) as u32,
        })
    }
}

impl From<NtpTime> for rosc::OscTime {
    fn from(t: NtpTime) -> rosc::OscTime {
        rosc::OscTime {
            seconds: t.seconds,
            fractional: t.fraction,
        }
    }
}

impl From<rosc::OscTime> for NtpTime {
    fn from(t: rosc::OscTime) -> NtpTime {
        NtpTime {
            seconds: t.seconds,
            fraction: t.fractional,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unix_epoch_and_back() {
        let t = NtpTime::from_system_time(UNIX_EPOCH).unwrap();
        assert_eq!(
            t,
            NtpTime {
                seconds: 2_208_988_800,
                fraction: 0
            }
        );
        assert_eq!(t.to_system_time(), UNIX_EPOCH);
        let half = NtpTime::from_unix_secs_f64(0.5).unwrap();
        assert_eq!(half.fraction, 1 << 31);
        assert_eq!(half.as_unix_secs_f64(), 0.5);
    }

    #[test]
    fn system_time_round_trip_within_a_nanosecond() {
        let now = UNIX_EPOCH + Duration::new(1_765_000_000, 123_456_789);
        let back = NtpTime::from_system_time(now).unwrap().to_system_time();
        let d = match back.duration_since(now) {
            Ok(d) => d,
            Err(e) => e.duration(),
        };
        assert!(d <= Duration::from_nanos(1), "{d:?}");
    }

    #[test]
    fn adding_frames_does_not_drift() {
        let start = NtpTime::from_unix_secs_f64(1_765_000_000.0).unwrap();
        let t = start.add_secs_f64(9000.0 / 30.0).unwrap();
        assert_eq!(t.seconds - start.seconds, 300);
        assert_eq!(t.fraction, start.fraction);
        assert_eq!(t.add_secs_f64(-300.0).unwrap(), start);
        assert!(NtpTime::from_secs_f64(-1.0).is_err());
        assert!(NtpTime::from_secs_f64(f64::NAN).is_err());
        assert!(NtpTime::from_secs_f64(5e9).is_err());
        assert!(NtpTime::IMMEDIATELY.add_secs_f64(-1.0).is_err());
    }
}
