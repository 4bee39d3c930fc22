//! Running accuracy metrics.
//!
//! Published by the validator on [`crate::topics::metrics`] while it
//! compares the state against ground truth. Subscribed by the logger and by
//! operators.

use serde::{Deserialize, Serialize};

/// Errors of the estimate against ground truth, over the run so far.
/// A field is `None` where there is nothing to compare yet.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Sensor-clock time of the newest state compared, ns.
    pub stamp_ns: i64,
    /// State/ground-truth pairs so far.
    pub pairs: u64,
    /// ATE: RMSE of position after SE(3) (Umeyama) alignment, m.
    pub ate_rmse_m: Option<f64>,
    /// RMSE of orientation after the same alignment, degrees.
    pub ate_rot_deg: Option<f64>,
    /// Position error now, in the estimator's world (no alignment), m.
    pub position_error_m: Option<f64>,
    /// Mean normalised estimation error squared of position (3 is ideal).
    pub nees_pos: Option<f64>,
    /// Mean NEES of orientation (3 is ideal).
    pub nees_rot: Option<f64>,
    /// Camera 0's mounting rotation error now, degrees.
    pub calib_rot_err_deg: Option<f64>,
    /// Camera 0's mounting translation error now, m.
    pub calib_trans_err_m: Option<f64>,
    /// Angle between estimated and true gravity now, degrees.
    pub gravity_dir_err_deg: Option<f64>,
}

impl crate::Message for Metrics {
    const KIND: crate::MessageKind = crate::MessageKind::Metrics;
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }
}
