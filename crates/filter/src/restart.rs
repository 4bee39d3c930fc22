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
//! vehicle may have done meanwhile. The tilt is taken again from gravity
//! at the first sample after the gap (the body may have turned by
//! anything in it; a tilt error left for the camera to find leaks g·θ
//! into the velocity faster than new points can pin it), the heading is
//! kept with the whole turn the gap allows as its uncertainty.

use crate::config::GravityPrior;
use crate::filter::Filter;
use crate::state::layout::{ACC, ANG_ACC, CLONE, JERK, OMEGA, POS, TH, VEL};
use isfm_proto::ImuSample;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

impl Filter {
    /// Whether an IMU sample `dt` seconds after the filter's time comes
    /// after a gap the filter must not propagate across.
    pub(crate) fn is_input_gap(&self, dt: f64) -> bool {
        let bound = self.cfg.health.input_gap_restart_s;
        bound > 0.0 && dt > bound
    }

    /// Whether sample `s` repeats a reading that has already come
    /// `health.frozen_imu_repeats` times in a row, to the last bit of all
    /// six values: no real sensor's noise does that (`docs/experiments.md`,
    /// "A frozen IMU stream"), a driver that repeats its last sample, or
    /// a forger, does. Refused,
    /// the frozen stretch is as if the IMU had stopped: frames that still
    /// come carry the state across it with the motion model, and without
    /// them a stretch longer than the gap bound starts the motion over.
    pub(crate) fn is_frozen(&mut self, s: &ImuSample) -> bool {
        let limit = self.cfg.health.frozen_imu_repeats;
        if limit == 0 {
            return false;
        }
        let same = |a: &ImuSample| a.gyro_rad_s == s.gyro_rad_s && a.accel_m_s2 == s.accel_m_s2;
        let n = match &self.repeated {
            Some((last, n)) if same(last) => n + 1,
            _ => 0,
        };
        self.repeated = Some((*s, n));
        n > limit
    }

    /// Starts the motion part over at sample `s`, which comes `gap_s`
    /// after the filter's time, with the mean specific force of the
    /// window of readings from it (in its frame) and that mean's spread.
    pub(crate) fn restart_motion(
        &mut self,
        s: &ImuSample,
        gap_s: f64,
        mean_force: Option<(Vector3<f64>, f64)>,
    ) {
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

        self.restart_velocity_sigma = Some(self.state.sigma3(VEL).into_iter().fold(0.0, f64::max));
        let init = self.cfg.initial.clone();
        let speed = self.state.v.norm();
        // The velocity kept is the guess of a vehicle that went on; its
        // uncertainty covers one that stopped as well.
        let v_var = init.velocity_sigma_m_s.powi(2) + speed * speed;
        // The tilt comes back from gravity (relevel) as at the start:
        // wrong by the body's mean acceleration over the window, which
        // gravity's prior σ bounds; the heading may have turned at the
        // rate it last had for the whole gap.
        let a = Vector3::from(s.accel_m_s2);
        let (force, spread) = mean_force.unwrap_or((a, 0.0));
        self.relevel(&(force - self.state.ba));
        let g = self.state.gravity.norm().max(1.0);
        let g_sigma = match self.cfg.gravity.prior {
            GravityPrior::FromAccelerometer { sigma_m_s2 } => sigma_m_s2,
            // Gravity known, the window's mean is as far from it as the
            // acceleration's own prior allows.
            GravityPrior::Known { .. } => init.accel_sigma_m_s2,
        }
        .max(spread);
        let tilt = (g_sigma / g).atan();
        let turn = self.state.omega.norm() * gap_s;
        let yaw = turn.min(std::f64::consts::PI).max(tilt);
        let up_body = self.state.r.inverse() * (-self.state.gravity.normalize());
        let about_gravity = up_body * up_body.transpose();
        let attitude = Matrix3::identity() * (tilt * tilt)
            + about_gravity * (yaw * yaw - tilt * tilt).max(0.0);
        let gyro_sigma = self.cfg.imu.gyro_noise_density * self.cfg.imu.rate_hz.sqrt();
        self.state.p += self.state.v * gap_s;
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
        // What the visual part's own restart would do is done.
        self.last_restart_ns = Some(s.stamp_ns);
        self.stats.motion_restarts += 1;
        self.stats.longest_input_gap_s = self.stats.longest_input_gap_s.max(gap_s);
    }

    /// Tilts the attitude, by the least rotation, so that the specific
    /// force `f` (body, bias removed) points up: what gravity says of the
    /// tilt after a gap, wrong only by the acceleration at that instant
    /// over g, where the turn in the gap may have tilted the body by
    /// anything. The heading is kept: nothing says what it became.
    fn relevel(&mut self, f: &Vector3<f64>) {
        let g = self.state.gravity;
        if f.norm() < 0.5 * g.norm() {
            // Falling or thrown: the reading says nothing of the tilt.
            return;
        }
        let now = self.state.r * f.normalize();
        let up = -g.normalize();
        if let Some(c) = UnitQuaternion::rotation_between(&now, &up) {
            self.state.r = c * self.state.r;
        }
    }

    /// Whether no camera update has come since the last motion restart
    /// (its points are still entering).
    pub(crate) fn awaiting_vision_since_restart(&self) -> bool {
        match (self.last_motion_restart_ns, self.last_vision_ns) {
            (None, _) => false,
            (Some(_), None) => true,
            (Some(r), Some(v)) => v <= r,
        }
    }

    /// Whether the states still carry `MOTION_RESTARTED`.
    pub(crate) fn motion_restart_open(&self) -> bool {
        self.restart_velocity_sigma.is_some()
    }

    /// After a camera update: the restart is over once the velocity is
    /// known about as well as before the gap (within twice its σ), which
    /// only vision can bring back.
    pub(crate) fn settle_motion_restart(&mut self) {
        let Some(before) = self.restart_velocity_sigma else {
            return;
        };
        let now = self.state.sigma3(VEL).into_iter().fold(0.0, f64::max);
        if now <= 2.0 * before {
            self.restart_velocity_sigma = None;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_reading_repeated_to_the_bit_is_refused_as_frozen() {
        let mut f = Filter::new(crate::tests::fixtures::started_at_once(), vec![]);
        let limit = f.cfg.health.frozen_imu_repeats;
        let at = |k: i64, gz: f64| ImuSample {
            stamp_ns: k * 5_000_000,
            gyro_rad_s: [0.01, -0.02, gz],
            accel_m_s2: [0.1, 0.2, 9.8],
        };
        let n = i64::from(limit) + 20;
        let taken = (0..n).filter(|&k| f.process_imu(&at(k, 0.3))).count();
        // The reading and its first `limit` repeats.
        assert_eq!(taken, limit as usize + 1);
        assert_eq!(f.stats.frozen_inputs, (n as usize - taken) as u64);
        // Another reading ends it; the old one again is not frozen yet.
        assert!(f.process_imu(&at(n, 0.31)));
        assert!(f.process_imu(&at(n + 1, 0.3)));
        let mut off = crate::tests::fixtures::started_at_once();
        off.health.frozen_imu_repeats = 0;
        let mut f = Filter::new(off, vec![]);
        assert!((0..n).all(|k| f.process_imu(&at(k, 0.3))));
    }
}
