//! IMU samples.
//!
//! Published by `imu-ingest` (from a dataset or a driver) and by `sim`, on
//! [`crate::topics::imu`]. Subscribed by the estimator and the logger.

use serde::{Deserialize, Serialize};

/// One IMU reading, in the IMU (body) frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ImuSample {
    /// Sensor-clock time of the reading, ns.
    pub stamp_ns: i64,
    /// Angular velocity of the body relative to the world, in body
    /// coordinates, rad/s (EuRoC `w_RS_S`).
    pub gyro_rad_s: [f64; 3],
    /// Specific force (acceleration minus gravity) in body coordinates,
    /// m/s²: about +9.81 along the up axis at rest (EuRoC `a_RS_S`).
    pub accel_m_s2: [f64; 3],
}

impl crate::Message for ImuSample {
    const KIND: crate::MessageKind = crate::MessageKind::Imu;
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
}
