//! Trajectories: the true motion of the body (IMU) frame in the sim's
//! world (z up, gravity `(0, 0, −9.81)`), as a smooth function of time.
//!
//! Analytic scenarios are sums of [`Jet`]s: position and orientation with
//! exact derivatives. Orientation is `world_from_body = E(t) · R0`, where
//! `E` is a Z-Y-X Euler rotation (yaw, pitch, roll about *world* axes) of
//! small angles and `R0` the scenario's nominal attitude; then the body
//! angular velocity is `R0ᵀ · ω_E` with `ω_E` the closed-form Euler-rate
//! map. The pitch stays far from ±90°, so there is no gimbal lock.

use crate::jet::{ramped_distance, sines, smoothstep7, Jet};
pub use crate::kinematics::Kinematics;
use crate::spline::Se3Spline;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// Circle scenario (the paper's Fig. 1): radius of the IMU's path, m.
pub const CIRCLE_RADIUS_M: f64 = 10.0;
/// Circle: cruising speed, 10 km/h.
pub const CIRCLE_SPEED_M_S: f64 = 10.0 / 3.6;
/// Circle: seconds standing still before moving.
pub const CIRCLE_STILL_S: f64 = 1.0;
/// Circle: seconds of smooth acceleration from rest to cruising speed.
pub const CIRCLE_RAMP_S: f64 = 10.0;
/// Circle: height of the IMU above the ground (z = 0), m.
pub const CIRCLE_IMU_HEIGHT_M: f64 = 0.5;

/// Generic, planar and rotation scenarios: seconds still before moving.
pub const WAVE_STILL_S: f64 = 1.0;
/// Generic, planar and rotation scenarios: seconds over which the motion
/// fades in (septic smoothstep, so it starts from rest with continuous jerk).
pub const WAVE_RAMP_S: f64 = 2.0;
/// Cruise: constant speed along world +x (the camera's viewing direction), m/s.
pub const CRUISE_SPEED_M_S: f64 = 1.5;

// Sums of sinusoids `(amplitude, Hz, phase)`: incommensurate frequencies so
// that the motion never repeats within a run and spans all directions.
const GEN_X: [(f64, f64, f64); 2] = [(0.40, 0.13, 0.0), (0.15, 0.41, 1.0)];
const GEN_Y: [(f64, f64, f64); 2] = [(0.90, 0.11, 0.5), (0.25, 0.37, 2.1)];
const GEN_Z: [(f64, f64, f64); 2] = [(0.40, 0.17, 2.0), (0.15, 0.53, 0.3)];
const GEN_ROLL: [(f64, f64, f64); 2] = [(0.35, 0.12, 0.4), (0.12, 0.43, 1.7)];
const GEN_PITCH: [(f64, f64, f64); 2] = [(0.25, 0.15, 1.3), (0.10, 0.47, 0.2)];
const GEN_YAW: [(f64, f64, f64); 2] = [(0.30, 0.09, 2.4), (0.12, 0.39, 0.9)];

/// The analytic scenarios.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AnalyticKind {
    /// See [`crate::Scenario::Circle`].
    Circle,
    /// See [`crate::Scenario::Generic`].
    Generic,
    /// See [`crate::Scenario::Planar`].
    Planar,
    /// See [`crate::Scenario::Cruise`].
    Cruise,
    /// See [`crate::Scenario::Rotation`].
    Rotation,
    /// See [`crate::Scenario::Still`].
    Still,
}

/// A trajectory: evaluate it at any time in `[0, duration]`.
#[derive(Clone, Debug)]
pub enum Motion {
    /// A closed-form scenario, `base` being its nominal attitude `R0`.
    Analytic {
        /// Which one.
        kind: AnalyticKind,
        /// `R0`, the attitude at rest.
        base: UnitQuaternion<f64>,
    },
    /// A spline through a recorded trajectory (time 0 = its first pose).
    Spline(Box<Se3Spline>),
    /// Another motion joined `start_s` into it: the run starts where that
    /// motion is at `start_s` (in motion, for a trajectory file).
    Late {
        /// The motion.
        motion: Box<Motion>,
        /// How far into it the run starts, s.
        start_s: f64,
    },
}

/// Body angular velocity of `Rz(yaw)·Ry(pitch)·Rx(roll)` from the Euler
/// angles and their rates.
fn euler_zyx_body_rate(roll: Jet, pitch: Jet, yaw: Jet) -> Vector3<f64> {
    let (sr, cr) = roll.v.sin_cos();
    let (sp, cp) = pitch.v.sin_cos();
    Vector3::new(
        roll.d1 - yaw.d1 * sp,
        pitch.d1 * cr + yaw.d1 * cp * sr,
        -pitch.d1 * sr + yaw.d1 * cp * cr,
    )
}

