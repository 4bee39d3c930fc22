//! Resuming after a restart: a killed estimator must not come back at the
//! origin with its calibration to learn again.
//!
//! While it runs, the estimator writes its latest state (the wire
//! encoding of a [`StateEstimate`], versioned and checked like any
//! message) to a checkpoint file every [`PERIOD_NS`] of sensor time,
//! replacing the file atomically so that a kill at any instant leaves the
//! previous one whole. A resumed pose is as old as the checkpoint: at
//! walking speed, centimetres. A new estimator given the same file starts from it: the
//! cameras' mountings, the biases and the time offset as priors with
//! their σ, the velocity, and its world continued from the last pose, so
//! that its states go on where the old ones stopped. Gravity too comes
//! from the checkpoint when the first IMU sample after the restart is
//! close to it in sensor time ([`ResumedGravity`]), with its σ widened by
//! the turn the body may have made meanwhile; after a longer outage it is
//! found again from the accelerometer's window, as at any start.

use isfm_filter::{CameraPrior, FilterConfig};
use isfm_proto::state::cov_index as ci;
use isfm_proto::{Pose, StateEstimate};
use nalgebra::{Isometry3, Matrix3, Vector3};
use std::path::{Path, PathBuf};

/// The smallest σ a resumed prior gets: a filter told a quantity is known
/// exactly could not correct it.
const MIN_ROTATION_SIGMA_RAD: f64 = 1e-4;
const MIN_TRANSLATION_SIGMA_M: f64 = 1e-4;
const MIN_BIAS_SIGMA: f64 = 1e-5;

/// Sensor time between two checkpoints, ns.
pub const PERIOD_NS: i64 = 50_000_000;

/// The checkpoint file of a running estimator.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    file: isfm_bus::StateFile,
    last_ns: Option<i64>,
}

impl Checkpoint {
    /// Checkpoints to `path`.
    pub fn new(path: PathBuf) -> Checkpoint {
        Checkpoint {
            file: isfm_bus::StateFile::new(path),
            last_ns: None,
        }
    }

    /// Whether a state at `stamp_ns` is due to be written.
    pub fn due(&self, stamp_ns: i64) -> bool {
        self.last_ns
            .is_none_or(|t| stamp_ns.saturating_sub(t) >= PERIOD_NS)
    }

    /// Replaces the file with `est`; a failure is logged and the
    /// estimator goes on.
    pub fn write(&mut self, est: &StateEstimate) {
        self.last_ns = Some(est.stamp_ns);
        match isfm_proto::encode(0, est) {
            Ok(bytes) => {
                // Logged by the file; the estimator runs on without it.
                let _ = self.file.replace(&bytes);
            }
            Err(e) => tracing::warn!(error = %e, "cannot encode the checkpoint"),
        }
    }
}

/// Gravity as the checkpoint had it, in the body frame at its instant:
/// the new filter's world, if the body has not turned since.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ResumedGravity {
    /// The checkpoint's time, ns.
    pub stamp_ns: i64,
    /// Gravity in the body frame then, m/s².
    pub body_m_s2: [f64; 3],
    /// Its σ per axis then, m/s².
    pub sigma_m_s2: f64,
    /// The body's rate of turn then, rad/s.
    pub rate_rad_s: f64,
}

/// The longest sensor time between the checkpoint and the first sample
/// after it over which the checkpoint's gravity is used, ns: two
/// checkpoint periods, so that an estimator restarted while its input
/// waited (a paused source) resumes with it. Beyond, the body turned
/// while nobody estimated and the turned gravity, with a σ widened to
/// cover it, let a moving filter diverge (a compose restart with the sim
/// running on); the accelerometer's window finds it again instead.
pub const GRAVITY_FOR_NS: i64 = 100_000_000;

impl ResumedGravity {
    /// The prior for a first sample at `stamp_ns`, or `None` when it is
    /// too far from the checkpoint (the accelerometer's window then).
    pub fn prior(&self, stamp_ns: i64) -> Option<isfm_filter::GravityPrior> {
        let dt_ns = stamp_ns.checked_sub(self.stamp_ns)?;
        if !(0..=GRAVITY_FOR_NS).contains(&dt_ns) {
            return None;
        }
        let g = Vector3::from(self.body_m_s2);
        // Turned by rate × time, the vector moves by about |g| times that.
        let turn = g.norm() * self.rate_rad_s * dt_ns as f64 * 1e-9;
        Some(isfm_filter::GravityPrior::Known {
            gravity_world_m_s2: g,
            sigma_m_s2: self.sigma_m_s2.hypot(turn).max(1e-3),
        })
    }
}

