//! # isfm-offline: the filter driven from memory, and how it did
//!
//! The one harness behind `isfm run` (a dataset), `isfm montecarlo`
//! (seeded simulations), `isfm demo`'s outputs and the end-to-end tests of
//! the filter: the same [`isfm_filter::Filter`] as the estimator service,
//! fed in time order ([`isfm_filter::runner::replay`]), with the truth
//! where there is one.
//!
//! - [`input`]: a [`RunInput`] from a dataset or a simulation;
//! - [`mod@run`]: one run over a [`RunInput`], its [`run::Summary`]
//!   (ATE as `evo_ape -a` gives it, NEES, calibration and gravity errors,
//!   timing) and its trajectories;
//! - [`montecarlo`]: many seeds of a simulated scenario, and the
//!   statistics of their summaries;
//! - [`outputs`]: the files of a run (`trajectory.tum`, `calibration.yaml`,
//!   `states.csv`, `consistency.csv`, `summary.json`).
#![deny(missing_docs)]

pub mod input;
pub mod montecarlo;
pub mod outputs;
pub mod run;
pub mod tracking;
mod truth;

pub use input::RunInput;
pub use run::{run, RunOptions, RunResult, Summary};
