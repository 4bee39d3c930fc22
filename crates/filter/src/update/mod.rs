//! The measurement updates, one module each:
//!
//! - [`imu`]: every IMU sample, gyro and accelerometer as measurements of
//!   the motion state (the paper's eq. 4), and the norm of gravity as a
//!   pseudo-measurement;
//! - [`zero_velocity`]: `v = 0` while the body stands still;
//! - [`camera`]: the tracked features of a frame, robustly (1-point
//!   RANSAC, χ² gates, a second chance);
//! - [`window`]: the tracks that are not points in the state, through the
//!   pose clones that saw them (the multi-state-constraint update).
//!
//! The first two measure core states only and go through the compressed
//! core update; the camera and window updates go through the full EKF update of
//! [`crate::state::Covariance`].

pub mod camera;
pub mod imu;
pub mod window;
pub mod zero_velocity;

use crate::filter::Filter;
use crate::state::layout::CORE;
use nalgebra::{SMatrix, SVector};

impl Filter {
    /// A Kalman update by measurements of core states only, in the
    /// compressed form ([`crate::state::Covariance::core_update`]).
    /// Returns the innovation covariance it used; `None`, and counted, when
    /// that is singular.
    pub(crate) fn core_update<const M: usize>(
        &mut self,
        h: &SMatrix<f64, M, CORE>,
        r: &SVector<f64, M>,
        noise: &SVector<f64, M>,
    ) -> Option<SMatrix<f64, M, M>> {
        match self.state.cov.core_update(h, r, noise) {
            Some((dc, s)) => {
                self.state.inject_core(dc.as_slice());
                Some(s)
            }
            None => {
                self.stats.singular_updates += 1;
                None
            }
        }
    }
}
