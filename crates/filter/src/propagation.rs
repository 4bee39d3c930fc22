//! Propagation: the paper's random-walk motion model (§4) carried over
//! one step, for the nominal state and for the covariance.
//!
//! The IMU readings are not inputs here: between two measurements the
//! body moves as the model says (constant angular acceleration and jerk
//! over the step), and the readings then correct it as measurements
//! ([`crate::update::imu`]). Only the core moves; the passive states
//! (mountings, clones, points) are constant, apart from the mountings'
//! random walk, applied at frame rate.

use crate::filter::Filter;
use crate::so3::{exp, renorm, right_jacobian};
use crate::state::layout::*;
use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3};

/// The states the motion model moves (the rest of the core is constant
/// between measurements): body rotation and position, velocity, angular
/// velocity and acceleration in the body, acceleration and jerk in the
/// world.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MotionStates {
    /// `world_from_body` rotation.
    pub r: UnitQuaternion<f64>,
    /// Position in the world, m.
    pub p: Vector3<f64>,
    /// Velocity in the world, m/s.
    pub v: Vector3<f64>,
    /// Angular velocity in the body, rad/s.
    pub omega: Vector3<f64>,
    /// Angular acceleration in the body, rad/s².
    pub ang_acc: Vector3<f64>,
    /// Acceleration in the world (gravity not included), m/s².
    pub acc: Vector3<f64>,
    /// Jerk in the world, m/s³.
    pub jerk: Vector3<f64>,
}

impl MotionStates {
    /// Moves the states `dt` on by the model (angular acceleration and
    /// jerk constant over the step) and returns the error-state
    /// transition of that step, linearised where the step started.
    pub(crate) fn advance(&mut self, dt: f64) -> Transition {
        let dt2 = dt * dt;
        let dt3 = dt2 * dt;
        let phi = self.omega * dt + 0.5 * self.ang_acc * dt2;
        let jr = right_jacobian(&phi);
        let t = Transition {
            a: exp(&phi).inverse().to_rotation_matrix().into_inner(),
            b: jr * dt,
            c: jr * (0.5 * dt2),
            dt,
        };
        self.r = renorm(self.r * exp(&phi));
        self.p += self.v * dt + 0.5 * self.acc * dt2 + self.jerk * (dt3 / 6.0);
        self.v += self.acc * dt + 0.5 * self.jerk * dt2;
        self.acc += self.jerk * dt;
        self.omega += self.ang_acc * dt;
        t
    }
}

/// The error-state transition of one prediction step. It differs from the
/// identity only in a few 3×3 blocks of the core, so it is applied as row
/// operations instead of a matrix product.
pub(crate) struct Transition {
    pub(crate) a: Matrix3<f64>,
    pub(crate) b: Matrix3<f64>,
    pub(crate) c: Matrix3<f64>,
    pub(crate) dt: f64,
}

impl Transition {
    /// `m ← F·m`. Each block reads only rows not yet rewritten.
    pub(crate) fn apply_rows(&self, m: &mut SMatrix<f64, CORE, CORE>) {
        let dt = self.dt;
        let dt2 = dt * dt;
        let dt3 = dt2 * dt;
        let new_th = self.a * m.fixed_rows::<3>(TH)
            + self.b * m.fixed_rows::<3>(OMEGA)
            + self.c * m.fixed_rows::<3>(ANG_ACC);
        let add_p = m.fixed_rows::<3>(VEL) * dt
            + m.fixed_rows::<3>(ACC) * (0.5 * dt2)
            + m.fixed_rows::<3>(JERK) * (dt3 / 6.0);
        let add_v = m.fixed_rows::<3>(ACC) * dt + m.fixed_rows::<3>(JERK) * (0.5 * dt2);
        let add_a = m.fixed_rows::<3>(JERK) * dt;
        let add_w = m.fixed_rows::<3>(ANG_ACC) * dt;
        m.fixed_rows_mut::<3>(TH).copy_from(&new_th);
        m.fixed_rows_mut::<3>(POS).zip_apply(&add_p, |x, y| *x += y);
        m.fixed_rows_mut::<3>(VEL).zip_apply(&add_v, |x, y| *x += y);
        m.fixed_rows_mut::<3>(ACC).zip_apply(&add_a, |x, y| *x += y);
        m.fixed_rows_mut::<3>(OMEGA)
            .zip_apply(&add_w, |x, y| *x += y);
    }
}

