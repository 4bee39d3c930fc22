//! IMU samples, and the IMU's noise model.
//!
//! Samples are published by `imu-ingest` (from a dataset or a driver) and by `sim`, on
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

/// The IMU noise model, in the EuRoC/Kalibr convention: continuous-time
/// densities. A sample at rate `f` has white noise of σ = density · √f; the
/// bias moves by σ = random_walk · √(1/f) between samples. Not on the bus:
/// a description of the sensor, shared by the files that carry it and the
/// filter that uses it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImuNoise {
    /// Gyroscope white noise, rad/s/√Hz.
    pub gyro_noise_density: f64,
    /// Gyroscope bias random walk, rad/s²/√Hz.
    pub gyro_random_walk: f64,
    /// Accelerometer white noise, m/s²/√Hz.
    pub accel_noise_density: f64,
    /// Accelerometer bias random walk, m/s³/√Hz.
    pub accel_random_walk: f64,
    /// Sample rate, Hz.
    pub rate_hz: f64,
}

impl ImuNoise {
    /// The ADIS16448 of the EuRoC MAV (its `imu0/sensor.yaml`).
    pub const EUROC: ImuNoise = ImuNoise {
        gyro_noise_density: 1.6968e-04,
        gyro_random_walk: 1.9393e-05,
        accel_noise_density: 2.0e-3,
        accel_random_walk: 3.0e-3,
        rate_hz: 200.0,
    };

    /// σ of one sample's gyro white noise, rad/s.
    pub fn gyro_sigma(&self) -> f64 {
        self.gyro_noise_density * self.rate_hz.sqrt()
    }

    /// σ of one sample's accelerometer white noise, m/s².
    pub fn accel_sigma(&self) -> f64 {
        self.accel_noise_density * self.rate_hz.sqrt()
    }
}

impl Default for ImuNoise {
    /// [`ImuNoise::EUROC`].
    fn default() -> Self {
        ImuNoise::EUROC
    }
}
