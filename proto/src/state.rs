//! The estimator's output.
//!
//! Published by the estimator on [`crate::topics::state`] at IMU rate (or a
//! configured decimation of it). Subscribed by the validator, the logger and
//! any consumer on the vehicle or the base station.

use crate::geometry::Pose;
use serde::{Deserialize, Serialize};

/// Status bits of a [`StateEstimate`]. A set bit is a warning: a consumer
/// that sees none may trust the estimate within its covariance.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct StatusFlags(pub u32);

impl StatusFlags {
    /// The filter has not started yet (waiting for its first IMU samples or
    /// for the camera-IMU rotation to be found).
    pub const INITIALIZING: StatusFlags = StatusFlags(1 << 0);
    /// No camera update for a while: the estimate is inertial only and
    /// drifting.
    pub const VISION_LOST: StatusFlags = StatusFlags(1 << 1);
    /// The camera-to-IMU rotation is not yet observable (σ above threshold).
    pub const CALIB_ROTATION_UNCONVERGED: StatusFlags = StatusFlags(1 << 2);
    /// The camera-to-IMU translation is not yet observable.
    pub const CALIB_TRANSLATION_UNCONVERGED: StatusFlags = StatusFlags(1 << 3);
    /// The gravity direction is not yet observable.
    pub const GRAVITY_UNCONVERGED: StatusFlags = StatusFlags(1 << 4);
    /// The gyroscope bias is not yet observable.
    pub const GYRO_BIAS_UNCONVERGED: StatusFlags = StatusFlags(1 << 5);
    /// The accelerometer bias is not yet observable.
    pub const ACCEL_BIAS_UNCONVERGED: StatusFlags = StatusFlags(1 << 6);
    /// Vision is disabled by configuration (inertial-only run).
    pub const INERTIAL_ONLY: StatusFlags = StatusFlags(1 << 7);
    /// Fewer than three reference features hold the gauge; the estimate may
    /// drift in the unobservable directions until new ones are chosen.
    pub const GAUGE_FREE: StatusFlags = StatusFlags(1 << 8);
    /// Carried forward by the IMU past the filter's last update: a state
    /// of the low-latency stream ([`crate::topics::state_fast`]).
    pub const PREDICTED: StatusFlags = StatusFlags(1 << 9);
    /// Too little acceleration lately for the accelerometer to fix the
    /// metric scale of what the camera sees (constant velocity, pure
    /// rotation, standing still): position, velocity and depths may be off
    /// by a common factor however small their σ. Not from a σ, because an
    /// EKF's σ along the scale direction is not to be trusted there.
    pub const SCALE_UNOBSERVED: StatusFlags = StatusFlags(1 << 10);
    /// The IMU stream stopped for longer than the filter's bound (a lost
    /// link, a stalled driver): the motion part started over, the tilt
    /// found again from gravity, the pose carried across the gap with its
    /// uncertainty widened by what the vehicle may have done in it. Set
    /// until the camera has brought the velocity's σ back to within twice
    /// what it was before the gap (for good without vision).
    pub const MOTION_RESTARTED: StatusFlags = StatusFlags(1 << 11);
    /// Most of a frame's established points were far from where the
    /// IMU's prediction put them: the readings were not believed, the
    /// pose's uncertainty was widened for the map to pull it back (and
    /// the biases' as well when it persisted). Set until a frame agrees.
    pub const IMU_CONTRADICTED: StatusFlags = StatusFlags(1 << 12);

    /// Every flag with its name, for printing.
    pub const NAMES: [(StatusFlags, &'static str); 13] = [
        (StatusFlags::INITIALIZING, "initializing"),
        (StatusFlags::VISION_LOST, "vision_lost"),
        (
            StatusFlags::CALIB_ROTATION_UNCONVERGED,
            "calib_rotation_unconverged",
        ),
        (
            StatusFlags::CALIB_TRANSLATION_UNCONVERGED,
            "calib_translation_unconverged",
        ),
        (StatusFlags::GRAVITY_UNCONVERGED, "gravity_unconverged"),
        (StatusFlags::GYRO_BIAS_UNCONVERGED, "gyro_bias_unconverged"),
        (
            StatusFlags::ACCEL_BIAS_UNCONVERGED,
            "accel_bias_unconverged",
        ),
        (StatusFlags::INERTIAL_ONLY, "inertial_only"),
        (StatusFlags::GAUGE_FREE, "gauge_free"),
        (StatusFlags::PREDICTED, "predicted"),
        (StatusFlags::SCALE_UNOBSERVED, "scale_unobserved"),
        (StatusFlags::MOTION_RESTARTED, "motion_restarted"),
        (StatusFlags::IMU_CONTRADICTED, "imu_contradicted"),
    ];

    /// No flag set.
    pub const fn empty() -> StatusFlags {
        StatusFlags(0)
    }

    /// Whether every bit of `other` is set.
    pub const fn contains(self, other: StatusFlags) -> bool {
        self.0 & other.0 == other.0
    }

    /// Sets or clears the bits of `other`.
    pub fn set(&mut self, other: StatusFlags, on: bool) {
        if on {
            self.0 |= other.0
        } else {
            self.0 &= !other.0
        }
    }

    /// The names of the set flags.
    pub fn names(self) -> Vec<&'static str> {
        StatusFlags::NAMES
            .iter()
            .filter(|(f, _)| self.contains(*f))
            .map(|(_, n)| *n)
            .collect()
    }
}

