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
    /// The camera-IMU time offset, s: an image stamped `t` was taken at
    /// IMU time `t + time_offset_s`.
    pub time_offset_s: f64,
    /// 1σ of the time offset, s.
    pub time_offset_sigma_s: f64,
    /// The convergence flags of the state at the same instant.
    pub flags: StatusFlags,
}

impl crate::Message for CalibrationEstimate {
    const KIND: crate::MessageKind = crate::MessageKind::Calibration;
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
}

impl CalibrationEstimate {
    /// The calibration part of a state, with its 1σ from the state's
    /// covariance; `intrinsics` (by camera) are copied in where given.
    pub fn from_state(
        est: &crate::StateEstimate,
        intrinsics: &[(u8, CameraIntrinsics)],
    ) -> CalibrationEstimate {
        use crate::state::cov_index;
        let cov = &est.covariance;
        let cameras = est
            .cameras
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let base = cov_index::CAMERAS + 6 * k;
                CameraCalibration {
                    camera: c.camera,
                    intrinsics: intrinsics
                        .iter()
                        .find(|(n, _)| *n == c.camera)
                        .map(|(_, i)| *i),
                    body_from_camera: c.body_from_camera,
                    rotation_sigma_rad: cov.sigma3(base),
                    translation_sigma_m: cov.sigma3(base + 3),
                }
            })
            .collect();
        CalibrationEstimate {
            stamp_ns: est.stamp_ns,
            cameras,
            gravity_world_m_s2: est.gravity_world_m_s2,
            gravity_sigma_m_s2: cov.sigma3(cov_index::GRAVITY),
            time_offset_s: est.time_offset_s,
            time_offset_sigma_s: est.time_offset_sigma_s,
            flags: est.flags,
        }
    }
}
