//! `--calib-prior`: where the camera-IMU calibration starts, relative to a
//! reference calibration (the dataset's `sensor.yaml`): the truth, a
//! seeded perturbation of it, a calibration file, or nothing at all.
//! `isfm run`, `isfm estimator`, `isfm montecarlo` and `isfm demo` take
//! the same values.

use crate::{CameraSensor, Error, Result};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::path::PathBuf;
use std::str::FromStr;

/// Where the camera-IMU calibration starts.
#[derive(Clone, Debug, PartialEq)]
pub enum CalibPrior {
    /// The reference itself, held nearly fixed (σ 10 µrad, 10 µm): "known
    /// calibration".
    Truth,
    /// The reference rotated by `deg` degrees about a random axis and
    /// moved by `m` metres in a random direction (seeded), with a prior σ
    /// that covers that error.
    Perturbed {
        /// Rotation error, degrees.
        deg: f64,
        /// Translation error, metres.
        m: f64,
    },
    /// A calibration file (a EuRoC `sensor.yaml`, a Kalibr or OpenVINS
    /// camchain, or isfm's own `calibration.yaml`), σ 2° and 5 cm.
    File(PathBuf),
    /// Nothing known: the camera axes along the IMU's and at its origin
    /// (σ 30°, 0.1 m). Too far for the filter's linearisation by itself:
    /// `isfm run` first finds the rotation by hand-eye calibration
    /// (the filter's start-up) whenever the prior's rotation σ exceeds
    /// its threshold (5° by default).
    Identity,
}

impl FromStr for CalibPrior {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        if s == "truth" {
            return Ok(CalibPrior::Truth);
        }
        if s == "identity" {
            return Ok(CalibPrior::Identity);
        }
        if let Some(rest) = s.strip_prefix("perturbed:") {
            let (a, b) = rest
                .split_once(',')
                .ok_or_else(|| format!("{s:?}: expected perturbed:DEG,M"))?;
            let deg: f64 = a
                .trim()
                .parse()
                .map_err(|_| format!("{a:?} is not degrees"))?;
            let m: f64 = b
                .trim()
                .parse()
                .map_err(|_| format!("{b:?} is not metres"))?;
            if !(deg.is_finite() && m.is_finite() && deg >= 0.0 && m >= 0.0 && deg < 90.0) {
                return Err(format!("{s:?}: need 0 ≤ DEG < 90 and M ≥ 0"));
            }
            return Ok(CalibPrior::Perturbed { deg, m });
        }
        if let Some(path) = s.strip_prefix("file:") {
            return Ok(CalibPrior::File(PathBuf::from(path)));
        }
        Err(format!(
            "{s:?}: expected truth, identity, perturbed:DEG,M or file:PATH"
        ))
    }
}

impl std::fmt::Display for CalibPrior {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CalibPrior::Truth => f.write_str("truth"),
            CalibPrior::Identity => f.write_str("identity"),
            CalibPrior::Perturbed { deg, m } => write!(f, "perturbed:{deg},{m}"),
            CalibPrior::File(p) => write!(f, "file:{}", p.display()),
        }
    }
}

/// A unit vector drawn from `seed` (SplitMix64, so that the same seed
/// gives the same perturbation on every machine).
fn random_direction(seed: u64) -> Vector3<f64> {
    let mut state = seed;
    let mut next = || {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    loop {
        let v = Vector3::new(2.0 * next() - 1.0, 2.0 * next() - 1.0, 2.0 * next() - 1.0);
        let n = v.norm();
        if n > 0.1 && n <= 1.0 {
            return v / n;
        }
    }
}

impl CalibPrior {
    /// The camera-IMU time offset the prior's file gives, s, if any (a
    /// Kalibr camchain's `timeshift_cam_imu`, isfm's own).
    pub fn time_offset_s(&self, camera: u8) -> Result<Option<f64>> {
        match self {
            CalibPrior::File(path) => {
                Ok(crate::calibration::read_camera(path, camera, 0.0)?.time_offset_s)
            }
            _ => Ok(None),
        }
    }
}

/// Where one camera's mounting starts, and how well it is known.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MountPrior {
    /// The mounting the filter starts from (EuRoC's `T_BS`).
    pub body_from_camera: Isometry3<f64>,
    /// 1σ of its rotation, per axis, radians.
    pub rotation_sigma_rad: f64,
    /// 1σ of its translation, per axis, metres.
    pub translation_sigma_m: f64,
}

