//! # isfm-validator: how good is the estimate?
//!
//! Accuracy and consistency metrics for isfm, offline and live:
//!
//! - [`mod@associate`]: evo's timestamp association, reproduced exactly;
//! - [`umeyama`], [`posyaw`] and [`Alignment`]: trajectory alignment;
//! - [`ate`] and [`rpe`]: `evo_ape` / `evo_rpe` figures (pinned against evo
//!   itself in `tests/evo_crosscheck.rs`);
//! - [`consistency`]: pose-error conventions, [`nees`], calibration and
//!   gravity-direction errors;
//! - [`RunningMetrics`]: the same on live state and ground-truth streams,
//!   producing [`isfm_proto::Metrics`];
//! - [`service`]: the validator service on the bus (`isfm validator`);
//! - [`cli`]: the `isfm eval` and `isfm validator` commands.
//!
//! The math does no I/O: only [`cli`] reads files and only [`service`]
//! talks to the bus.
//!
//! The reference trajectory is always the ground truth and always comes
//! first, as in `evo_ape tum REF EST`; alignment moves the estimate onto
//! it.
#![deny(missing_docs)]

pub mod align;
pub mod associate;
pub mod cli;
pub mod consistency;
pub mod running;
pub mod service;
pub mod stats;
pub mod trajectory;

pub use align::{posyaw, umeyama, AlignError, Alignment, Similarity};
pub use associate::{associate, matching_time_indices};
pub use consistency::{
    block_nees, calib_errors, gravity_dir_err_deg, nees, pose_error, rotation_error_deg, PoseError,
};
pub use running::{Checkpoint, RunningConfig, RunningCounters, RunningMetrics};
pub use service::{run, run_with_resume, ValidatorConfig, ValidatorError, ValidatorReport};
pub use stats::ErrorStats;
pub use trajectory::{ate, rpe, Associated, AteResult, EvalError, RpeDelta, RpeResult};
