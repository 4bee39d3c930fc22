//! # isfm-filter: the paper's filter
//!
//! Inertial structure from motion with autocalibration (Jones, Vedaldi,
//! Soatto): an EKF whose state holds the motion (pose on the manifold,
//! velocity, angular velocity and acceleration with random-walk
//! derivatives), gravity, the IMU biases, the camera-to-IMU mounting of each
//! camera, the points in view as first projection plus log-depth, and a
//! few past body poses (clones) that new points are triangulated from. The
//! IMU readings are measurements of that state, and so are the tracked
//! features; while the images and the IMU agree that the body stands
//! still, so is a zero velocity ([`stillness`]).
//!
//! This crate is pure math: no bus, no files, no threads. The same
//! [`Filter`] runs in the estimator service, in `isfm run` on a dataset, in
//! Monte Carlo sweeps and in the benchmarks.
//!
//! ## The parts
//!
//! | module | job |
//! | --- | --- |
//! | [`filter`] | the [`Filter`]: the order of the steps of an IMU sample and of a frame |
//! | `state` | the nominal state, the covariance and the one API that changes it, the layout |
//! | `propagation` | the random-walk motion model over one step |
//! | `update` | the IMU (+ gravity norm), zero-velocity and camera updates |
//! | `features` | tracks, triangulation, which tracks enter the state, anchors, the gauge |
//! | `clones` | the pose clones |
//! | `restart` | the motion part started over after a gap in the IMU stream |
//! | `output` | the estimate, its covariance and the status flags |
//! | [`model`] | the measurement models and their Jacobians, as pure functions |
//! | [`startup`] | what comes before the filter: hand-eye calibration of a wide prior |
//! | [`observability`] | the paper's §3 as a rank test of the filter's own linearised model |
//! | [`predictor`] | the low-latency prediction ahead of the filter (`state/fast`) |
//! | [`runner`] | feeding recorded streams in time order |
#![deny(missing_docs)]

pub mod adaptation;
pub mod clones;
pub mod config;
mod contradiction;
mod dense;
mod drift;
pub mod features;
pub mod filter;
pub mod model;
pub mod noise_bound;
mod numeric;
pub mod observability;
pub mod output;
pub mod predictor;
pub mod propagation;
mod restart;
pub mod roughness;
pub mod runner;
pub mod so3;
pub mod startup;
pub mod state;
pub mod stats;
pub mod stillness;
pub mod update;

#[cfg(test)]
mod tests;

pub use config::{CameraPrior, FilterConfig, GravityPrior};
pub use filter::Filter;
pub use state::layout::CORE;
pub use state::{MOUNT_LEVER_ARM_RELEASE_M, MOUNT_TRANSLATION_HELD_ABOVE_M};
pub use stats::{CameraUpdateReport, FilterStats};