impl CalibPrior {
    /// Camera `camera`'s starting mounting given its reference (`seed`
    /// draws the perturbation). Fails when a calibration file does not
    /// read, or gives a mounting that is not finite.
    pub fn mount(&self, camera: u8, reference: &CameraSensor, seed: u64) -> Result<MountPrior> {
        let (body_from_camera, rot_sigma, trans_sigma) = match self {
            CalibPrior::Truth => (reference.body_from_camera, 1e-5, 1e-5),
            CalibPrior::Identity => (Isometry3::identity(), 30f64.to_radians(), 0.1),
            CalibPrior::Perturbed { deg, m } => {
                let s = seed.wrapping_mul(1000).wrapping_add(u64::from(camera));
                let axis = random_direction(s ^ 0xA5A5);
                let dir = random_direction(s ^ 0x5A5A);
                let rot = UnitQuaternion::from_scaled_axis(axis * deg.to_radians());
                let t = reference.body_from_camera;
                (
                    Isometry3::from_parts(
                        Translation3::from(t.translation.vector + dir * *m),
                        rot * t.rotation,
                    ),
                    deg.max(0.5).to_radians(),
                    m.max(0.01),
                )
            }
            CalibPrior::File(path) => {
                let c = crate::calibration::read_camera(path, camera, reference.rate_hz)?;
                (c.sensor.body_from_camera, 2f64.to_radians(), 0.05)
            }
        };
        if !body_from_camera
            .translation
            .vector
            .iter()
            .all(|x| x.is_finite())
        {
            return Err(Error::invalid(
                self.to_string(),
                format!("camera {camera}: the calibration prior is not finite"),
            ));
        }
        Ok(MountPrior {
            body_from_camera,
            rotation_sigma_rad: rot_sigma,
            translation_sigma_m: trans_sigma,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use isfm_proto::CameraIntrinsics;

    #[test]
    fn perturbation_has_the_requested_size_and_is_seeded() {
        let reference = CameraSensor {
            intrinsics: CameraIntrinsics::euroc_cam0(),
            body_from_camera: Isometry3::from_parts(
                Translation3::new(0.1, 0.0, -0.05),
                UnitQuaternion::from_euler_angles(0.3, -1.0, 2.0),
            ),
            rate_hz: 20.0,
        };
        let p: CalibPrior = "perturbed:10,0.2".parse().unwrap();
        let a = p.mount(0, &reference, 7).unwrap();
        let b = p.mount(0, &reference, 7).unwrap();
        let c = p.mount(0, &reference, 8).unwrap();
        assert_eq!(a.body_from_camera, b.body_from_camera);
        assert_ne!(a.body_from_camera, c.body_from_camera);
        let rot = a
            .body_from_camera
            .rotation
            .angle_to(&reference.body_from_camera.rotation);
        assert!((rot.to_degrees() - 10.0).abs() < 1e-9);
        let dt = (a.body_from_camera.translation.vector
            - reference.body_from_camera.translation.vector)
            .norm();
        assert!((dt - 0.2).abs() < 1e-12);
    }

    #[test]
    fn bad_priors_are_refused() {
        for s in [
            "",
            "perturbed:10",
            "perturbed:x,1",
            "perturbed:-1,0",
            "guess",
        ] {
            assert!(s.parse::<CalibPrior>().is_err(), "{s}");
        }
    }
}