impl Motion {
    /// The state at time `t` (seconds since the start).
    pub fn eval(&self, t: f64) -> Kinematics {
        match self {
            Motion::Spline(s) => s.eval(t),
            Motion::Late { motion, start_s } => motion.eval(t + start_s),
            Motion::Analytic { kind, base } => {
                let zero = Jet::constant(0.0);
                let (pos, euler) = match kind {
                    AnalyticKind::Circle => {
                        let s = ramped_distance(t, CIRCLE_STILL_S, CIRCLE_RAMP_S, CIRCLE_SPEED_M_S);
                        let th = s.scale(1.0 / CIRCLE_RADIUS_M);
                        let x = th.cos().scale(CIRCLE_RADIUS_M);
                        let y = th.sin().scale(CIRCLE_RADIUS_M);
                        let yaw = th + Jet::constant(std::f64::consts::FRAC_PI_2);
                        (
                            [x, y, Jet::constant(CIRCLE_IMU_HEIGHT_M)],
                            [zero, zero, yaw],
                        )
                    }
                    AnalyticKind::Generic | AnalyticKind::Planar | AnalyticKind::Rotation => {
                        let e = smoothstep7(t, WAVE_STILL_S, WAVE_RAMP_S);
                        let w = |terms: &[(f64, f64, f64)]| sines(terms, t) * e;
                        let pos = match kind {
                            AnalyticKind::Rotation => [zero; 3],
                            AnalyticKind::Planar => [w(&GEN_X), w(&GEN_Y), zero],
                            _ => [w(&GEN_X), w(&GEN_Y), w(&GEN_Z)],
                        };
                        let euler = match kind {
                            AnalyticKind::Planar => [zero, zero, w(&GEN_YAW)],
                            _ => [w(&GEN_ROLL), w(&GEN_PITCH), w(&GEN_YAW)],
                        };
                        (pos, euler)
                    }
                    AnalyticKind::Cruise => (
                        [
                            Jet {
                                v: CRUISE_SPEED_M_S * t,
                                d1: CRUISE_SPEED_M_S,
                                d2: 0.0,
                                d3: 0.0,
                            },
                            zero,
                            zero,
                        ],
                        [zero; 3],
                    ),
                    AnalyticKind::Still => ([zero; 3], [zero; 3]),
                };
                let [roll, pitch, yaw] = euler;
                let e = UnitQuaternion::from_euler_angles(roll.v, pitch.v, yaw.v);
                let w_e = euler_zyx_body_rate(roll, pitch, yaw);
                Kinematics {
                    position: Vector3::new(pos[0].v, pos[1].v, pos[2].v),
                    velocity: Vector3::new(pos[0].d1, pos[1].d1, pos[2].d1),
                    acceleration: Vector3::new(pos[0].d2, pos[1].d2, pos[2].d2),
                    jerk: Vector3::new(pos[0].d3, pos[1].d3, pos[2].d3),
                    rotation: e * base,
                    angular_velocity_body: base.inverse() * w_e,
                }
            }
        }
    }

    /// The longest time this motion is defined for (`None`: forever).
    pub fn max_duration_s(&self) -> Option<f64> {
        match self {
            Motion::Spline(s) => Some(s.duration_s()),
            Motion::Late { motion, start_s } => motion.max_duration_s().map(|d| d - start_s),
            Motion::Analytic { .. } => None,
        }
    }
}

/// The attitude that makes a camera mounted with `body_from_camera`
/// look along world +x with the image's "down" along world −z.
pub fn attitude_looking_along_x(body_from_camera: &UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    // Columns: camera x (image right) = −y_w, camera y (down) = −z_w,
    // camera z (optical axis) = +x_w.
    let world_from_camera = Matrix3::new(0.0, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, -1.0, 0.0);
    let wc = UnitQuaternion::from_matrix(&world_from_camera);
    wc * body_from_camera.inverse()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn kinds() -> Vec<Motion> {
        let base = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0);
        [
            AnalyticKind::Circle,
            AnalyticKind::Generic,
            AnalyticKind::Planar,
            AnalyticKind::Cruise,
            AnalyticKind::Rotation,
            AnalyticKind::Still,
        ]
        .into_iter()
        .map(|kind| Motion::Analytic { kind, base })
        .collect()
    }

    #[test]
    fn angular_velocity_matches_the_rotation_derivative() {
        let h = 1e-5;
        for m in kinds() {
            for t in [0.5, 1.7, 2.5, 7.3, 12.0, 33.3] {
                let k = m.eval(t);
                let (a, b) = (m.eval(t - h).rotation, m.eval(t + h).rotation);
                let fd = (a.inverse() * b).scaled_axis() / (2.0 * h);
                assert!(
                    (fd - k.angular_velocity_body).norm() < 1e-7,
                    "{m:?} t={t}: {fd} vs {}",
                    k.angular_velocity_body
                );
                let vfd = (m.eval(t + h).position - m.eval(t - h).position) / (2.0 * h);
                assert!((vfd - k.velocity).norm() < 1e-7);
                let afd = (m.eval(t + h).velocity - m.eval(t - h).velocity) / (2.0 * h);
                assert!((afd - k.acceleration).norm() < 1e-6);
                let jfd = (m.eval(t + h).acceleration - m.eval(t - h).acceleration) / (2.0 * h);
                assert!((jfd - k.jerk).norm() < 1e-5);
            }
        }
    }

    #[test]
    fn circle_reaches_ten_kmh_on_a_ten_metre_circle() {
        let m = &kinds()[0];
        let k0 = m.eval(0.0);
        assert_eq!(k0.velocity.norm(), 0.0);
        let k = m.eval(30.0);
        assert!((k.velocity.norm() - CIRCLE_SPEED_M_S).abs() < 1e-12);
        let r = (k.position.xy()).norm();
        assert!((r - CIRCLE_RADIUS_M).abs() < 1e-9);
    }

    #[test]
    fn looking_along_x_puts_the_optical_axis_on_x() {
        let bc = UnitQuaternion::from_euler_angles(0.1, 0.7, -1.2);
        let wb = attitude_looking_along_x(&bc);
        let axis = wb * bc * Vector3::z();
        assert!((axis - Vector3::x()).norm() < 1e-12);
        let down = wb * bc * Vector3::y();
        assert!((down + Vector3::z()).norm() < 1e-12);
    }
}
