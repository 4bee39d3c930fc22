//! The true state of the body at one instant, as every motion (analytic
//! scenario or spline through a recorded trajectory) gives it.

use nalgebra::{UnitQuaternion, Vector3};

/// The true state of the body at one instant.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Kinematics {
    /// Position of the IMU in the world, m.
    pub position: Vector3<f64>,
    /// Velocity, world frame, m/s.
    pub velocity: Vector3<f64>,
    /// Acceleration, world frame, m/s² (gravity not included).
    pub acceleration: Vector3<f64>,
    /// Jerk, world frame, m/s³.
    pub jerk: Vector3<f64>,
    /// `world_from_body` rotation.
    pub rotation: UnitQuaternion<f64>,
    /// Angular velocity of the body, body frame, rad/s.
    pub angular_velocity_body: Vector3<f64>,
}