/// Reads a checkpoint; `Ok(None)` when there is none yet.
pub fn read(path: &Path) -> anyhow::Result<Option<StateEstimate>> {
    let bytes = match std::fs::read(path) {
        Ok(b) => b,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => anyhow::bail!("reading the checkpoint {}: {e}", path.display()),
    };
    let env = isfm_proto::decode::<StateEstimate>(&bytes)
        .map_err(|e| anyhow::anyhow!("the checkpoint {}: {e}", path.display()))?;
    let est = env.payload;
    anyhow::ensure!(
        est.world_from_body.to_nalgebra().is_some(),
        "the checkpoint {}: its pose is not a finite rigid motion",
        path.display()
    );
    Ok(Some(est))
}

fn sigma(est: &StateEstimate, first: usize) -> f64 {
    (0..3)
        .filter_map(|d| est.covariance.get(first + d, first + d))
        .fold(0.0, f64::max)
        .max(0.0)
        .sqrt()
}

/// Makes `filter` and `cameras` start from `est`; returns the pose the
/// new filter's world starts at in the old one's, and gravity for a
/// start close to the checkpoint.
pub fn resume_from(
    est: &StateEstimate,
    filter: &mut FilterConfig,
    cameras: &mut [CameraPrior],
) -> (Isometry3<f64>, ResumedGravity) {
    let world_from_body = est
        .world_from_body
        .to_nalgebra()
        .unwrap_or_else(Isometry3::identity);
    for (k, c) in est.cameras.iter().enumerate() {
        let Some(prior) = cameras.iter_mut().find(|p| p.camera == c.camera) else {
            continue;
        };
        let Some(mount) = c.body_from_camera.to_nalgebra() else {
            continue;
        };
        prior.body_from_camera = mount;
        let at = ci::CAMERAS + 6 * k;
        prior.rotation_sigma_rad = sigma(est, at).max(MIN_ROTATION_SIGMA_RAD);
        prior.translation_sigma_m = sigma(est, at + 3).max(MIN_TRANSLATION_SIGMA_M);
    }
    let init = &mut filter.initial;
    init.gyro_bias_rad_s = est.gyro_bias_rad_s;
    init.accel_bias_m_s2 = est.accel_bias_m_s2;
    init.gyro_bias_sigma_rad_s = sigma(est, ci::GYRO_BIAS).max(MIN_BIAS_SIGMA);
    init.accel_bias_sigma_m_s2 = sigma(est, ci::ACCEL_BIAS).max(MIN_BIAS_SIGMA);
    // The new world is the body's frame at its first sample, taken to be
    // where the old estimate left it.
    let v = world_from_body.rotation.inverse() * Vector3::from(est.velocity_world_m_s);
    init.velocity_m_s = v.into();
    filter.time_offset.initial_s = est.time_offset_s;
    if est.time_offset_sigma_s.is_finite() && est.time_offset_sigma_s > 0.0 {
        filter.time_offset.sigma_s = est.time_offset_sigma_s;
    }
    let gravity = ResumedGravity {
        stamp_ns: est.stamp_ns,
        body_m_s2: (world_from_body.rotation.inverse() * Vector3::from(est.gravity_world_m_s2))
            .into(),
        sigma_m_s2: sigma(est, ci::GRAVITY),
        rate_rad_s: Vector3::from(est.angular_velocity_body_rad_s).norm(),
    };
    (world_from_body, gravity)
}

