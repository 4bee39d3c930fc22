//! A bias that moved: the mean of the images' corrections over a window.
//!
//! The biases are random walks whose density comes from a datasheet or
//! an Allan plot, and their covariance shrinks to what that density lets
//! them move. A bias that jumps (a shock, a temperature step) or wanders
//! faster than the density says is then learnt again at the density's
//! pace: the images pull the pose back every frame, while the bias they
//! keep pulling on moves a little each time, for many seconds
//! (`docs/experiments.md`, "A bias that moved").
//!
//! Each camera update's correction of a bias is, under the filter's model,
//! zero-mean with the covariance the update took from the bias (`P⁻ − P⁺`),
//! and the corrections of successive updates are uncorrelated. Over a
//! window, their sum `s` against the sum `C` of those covariances is a χ²
//! with three degrees of freedom. On real data it is not: a model that
//! fits the sensor only in part (a gyro's scale factor, a rolling shutter)
//! leaves the filter's corrections over-confident by a factor that holds
//! over the run, so the bar is raised by the median of the recent windows'
//! statistics over χ²'s (never lowered), as the camera update's gate is by
//! its consensus. When a window's statistic is beyond that bar in two
//! windows in a row, the same way, the bias has moved by more than its
//! model says, in the direction of `s`: its covariance is widened by
//! `s·sᵀ` (what it moved in the window, along where it moved), so that the
//! next window's updates move it faster. A bias that has jumped is widened
//! window after window until its corrections are white again; one that
//! wanders faster than its model gets the random walk the images say it
//! has.

use crate::adaptation::{median, CHI2_3_MEDIAN};
use crate::filter::Filter;
use crate::state::layout::{BA, BG, CORE};
use nalgebra::{DVector, Matrix3, SMatrix, Vector3};

/// The cosine above which two windows' sums point the same way.
const SAME_WAY: f64 = 0.7;
/// Windows whose statistics say how consistent the filter is on this data.
const HISTORY: usize = 40;
/// Windows of history before their median counts.
const MIN_HISTORY: usize = 8;

/// The biases' corrections by the images over one window.
#[derive(Clone, Debug, Default)]
struct Window {
    /// The first update of the window, ns.
    since_ns: Option<i64>,
    /// The sums of the gyro's and the accelerometer's bias corrections.
    sums: [Vector3<f64>; 2],
    /// The sums of what each update took from their covariances.
    taken: [Matrix3<f64>; 2],
}

/// The drift test's state: the current window and what the past ones
/// leave to it.
#[derive(Clone, Debug, Default)]
pub(crate) struct DriftWindow {
    /// The window being summed.
    window: Window,
    /// The last window's sum of each bias's corrections, when it failed
    /// the test.
    failed: [Option<Vector3<f64>>; 2],
    /// The statistics of the last [`HISTORY`] windows, for each bias.
    history: [std::collections::VecDeque<f64>; 2],
}

impl Filter {
    /// Records a camera update's correction `dx`, given the core
    /// covariance `before` it; at the end of a window, widens each bias
    /// that moved by more than its covariance allowed.
    pub(crate) fn note_correction(&mut self, dx: &DVector<f64>, before: &SMatrix<f64, CORE, CORE>) {
        let a = &self.cfg.adapt;
        let (length, bar) = (a.bias_drift_window_s, a.bias_drift_chi2);
        if length <= 0.0 {
            return;
        }
        let now = self.stamp_ns;
        let after = self.state.cov.core();
        let w = &mut self.drift.window;
        for (b, at) in [BG, BA].into_iter().enumerate() {
            w.sums[b] += Vector3::new(dx[at], dx[at + 1], dx[at + 2]);
            w.taken[b] += before.fixed_view::<3, 3>(at, at) - after.fixed_view::<3, 3>(at, at);
        }
        let since = *w.since_ns.get_or_insert(now);
        if ((now - since) as f64) * 1e-9 < length {
            return;
        }
        let done = std::mem::take(w);
        let d = &mut self.drift;
        for (b, at) in [BG, BA].into_iter().enumerate() {
            let s = done.sums[b];
            // A window that took nothing from the bias says nothing of it.
            let Some(z) = done.taken[b]
                .try_inverse()
                .map(|inv| (s.transpose() * inv * s)[(0, 0)])
                .filter(|z| z.is_finite())
            else {
                continue;
            };
            let past = &mut d.history[b];
            let usual = if past.len() >= MIN_HISTORY {
                let mut v: Vec<f64> = past.iter().copied().collect();
                median(&mut v).map_or(1.0, |m| (m / CHI2_3_MEDIAN).max(1.0))
            } else {
                1.0
            };
            if past.len() == HISTORY {
                past.pop_front();
            }
            past.push_back(z);
            let failed = z > bar * usual;
            // Twice in a row, the same way: one window's excursion can be
            // a manoeuvre the model fits badly; a bias that moved keeps
            // moving where it went.
            let again = d.failed[b].is_some_and(|p| p.dot(&s) > SAME_WAY * p.norm() * s.norm());
            if failed && again {
                self.state.cov.widen_core_block(at, &(s * s.transpose()));
                self.stats.bias_drifts += 1;
            }
            d.failed[b] = failed.then_some(s);
        }
    }
}
