//! # isfm-estimator: the filter on the bus
//!
//! The estimator service ([`service`]): IMU samples and feature frames from
//! the bus, put back in time order, through the [`isfm_filter::Filter`];
//! the state, the calibration and the service's health back onto the bus.
//! Its command line and `[estimator]` options are [`cli`]; the pace of
//! its inputs (what it does with a slow reader) is `pace`; a stamp far
//! from the IMU's clock is judged in [`clock`], a restart resumed in
//! [`resume`]. The filter itself is the `isfm-filter` crate.
#![deny(missing_docs)]

pub mod cli;
pub mod clock;
mod pace;
mod priors;
pub mod reorder;
pub mod resume;
pub mod service;
pub mod settings;

pub use priors::camera_priors;
pub use settings::{ConfigArgs, Settings};