impl Filter {
    /// Propagates the state to `stamp_ns` with the random-walk model.
    pub(crate) fn predict_to(&mut self, stamp_ns: i64) {
        let dt = (stamp_ns - self.stamp_ns) as f64 * 1e-9;
        if dt <= 0.0 {
            return;
        }
        let dt2 = dt * dt;
        let dt3 = dt2 * dt;
        let mut motion = self.state.motion();
        // Error-state transition, applied as row then column operations:
        // F differs from the identity only in a few 3×3 blocks of the core.
        let t = motion.advance(dt);
        // Process noise: white w-dot and ξ-dot integrated over the step,
        // bias random walks.
        let qw = self.cfg.motion.angular_accel_random_walk.powi(2);
        let qj = self.jerk_density.density().powi(2);
        let qbg = self.cfg.imu.gyro_random_walk.powi(2) * dt;
        let qba = self.cfg.imu.accel_random_walk.powi(2) * dt;
        let qg = self.cfg.gravity.random_walk.powi(2) * dt;
        // Only the core moves: P_cc ← F·P_cc·Fᵀ and the pending
        // cross-covariance factor Φ ← F·Φ.
        self.state.cov.propagate(
            |m| t.apply_rows(m),
            |p| {
                for d in 0..3 {
                    p[(GRAV + d, GRAV + d)] += qg;
                    p[(OMEGA + d, OMEGA + d)] += qw * dt3 / 3.0;
                    p[(OMEGA + d, ANG_ACC + d)] += qw * dt2 / 2.0;
                    p[(ANG_ACC + d, OMEGA + d)] += qw * dt2 / 2.0;
                    p[(ANG_ACC + d, ANG_ACC + d)] += qw * dt;
                    p[(ACC + d, ACC + d)] += qj * dt3 / 3.0;
                    p[(ACC + d, JERK + d)] += qj * dt2 / 2.0;
                    p[(JERK + d, ACC + d)] += qj * dt2 / 2.0;
                    p[(JERK + d, JERK + d)] += qj * dt;
                    p[(BG + d, BG + d)] += qbg;
                    p[(BA + d, BA + d)] += qba;
                }
            },
        );
        self.state.set_motion(&motion);
        self.stamp_ns = stamp_ns;
    }

    /// The mountings' random walk since the last frame; applied at frame
    /// rate since nothing observes them in between.
    pub(crate) fn mount_random_walk(&mut self, stamp_ns: i64) {
        let last = self.last_mount_walk_ns.replace(stamp_ns);
        let Some(last) = last else { return };
        let dt = (stamp_ns - last) as f64 * 1e-9;
        if dt <= 0.0 {
            return;
        }
        let qr = self.cfg.mounting.rotation_random_walk.powi(2) * dt;
        let qt = self.cfg.mounting.translation_random_walk.powi(2) * dt;
        for k in 0..self.state.mounts.len() {
            let i = self.state.mount_index(k);
            for d in 0..3 {
                self.state.cov.add_variance(i + d, qr);
                self.state.cov.add_variance(i + 3 + d, qt);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::*;

    #[test]
    fn transition_matches_finite_differences() {
        let base = moving_filter();
        let dt_ns = 5_000_000;
        let dt = dt_ns as f64 * 1e-9;
        let mut ahead = base.clone();
        ahead.predict_to(dt_ns);
        let f = analytic_transition(&base, dt);
        let h = 1e-6;
        for i in 0..CORE {
            let mut dx = [0.0; CORE];
            dx[i] = h;
            let mut pert = base.clone();
            pert.state.inject_core(&dx);
            pert.predict_to(dt_ns);
            let e = core_error(&ahead, &pert);
            for r in 0..CORE {
                let num = e[r] / h;
                assert!(
                    (num - f[(r, i)]).abs() < 1e-5,
                    "F[{r},{i}]: analytic {} numeric {num}",
                    f[(r, i)]
                );
            }
        }
    }
}
