//! What the filter tells the world: the estimate with its covariance (the
//! bus's [`StateEstimate`]), the status flags, the points.

use crate::filter::Filter;
use crate::state::layout::*;
use isfm_proto::{CameraExtrinsics, Covariance, Pose, StateEstimate, StatusFlags};
use nalgebra::{DMatrix, Isometry3, Matrix3, Translation3, Vector3};

impl Filter {
    /// The current estimate, with the covariance of its non-point blocks in
    /// the order of [`isfm_proto::state::cov_index`].
    pub fn estimate(&self) -> StateEstimate {
        let mut blocks = vec![TH, POS, VEL, OMEGA, GRAV, BG, BA];
        for k in 0..self.state.mounts.len() {
            blocks.push(self.state.mount_index(k));
            blocks.push(self.state.mount_index(k) + 3);
        }
        let idx: Vec<usize> = blocks.iter().flat_map(|&b| b..b + 3).collect();
        let dim = idx.len();
        let mut data = Vec::with_capacity(dim * dim);
        if self.initialized {
            for &i in &idx {
                for &j in &idx {
                    data.push(self.state.cov.now(i, j));
                }
            }
        } else {
            data.resize(dim * dim, 0.0);
        }
        let cameras = (0..self.state.mounts.len())
            .map(|k| CameraExtrinsics {
                camera: self.state.mounts[k].camera,
                body_from_camera: Pose::from_nalgebra(&self.state.mount_now(k)),
            })
            .collect();
        StateEstimate {
            stamp_ns: self.stamp_ns,
            world_from_body: Pose::from_nalgebra(&Isometry3::from_parts(
                Translation3::from(self.state.p),
                self.state.r,
            )),
            velocity_world_m_s: self.state.v.into(),
            angular_velocity_body_rad_s: self.state.omega.into(),
            acceleration_world_m_s2: self.state.acc.into(),
            gravity_world_m_s2: self.state.gravity.into(),
            gyro_bias_rad_s: self.state.bg.into(),
            accel_bias_m_s2: self.state.ba.into(),
            cameras,
            time_offset_s: self.state.time_offset_s,
            time_offset_sigma_s: if self.initialized {
                let td = self.state.time_offset_index();
                self.state.cov.now(td, td).max(0.0).sqrt()
            } else {
                self.cfg.time_offset.sigma_s
            },
            covariance: Covariance {
                dim: dim as u32,
                data,
            },
            num_points: self.state.points.len() as u32,
            flags: self.flags(),
        }
    }

    /// The IMU pose in the world, without building the whole estimate.
    pub fn estimate_pose(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.state.p), self.state.r)
    }

    /// Status flags from the σ of each quantity: a quantity is reported as
    /// unconverged while its σ is above its threshold.
    pub fn flags(&self) -> StatusFlags {
        let mut f = StatusFlags::empty();
        if !self.initialized {
            f.set(StatusFlags::INITIALIZING, true);
            return f;
        }
        let c = &self.cfg;
        let max = |s: [f64; 3]| s.into_iter().fold(0.0, f64::max);
        for k in 0..self.state.mounts.len() {
            let i = self.state.mount_index(k);
            if max(self.state.sigma3(i)) > c.health.converged_rotation_sigma_rad {
                f.set(StatusFlags::CALIB_ROTATION_UNCONVERGED, true);
            }
            if max(self.state.sigma3(i + 3)) > c.health.converged_translation_sigma_m {
                f.set(StatusFlags::CALIB_TRANSLATION_UNCONVERGED, true);
            }
        }
        if self.gravity_direction_sigma_rad() > c.health.converged_gravity_sigma_rad {
            f.set(StatusFlags::GRAVITY_UNCONVERGED, true);
        }
        if max(self.state.sigma3(BG)) > c.health.converged_gyro_bias_sigma {
            f.set(StatusFlags::GYRO_BIAS_UNCONVERGED, true);
        }
        if max(self.state.sigma3(BA)) > c.health.converged_accel_bias_sigma {
            f.set(StatusFlags::ACCEL_BIAS_UNCONVERGED, true);
        }
        let lost = match self.last_vision_ns {
            None => true,
            Some(t) => (self.stamp_ns - t) as f64 * 1e-9 > c.health.vision_lost_after_s,
        };
        if lost {
            f.set(StatusFlags::VISION_LOST, true);
            f.set(StatusFlags::INERTIAL_ONLY, true);
        }
        if self.motion_restart_open() {
            f.set(StatusFlags::MOTION_RESTARTED, true);
        }
        if self.imu_contradicted() {
            f.set(StatusFlags::IMU_CONTRADICTED, true);
        }
        if self.state.points.iter().filter(|p| p.reference).count() < 3 {
            f.set(StatusFlags::GAUGE_FREE, true);
        }
        if self.accel_energy.sqrt() < c.health.scale_accel_rms_m_s2 {
            f.set(StatusFlags::SCALE_UNOBSERVED, true);
        }
        f
    }

    /// 1σ of the gravity direction, rad: the largest σ of γ across its
    /// direction, divided by its norm.
    pub fn gravity_direction_sigma_rad(&self) -> f64 {
        if !self.initialized {
            return f64::INFINITY;
        }
        let g = self.state.gravity;
        let n = g.norm().max(1e-9);
        let pg: Matrix3<f64> = self
            .state
            .cov
            .core()
            .fixed_view::<3, 3>(GRAV, GRAV)
            .into_owned();
        // Project out the norm direction.
        let u = g / n;
        let proj = Matrix3::identity() - u * u.transpose();
        let pt = proj * pg * proj;
        let ev = pt.symmetric_eigenvalues();
        ev.max().max(0.0).sqrt() / n
    }

    /// The points in the state: track id, world position, and 1σ of the
    /// log-depth.
    pub fn points(&self) -> Vec<(u8, u64, Vector3<f64>, f64)> {
        let base = self.state.point_base();
        self.state
            .points
            .iter()
            .enumerate()
            .filter_map(|(i, p)| {
                let j = base + 3 * i + 2;
                Some((
                    p.camera,
                    p.track_id,
                    self.state.point_world_of(p)?,
                    self.state.cov.now(j, j).max(0.0).sqrt(),
                ))
            })
            .collect()
    }

    /// The full error-state covariance, current (for tests and
    /// diagnostics: O(n²·30)).
    pub fn covariance(&self) -> DMatrix<f64> {
        self.state.cov.current()
    }
}