impl std::ops::BitOr for StatusFlags {
    type Output = StatusFlags;
    fn bitor(self, rhs: StatusFlags) -> StatusFlags {
        StatusFlags(self.0 | rhs.0)
    }
}

/// A camera's estimated mounting.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraExtrinsics {
    /// Camera index.
    pub camera: u8,
    /// Camera-to-IMU transform (EuRoC's `T_BS`): maps camera coordinates to
    /// body coordinates.
    pub body_from_camera: Pose,
}

/// A symmetric covariance matrix, row-major.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Covariance {
    /// Side of the matrix.
    pub dim: u32,
    /// `dim × dim` values, row-major.
    pub data: Vec<f64>,
}

impl Covariance {
    /// Element `(r, c)`, or `None` outside the matrix.
    pub fn get(&self, r: usize, c: usize) -> Option<f64> {
        let d = self.dim as usize;
        (r < d && c < d).then(|| self.data.get(r * d + c).copied())?
    }

    /// The `dim × dim` block starting at row and column `start`,
    /// row-major; `None` if it does not fit (or `data` does not match
    /// `dim`).
    pub fn block(&self, start: usize, dim: usize) -> Option<Vec<f64>> {
        let n = self.dim as usize;
        if self.data.len() != n * n || start + dim > n {
            return None;
        }
        let mut out = Vec::with_capacity(dim * dim);
        for r in start..start + dim {
            out.extend_from_slice(&self.data[r * n + start..r * n + start + dim]);
        }
        Some(out)
    }

    /// 1σ of element `i`, the square root of its variance (a negative
    /// rounding residue counts as zero); NaN outside the matrix.
    pub fn sigma(&self, i: usize) -> f64 {
        self.get(i, i).map_or(f64::NAN, |v| v.max(0.0).sqrt())
    }

    /// 1σ of the three elements from `start` (see [`Covariance::sigma`]).
    pub fn sigma3(&self, start: usize) -> [f64; 3] {
        [0, 1, 2].map(|d| self.sigma(start + d))
    }
}

/// Index of the first row of each block in [`StateEstimate::covariance`].
/// Rotation errors are right perturbations in the rotated frame's own
/// coordinates: `R = R̂ · Exp(δθ)`.
pub mod cov_index {
    /// Body rotation `δθ` (rad), body frame.
    pub const ROTATION: usize = 0;
    /// Body position (m), world frame.
    pub const POSITION: usize = 3;
    /// Velocity (m/s), world frame.
    pub const VELOCITY: usize = 6;
    /// Angular velocity (rad/s), body frame.
    pub const ANGULAR_VELOCITY: usize = 9;
    /// Gravity (m/s²), world frame.
    pub const GRAVITY: usize = 12;
    /// Gyroscope bias (rad/s).
    pub const GYRO_BIAS: usize = 15;
    /// Accelerometer bias (m/s²).
    pub const ACCEL_BIAS: usize = 18;
    /// First row of camera 0's block: its rotation `δθ` (camera frame),
    /// then its translation (body frame). Camera `k` starts at
    /// `CAMERAS + 6 k`.
    pub const CAMERAS: usize = 21;
}

/// The estimator's state at one instant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StateEstimate {
    /// Sensor-clock time, ns.
    pub stamp_ns: i64,
    /// Pose of the IMU in the world (the IMU frame at start).
    pub world_from_body: Pose,
    /// Velocity of the IMU, world frame, m/s.
    pub velocity_world_m_s: [f64; 3],
    /// Angular velocity, body frame, rad/s.
    pub angular_velocity_body_rad_s: [f64; 3],
    /// Linear acceleration, world frame, m/s².
    pub acceleration_world_m_s2: [f64; 3],
    /// Gravity, world frame, m/s² (points down).
    pub gravity_world_m_s2: [f64; 3],
    /// Gyroscope bias, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// Accelerometer bias, m/s².
    pub accel_bias_m_s2: [f64; 3],
    /// The estimated mounting of each camera.
    pub cameras: Vec<CameraExtrinsics>,
    /// The camera-IMU time offset, s: an image stamped `t` was taken at
    /// IMU time `t + time_offset_s` (one for the rig).
    pub time_offset_s: f64,
    /// 1σ of the time offset, s.
    pub time_offset_sigma_s: f64,
    /// Joint covariance of the blocks above, in the order of [`cov_index`].
    pub covariance: Covariance,
    /// Points in the filter's state.
    pub num_points: u32,
    /// Warnings.
    pub flags: StatusFlags,
}

impl crate::Message for StateEstimate {
    const KIND: crate::MessageKind = crate::MessageKind::State;
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
}
