//! Starting the motion part over after a gap in the IMU stream.
//!
//! Across a gap there is nothing to propagate with: one step over seconds
//! with the last sample's rates integrates a small error in the
//! acceleration into a velocity of hundreds of m/s and never comes back
//! from it. What the gap does not touch stays: the calibration, gravity,
//! the biases (their random walks over seconds are small) and the time
//! offset. What it does is forgotten: the rates, the acceleration and the
//! velocity start again at their initial uncertainty, every point and
//! clone goes (the tracks broke with the link), and the pose is carried
//! across at constant velocity with its uncertainty widened by what the
//! vehicle may have done meanwhile.

use crate::filter::Filter;
use crate::state::layout::{ACC, ANG_ACC, CLONE, JERK, OMEGA, POS, TH, VEL};
use isfm_proto::ImuSample;
use nalgebra::{Matrix3, Vector3};

/// The widest tilt uncertainty a gap adds, rad: an EKF linearised at a
/// tilt tens of degrees off is not one any more, and gravity pulls the
/// tilt back once the camera has fixed the acceleration again. The turn
/// about gravity is not bounded this way: nothing observes it, so it
/// takes whatever the gap allows, up to a half turn.
const MAX_GAP_TILT_SIGMA_RAD: f64 = 0.35;

impl Filter {
    /// Whether an IMU sample `dt` seconds after the filter's time comes
    /// after a gap the filter must not propagate across.
    pub(crate) fn is_input_gap(&self, dt: f64) -> bool {
        let bound = self.cfg.health.input_gap_restart_s;
        bound > 0.0 && dt > bound
    }

    /// Starts the motion part over at sample `s`, which comes `gap_s`
    /// after the filter's time.
    pub(crate) fn restart_motion(&mut self, s: &ImuSample, gap_s: f64) {
        self.state.flush();
        let all: Vec<usize> = (0..self.state.points.len()).collect();
        if !all.is_empty() {
            self.remove_points(&all);
        }
        // No point is anchored to a clone any more: they go as a block.
        let n = self.state.clones.len();
        if n > 0 {
            let cb = self.state.clone_base();
            self.state.cov.marginalise(cb..cb + CLONE * n);
            self.state.clones.clear();
        }
        self.tracks.clear();
        for m in &mut self.state.mounts {
            m.last_rotation = None;
        }

        let init = &self.cfg.initial;
        let speed = self.state.v.norm();
        // The velocity kept is the guess of a vehicle that went on; its
        // uncertainty covers one that stopped as well.
        let v_var = init.velocity_sigma_m_s.powi(2) + speed * speed;
        // The body may have turned at the rate it last had for the whole
        // gap: about gravity without bound (yaw is unobservable, an error
        // in it is carried, not corrected), in tilt up to the bound.
        let turn = self.state.omega.norm() * gap_s;
        let tilt = turn.min(MAX_GAP_TILT_SIGMA_RAD);
        let yaw = tilt;
        let up_body = self.state.r.inverse() * (-self.state.gravity.normalize());
        let about_gravity = up_body * up_body.transpose();
        let attitude = Matrix3::identity() * (tilt * tilt)
            + about_gravity * (yaw * yaw - tilt * tilt).max(0.0);
        let gyro_sigma = self.cfg.imu.gyro_noise_density * self.cfg.imu.rate_hz.sqrt();
        self.state.p += self.state.v * gap_s;
        let a = Vector3::from(s.accel_m_s2);
        self.state.omega = Vector3::from(s.gyro_rad_s) - self.state.bg;
        self.state.ang_acc = Vector3::zeros();
        self.state.acc = self.state.gravity + self.state.r * (a - self.state.ba);
        self.state.jerk = Vector3::zeros();
        let cov = &mut self.state.cov;
        cov.widen_core_block(TH, &attitude);
        for d in 0..3 {
            cov.widen_core(POS + d, v_var * gap_s * gap_s);
            cov.restart_core(VEL + d, v_var);
            cov.restart_core(
                OMEGA + d,
                (init.gyro_bias_sigma_rad_s + 3.0 * gyro_sigma).powi(2),
            );
            cov.restart_core(ANG_ACC + d, 1.0);
            cov.restart_core(ACC + d, init.accel_sigma_m_s2.powi(2));
            cov.restart_core(JERK + d, 1.0);
        }
        self.stamp_ns = s.stamp_ns;
        self.last_motion_restart_ns = Some(s.stamp_ns);
        self.stats.motion_restarts += 1;
        self.stats.longest_input_gap_s = self.stats.longest_input_gap_s.max(gap_s);
    }

    /// Whether the last motion restart has not been followed by a camera
    /// update yet.
    pub(crate) fn motion_restart_open(&self) -> bool {
        match (self.last_motion_restart_ns, self.last_vision_ns) {
            (None, _) => false,
            (Some(_), None) => true,
            (Some(r), Some(v)) => v <= r,
        }
    }
}
