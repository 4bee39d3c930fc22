//! The estimator's calibration: camera mountings and gravity.
//!
//! Published by the estimator on [`crate::topics::calibration`] at about
//! 1 Hz. Subscribed by the validator, the logger, and any tool that wants a
//! calibration to save (`isfm run` writes the same content to
//! `calibration.yaml`).

use crate::{camera::CameraIntrinsics, geometry::Pose, state::StatusFlags};
use serde::{Deserialize, Serialize};

/// One camera's calibration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CameraCalibration {
    /// Camera index.
    pub camera: u8,
    /// Intrinsics, when the estimator knows them (they are not estimated).
    pub intrinsics: Option<CameraIntrinsics>,
    /// Estimated camera-to-IMU transform (EuRoC `T_BS`).
    pub body_from_camera: Pose,
    /// 1-σ of the rotation error (camera frame, rad), per axis.
    pub rotation_sigma_rad: [f64; 3],
    /// 1-σ of the translation error (body frame, m), per axis.
    pub translation_sigma_m: [f64; 3],
}

/// The calibration the estimator holds at one instant.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CalibrationEstimate {
    /// Sensor-clock time, ns.
    pub stamp_ns: i64,
    /// Every camera.
    pub cameras: Vec<CameraCalibration>,
    /// Gravity in the world frame, m/s².
    pub gravity_world_m_s2: [f64; 3],
    /// 1-σ of gravity, per axis, m/s².
    pub gravity_sigma_m_s2: [f64; 3],
    /// The convergence flags of the state at the same instant.
    pub flags: StatusFlags,
}

impl crate::Message for CalibrationEstimate {
    const KIND: crate::MessageKind = crate::MessageKind::Calibration;
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
}
