//! Ground truth.
//!
//! Published by `sim` (and by `imu-ingest` when a dataset has ground truth)
//! on [`crate::topics::groundtruth`]. Subscribed by the validator and the
//! logger.

use crate::geometry::Pose;
use serde::{Deserialize, Serialize};

/// The true state of the body at one instant, in the ground truth's own
/// world frame (the simulator's, or the motion-capture system's). The
/// validator relates it to the estimator's world (the IMU frame at start).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct GroundTruth {
    /// Sensor-clock time, ns.
    pub stamp_ns: i64,
    /// Pose of the IMU in the ground-truth world.
    pub world_from_body: Pose,
    /// Velocity, ground-truth world frame, m/s.
    pub velocity_world_m_s: [f64; 3],
    /// Angular velocity, body frame, rad/s.
    pub angular_velocity_body_rad_s: [f64; 3],
    /// Gyroscope bias, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// Accelerometer bias, m/s².
    pub accel_bias_m_s2: [f64; 3],
    /// Gravity in the ground-truth world, m/s².
    pub gravity_world_m_s2: [f64; 3],
}

impl crate::Message for GroundTruth {
    const KIND: crate::MessageKind = crate::MessageKind::GroundTruth;
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
}
