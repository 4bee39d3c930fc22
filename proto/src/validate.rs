//! Semantic checks of decoded messages: the codec guarantees a value is
//! well-formed, these say whether it is plausible enough to use.

use crate::{FeatureFrame, GroundTruth, ImuSample, MapPoints};

/// Why a well-formed message is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum Invalid {
    /// A NaN or infinity.
    #[error("non-finite value in {field}")]
    NonFinite {
        /// Which field.
        field: &'static str,
    },
    /// A value outside what any sensor of the kind produces.
    #[error("{field} = {value} is implausible (limit {limit})")]
    Implausible {
        /// Which field.
        field: &'static str,
        /// The value found.
        value: f64,
        /// The limit it exceeds.
        limit: f64,
    },
    /// A track id appears twice in one frame.
    #[error("track {0} appears twice in one frame")]
    DuplicateTrack(u64),
    /// A negative time stamp.
    #[error("negative time stamp {0}")]
    NegativeStamp(i64),
}

impl Invalid {
    /// A short, stable label for health counters.
    pub fn cause(&self) -> &'static str {
        match self {
            Invalid::NonFinite { .. } => "non_finite",
            Invalid::Implausible { .. } => "implausible",
            Invalid::DuplicateTrack(_) => "duplicate_track",
            Invalid::NegativeStamp(_) => "negative_stamp",
        }
    }
}

/// A message that can check its own plausibility.
pub trait Validate {
    /// `Ok` when the message can be used.
    fn validate(&self) -> Result<(), Invalid>;
}

/// Gyroscopes of the kind isfm targets saturate well below this (rad/s).
pub const MAX_GYRO_RAD_S: f64 = 35.0;
/// Accelerometers of the kind isfm targets saturate well below this (m/s²).
pub const MAX_ACCEL_M_S2: f64 = 160.0;

fn finite(field: &'static str, v: &[f64]) -> Result<(), Invalid> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(Invalid::NonFinite { field })
    }
}

fn bounded(field: &'static str, v: &[f64; 3], limit: f64) -> Result<(), Invalid> {
    let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    if n > limit {
        Err(Invalid::Implausible {
            field,
            value: n,
            limit,
        })
    } else {
        Ok(())
    }
}

impl Validate for ImuSample {
    fn validate(&self) -> Result<(), Invalid> {
        if self.stamp_ns < 0 {
            return Err(Invalid::NegativeStamp(self.stamp_ns));
        }
        finite("gyro_rad_s", &self.gyro_rad_s)?;
        finite("accel_m_s2", &self.accel_m_s2)?;
        bounded("gyro_rad_s", &self.gyro_rad_s, MAX_GYRO_RAD_S)?;
        bounded("accel_m_s2", &self.accel_m_s2, MAX_ACCEL_M_S2)
    }
}

impl Validate for FeatureFrame {
    fn validate(&self) -> Result<(), Invalid> {
        if self.stamp_ns < 0 {
            return Err(Invalid::NegativeStamp(self.stamp_ns));
        }
        let mut ids: Vec<u64> = Vec::with_capacity(self.features.len());
        for f in &self.features {
            finite("pixel", &f.pixel)?;
            finite("normalized", &f.normalized)?;
            ids.push(f.track_id);
        }
        ids.sort_unstable();
        if let Some(w) = ids.windows(2).find(|w| w[0] == w[1]) {
            return Err(Invalid::DuplicateTrack(w[0]));
        }
        Ok(())
    }
}

impl Validate for GroundTruth {
    fn validate(&self) -> Result<(), Invalid> {
        if !self.world_from_body.is_finite()
            || self.world_from_body.rotation.to_nalgebra().is_none()
        {
            return Err(Invalid::NonFinite {
                field: "world_from_body",
            });
        }
        finite("velocity_world_m_s", &self.velocity_world_m_s)
    }
}

impl Validate for MapPoints {
    fn validate(&self) -> Result<(), Invalid> {
        if self.stamp_ns < 0 {
            return Err(Invalid::NegativeStamp(self.stamp_ns));
        }
        for p in &self.points {
            finite("position_world_m", &p.position_world_m)?;
            finite("log_depth_sigma", &[p.log_depth_sigma])?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Feature;

    #[test]
    fn imu_checks_catch_nan_and_saturation() {
        let ok = ImuSample {
            stamp_ns: 1,
            gyro_rad_s: [0.1, 0.0, 0.0],
            accel_m_s2: [0.0, 0.0, 9.81],
        };
        assert!(ok.validate().is_ok());
        let nan = ImuSample {
            gyro_rad_s: [f64::NAN, 0.0, 0.0],
            ..ok
        };
        assert_eq!(nan.validate().unwrap_err().cause(), "non_finite");
        let big = ImuSample {
            accel_m_s2: [0.0, 0.0, 1e4],
            ..ok
        };
        assert_eq!(big.validate().unwrap_err().cause(), "implausible");
    }

    #[test]
    fn a_point_that_is_not_finite_is_refused() {
        let p = crate::MapPoint {
            camera: 0,
            track_id: 3,
            position_world_m: [1.0, 2.0, 3.0],
            log_depth_sigma: 0.1,
        };
        let mut m = MapPoints {
            stamp_ns: 5,
            points: vec![p],
        };
        assert!(m.validate().is_ok());
        m.points[0].position_world_m[1] = f64::NAN;
        assert_eq!(m.validate().unwrap_err().cause(), "non_finite");
        m.points[0].position_world_m[1] = 2.0;
        m.points[0].log_depth_sigma = f64::INFINITY;
        assert_eq!(m.validate().unwrap_err().cause(), "non_finite");
    }

    #[test]
    fn duplicate_tracks_are_refused() {
        let f = Feature {
            track_id: 7,
            pixel: [1.0, 2.0],
            normalized: [0.0, 0.0],
        };
        let frame = FeatureFrame {
            stamp_ns: 0,
            camera: 0,
            features: vec![f, f],
        };
        assert_eq!(frame.validate().unwrap_err(), Invalid::DuplicateTrack(7));
    }
}