/// Expresses a state of the new filter's world in the old one:
/// `old_from_new` applied to the pose, to the world-frame vectors and to
/// the world-frame blocks of the covariance (position, velocity,
/// gravity); body-frame quantities are unchanged.
pub fn reframe(est: &mut StateEstimate, old_from_new: &Isometry3<f64>) {
    let Some(pose) = est.world_from_body.to_nalgebra() else {
        return;
    };
    est.world_from_body = Pose::from_nalgebra(&(old_from_new * pose));
    let r: Matrix3<f64> = old_from_new.rotation.to_rotation_matrix().into_inner();
    let turn = |v: [f64; 3]| -> [f64; 3] { (r * Vector3::from(v)).into() };
    est.velocity_world_m_s = turn(est.velocity_world_m_s);
    est.acceleration_world_m_s2 = turn(est.acceleration_world_m_s2);
    est.gravity_world_m_s2 = turn(est.gravity_world_m_s2);
    let d = est.covariance.dim as usize;
    if est.covariance.data.len() != d * d || d < ci::CAMERAS {
        return;
    }
    // Σ' = J Σ Jᵀ, J the identity but for R on the world-frame blocks.
    let world = [ci::POSITION, ci::VELOCITY, ci::GRAVITY];
    let m = nalgebra::DMatrix::from_row_slice(d, d, &est.covariance.data);
    let mut j = nalgebra::DMatrix::<f64>::identity(d, d);
    for &b in &world {
        j.view_mut((b, b), (3, 3)).copy_from(&r);
    }
    let out = &j * m * j.transpose();
    est.covariance.data = out.transpose().as_slice().to_vec();
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    #[test]
    fn reframing_moves_the_pose_and_turns_the_world_blocks() {
        let dim = ci::CAMERAS;
        let mut est = StateEstimate {
            stamp_ns: 1,
            world_from_body: Pose::from_nalgebra(&Isometry3::from_parts(
                Translation3::new(1.0, 0.0, 0.0),
                UnitQuaternion::identity(),
            )),
            velocity_world_m_s: [1.0, 0.0, 0.0],
            angular_velocity_body_rad_s: [0.0, 0.0, 0.3],
            acceleration_world_m_s2: [0.0; 3],
            gravity_world_m_s2: [0.0, 0.0, -9.81],
            gyro_bias_rad_s: [0.0; 3],
            accel_bias_m_s2: [0.0; 3],
            cameras: vec![],
            time_offset_s: 0.0,
            time_offset_sigma_s: 0.0,
            covariance: isfm_proto::Covariance {
                dim: dim as u32,
                data: {
                    let mut m = vec![0.0; dim * dim];
                    for i in 0..dim {
                        m[i * dim + i] = 1.0;
                    }
                    // σ² of 4 along world x for the position.
                    m[ci::POSITION * dim + ci::POSITION] = 4.0;
                    m
                },
            },
            num_points: 0,
            flags: isfm_proto::StatusFlags::empty(),
        };
        // A quarter turn about z, then 10 m along y.
        let t = Isometry3::from_parts(
            Translation3::new(0.0, 10.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
        );
        reframe(&mut est, &t);
        let p = est
            .world_from_body
            .to_nalgebra()
            .unwrap()
            .translation
            .vector;
        assert!((p - Vector3::new(0.0, 11.0, 0.0)).norm() < 1e-12, "{p}");
        assert!(
            (Vector3::from(est.velocity_world_m_s) - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12
        );
        assert!(
            (Vector3::from(est.gravity_world_m_s2) - Vector3::new(0.0, 0.0, -9.81)).norm() < 1e-12
        );
        // Body-frame rates stay; the position's σ² of 4 moved to world y.
        assert_eq!(est.angular_velocity_body_rad_s, [0.0, 0.0, 0.3]);
        let c = |i: usize, j: usize| est.covariance.get(i, j).unwrap();
        assert!((c(ci::POSITION + 1, ci::POSITION + 1) - 4.0).abs() < 1e-12);
        assert!((c(ci::POSITION, ci::POSITION) - 1.0).abs() < 1e-12);
        assert!((c(ci::ROTATION, ci::ROTATION) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn the_checkpoints_gravity_only_for_a_start_close_to_it() {
        let g = ResumedGravity {
            stamp_ns: 1_000_000_000,
            body_m_s2: [0.0, 0.0, -9.81],
            sigma_m_s2: 0.01,
            rate_rad_s: 0.5,
        };
        let sigma = |t: i64| match g.prior(t) {
            Some(isfm_filter::GravityPrior::Known { sigma_m_s2, .. }) => Some(sigma_m_s2),
            _ => None,
        };
        // 5 ms on: about the checkpoint's σ; 80 ms on, widened by the
        // turn (9.81 × 0.5 × 0.08); past 100 ms on, or before it: none.
        assert!((sigma(1_005_000_000).unwrap() - 0.027).abs() < 0.002);
        assert!((sigma(1_080_000_000).unwrap() - 0.392).abs() < 0.002);
        assert!(sigma(1_500_000_000).is_none());
        assert!(sigma(900_000_000).is_none());
    }

    #[test]
    fn a_checkpoint_is_read_back_and_a_bad_one_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ck.bin");
        assert!(read(&path).unwrap().is_none());
        std::fs::write(&path, b"not a state").unwrap();
        let e = read(&path).unwrap_err().to_string();
        assert!(e.contains("ck.bin"), "{e}");
    }
}
