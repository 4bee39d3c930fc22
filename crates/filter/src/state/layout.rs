//! Which error-state index is which state.
//!
//! `n = 30 + 6·cameras + 1 + 6·clones + 3·points`:
//!
//! | index | state | model |
//! | --- | --- | --- |
//! | 0  | δθ, body rotation (right perturbation) | `R ← R·Exp(ω dt + ½ w dt²)` |
//! | 3  | T, position in W | `T ← T + v dt + ½α dt² + ⅙ξ dt³` |
//! | 6  | v, velocity in W | `v ← v + α dt + ½ξ dt²` |
//! | 9  | ω, angular velocity in B | `ω ← ω + w dt` |
//! | 12 | w, angular acceleration in B | random walk |
//! | 15 | α, acceleration in W | `α ← α + ξ dt` |
//! | 18 | ξ, jerk in W | random walk (its density measured: [`crate::roughness`]) |
//! | 21 | γ, gravity in W | constant, `‖γ‖` pseudo-measured |
//! | 24 | gyro bias | random walk |
//! | 27 | accelerometer bias | random walk |
//! | 30 + 6k | camera k mounting: δφ (right perturbation), T_bc | constant (random walk) |
//! | 30 + 6K | the camera-IMU time offset t_d, s | constant |
//! | 31 + 6K + 6c | pose clone c: δθ, T | constant |
//! | 31 + 6K + 6C + 3i | point i: y0 (2), log-depth ρ | constant |
//!
//! The first [`CORE`] are the core (what the IMU moves and measures); the
//! rest are passive. The offsets of the passive blocks depend on how many
//! cameras and clones there are: the state computes them.

/// Body rotation error δθ (right perturbation, body frame).
pub const TH: usize = 0;
/// Position in the world.
pub const POS: usize = 3;
/// Velocity in the world.
pub const VEL: usize = 6;
/// Angular velocity in the body.
pub const OMEGA: usize = 9;
/// Angular acceleration in the body.
pub const ANG_ACC: usize = 12;
/// Acceleration in the world.
pub const ACC: usize = 15;
/// Jerk in the world.
pub const JERK: usize = 18;
/// Gravity in the world.
pub const GRAV: usize = 21;
/// Gyroscope bias.
pub const BG: usize = 24;
/// Accelerometer bias.
pub const BA: usize = 27;
/// Size of the motion, gravity and bias part of the error state.
pub const CORE: usize = 30;
/// Error states per camera mounting: δφ, then the translation.
pub const MOUNT: usize = 6;
/// Error states of the time offset (one for the rig).
pub const TIME_OFFSET: usize = 1;
/// Error states per pose clone: δθ, then the position.
pub const CLONE: usize = 6;
/// Error states per point: y0 (2), then the log-depth.
pub const POINT: usize = 3;

/// The states a point's observation depends on besides the point: the
/// body pose (6), the camera's mounting (6) and the time offset (1).
pub const POSE_MOUNT: usize = 13;

/// A perturbation of the pose, a mounting and the time offset, in the
/// order of [`POSE_MOUNT`]'s states.
pub type PoseMountDx = [f64; POSE_MOUNT];

/// [`PoseMountDx`] and a clone's pose (6) after it.
pub type CloneDx = [f64; POSE_MOUNT + CLONE];
