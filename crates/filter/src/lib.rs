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
#![deny(missing_docs)]

pub mod config;
mod dense;
pub mod filter;
pub mod handeye;
pub mod model;
pub mod predictor;
pub mod roughness;
pub mod runner;
pub mod so3;
pub mod stillness;

pub use config::{CameraPrior, FilterConfig, GravityPrior};
pub use filter::{CameraUpdateReport, Filter, FilterStats};
