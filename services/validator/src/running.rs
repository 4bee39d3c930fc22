//! Metrics of a live run: state estimates against ground truth as both
//! stream in.
//!
//! ## Pairing
//!
//! The two streams arrive at different rates and, over a bus, not in step:
//! a state may arrive before the ground truth that brackets it, or after.
//! Ground truth is buffered (sorted, whatever order it arrives in) and each
//! state is paired with the ground truth *interpolated to the state's stamp*
//! (linear in position, slerp in rotation) from the two samples around it,
//! provided they are at most [`RunningConfig::max_gt_gap_ns`] apart. A state
//! waits (in a bounded queue) until such a pair has arrived, or until the
//! ground truth has moved [`RunningConfig::gt_latency_ns`] past it without
//! one (the state lies before the ground truth, or in a gap): it is then
//! counted as unpaired and dropped.
//!
//! ## Frames
//!
//! The estimator's world is the IMU frame at its start (`R(0) = I`,
//! `T(0) = 0`), the ground truth's is the simulator's or the motion-capture
//! system's. They are related by `world_from_estimator_world =
//! T_gt · T_est⁻¹` taken at the *first* pair (the earliest state that
//! could be paired: later states wait until it is): at the filter's start
//! `T_est = I`, so this is the true relation and every later error is the
//! estimator's own drift, with no alignment that could hide it. This is
//! what [`Metrics::position_error_m`], the NEES and the gravity error use.
//! (Should the validator join a run late, the relation absorbs the drift
//! accumulated until then; the errors are then relative to that moment.)
//!
//! [`Metrics::ate_rmse_m`] is, as the `Metrics` contract says, the ATE after
//! an SE(3) Umeyama alignment over all pairs so far, like `evo_ape -a`. It
//! is kept exactly in O(1) per pair from running sums (centroids and the
//! cross-covariance), since the minimal residual of Umeyama's problem is
//! `S_xx + S_yy − 2 tr(D S)`. The orientation RMSE under that alignment
//! needs every orientation again, so it is computed over a stored sample of
//! pairs, at most one per [`RunningConfig::rotation_sample_ns`].
//!
//! ## Resuming
//!
//! A restarted validator has none of the above: nothing on the bus holds
//! the ground truth of the run's start, so the relation it would take at
//! its own first pair absorbs the drift so far, and its NEES would then
//! measure the error since the restart against the covariance of the
//! whole run, reading far below the run's own (the figures:
//! docs/experiments.md). [`RunningMetrics::checkpoint`] is what a new
//! process needs to go on as if it had not stopped: the relation of the two
//! worlds and every running sum, O(1) in the run's length.
//! [`RunningMetrics::resume`] takes it back; what is not in it is the
//! stored sample of orientations, so that after a resume the orientation
//! RMSE is over the pairs since (under the alignment of all of them).
//! Pairs made between the last checkpoint and the kill, and states
//! published while no validator ran, are in no sum.
//!
//! ## Consistency
//!
//! NEES of position and orientation use the state's covariance blocks at
//! [`cov_index::POSITION`] and [`cov_index::ROTATION`] with the errors of
//! [`pose_error`] (rotation as a right perturbation in the body frame).
//! States whose block is not positive definite (the very first, with a
//! zero covariance, say) are skipped and counted.

use crate::align::umeyama_core;
use crate::consistency::{
    block_nees, calib_errors, gravity_dir_err_deg, pose_error, rotation_angle_rad,
};
use isfm_proto::state::cov_index;
use isfm_proto::{GroundTruth, Metrics, StateEstimate};
use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;

/// Settings of [`RunningMetrics`].
#[derive(Clone, Debug, PartialEq)]
pub struct RunningConfig {
    /// Reference camera mountings, `body_from_camera` (EuRoC's `T_BS`),
    /// indexed by camera; empty if there is no reference.
    pub reference_body_from_camera: Vec<Isometry3<f64>>,
    /// The largest gap between two ground-truth samples that is
    /// interpolated across, ns.
    pub max_gt_gap_ns: i64,
    /// How far behind the newest paired state ground truth is kept, ns
    /// (states arriving later than this are skipped).
    pub gt_history_ns: i64,
    /// How long, in ground-truth time past its stamp, a state waits for the
    /// ground truth around it, ns: the bound on how far the ground-truth
    /// stream may arrive out of its own order.
    pub gt_latency_ns: i64,
    /// The most states held waiting for their ground truth.
    pub max_pending_states: usize,
    /// At most one pair per this interval is stored for the orientation
    /// RMSE, ns (bounds memory on long runs: 20 Hz is 3 MB an hour).
    pub rotation_sample_ns: i64,
}

impl Default for RunningConfig {
    fn default() -> Self {
        RunningConfig {
            reference_body_from_camera: Vec::new(),
            max_gt_gap_ns: 100_000_000,
            gt_history_ns: 2_000_000_000,
            gt_latency_ns: 500_000_000,
            max_pending_states: 10_000,
            rotation_sample_ns: 50_000_000,
        }
    }
}

/// Counts of what [`RunningMetrics`] could not use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct RunningCounters {
    /// States paired with ground truth.
    pub pairs: u64,
    /// States with no ground truth around their stamp (before the buffer,
    /// in a gap, or pushed out of the waiting queue).
    pub unpaired_states: u64,
    /// States or ground truth with a non-finite or degenerate pose.
    pub invalid: u64,
    /// Pairs whose position block was not positive definite.
    pub nees_pos_skipped: u64,
    /// Pairs whose rotation block was not positive definite.
    pub nees_rot_skipped: u64,
}

#[derive(Clone, Copy, Debug)]
struct GtSample {
    stamp_ns: i64,
    world_from_body: Isometry3<f64>,
    gravity: Vector3<f64>,
}

/// Running sums for the position ATE under Umeyama SE(3) alignment,
/// updated with Welford's method so that large coordinates do not cancel.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
struct AlignedAte {
    n: f64,
    mean_est: Vector3<f64>,
    mean_gt: Vector3<f64>,
    /// `Σ (y − ȳ)(x − x̄)ᵀ`, y ground truth, x estimate.
    co: Matrix3<f64>,
    s_est: f64,
    s_gt: f64,
}

impl AlignedAte {
    fn new() -> AlignedAte {
        AlignedAte {
            n: 0.0,
            mean_est: Vector3::zeros(),
            mean_gt: Vector3::zeros(),
            co: Matrix3::zeros(),
            s_est: 0.0,
            s_gt: 0.0,
        }
    }

    fn push(&mut self, x: &Vector3<f64>, y: &Vector3<f64>) {
        self.n += 1.0;
        let dx = x - self.mean_est;
        let dy = y - self.mean_gt;
        self.mean_est += dx / self.n;
        self.mean_gt += dy / self.n;
        self.co += (y - self.mean_gt) * dx.transpose();
        self.s_est += dx.dot(&(x - self.mean_est));
        self.s_gt += dy.dot(&(y - self.mean_gt));
    }

    /// `(rmse, rotation)`: the RMSE is defined even when the rotation is not
    /// (all points on a line), the rotation then `None`.
    fn solve(&self) -> Option<(f64, Option<Rotation3<f64>>)> {
        if self.n < 1.0 {
            return None;
        }
        let core = umeyama_core(&(self.co / self.n))?;
        let sse = (self.s_est + self.s_gt - 2.0 * self.n * core.trace_ds).max(0.0);
        let rot = (!core.degenerate).then(|| Rotation3::from_matrix_unchecked(core.rotation));
        Some(((sse / self.n).sqrt(), rot))
    }
}

/// The running mean of a NEES, and how many samples had no usable
/// covariance.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
struct MeanNees {
    sum: f64,
    count: u64,
    skipped: u64,
}

impl MeanNees {
    fn add(&mut self, nees: Option<f64>) {
        match nees {
            Some(v) => {
                self.sum += v;
                self.count += 1;
            }
            None => self.skipped += 1,
        }
    }

    fn mean(&self) -> Option<f64> {
        (self.count > 0).then(|| self.sum / self.count as f64)
    }
}

/// One stored pair for the aligned orientation error.
#[derive(Clone, Copy, Debug)]
struct RotSample {
    est: UnitQuaternion<f64>,
    gt: UnitQuaternion<f64>,
}

/// Accuracy and consistency of a live state stream against ground truth;
/// see the module documentation.
#[derive(Clone, Debug)]
pub struct RunningMetrics {
    config: RunningConfig,
    gt: VecDeque<GtSample>,
    /// Waiting states, sorted by stamp, with their decoded pose.
    pending: VecDeque<(StateEstimate, Isometry3<f64>)>,
    world_from_estimator_world: Option<Isometry3<f64>>,
    counters: RunningCounters,
    newest_stamp_ns: Option<i64>,
    unaligned_sse: f64,
    aligned: AlignedAte,
    rot_samples: Vec<RotSample>,
    last_rot_sample_ns: Option<i64>,
    nees_pos: MeanNees,
    nees_rot: MeanNees,
    last_position_error_m: Option<f64>,
    last_calib: Option<(f64, f64)>,
    last_gravity_err_deg: Option<f64>,
}

/// What a restarted validator goes on from ([`RunningMetrics::checkpoint`]);
/// see the module documentation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The stamp of the newest state paired, ns.
    pub newest_stamp_ns: i64,
    /// The relation of the two worlds, taken at the run's first pair.
    pub world_from_estimator_world: Isometry3<f64>,
    counters: RunningCounters,
    unaligned_sse: f64,
    aligned: AlignedAte,
    nees_pos: MeanNees,
    nees_rot: MeanNees,
    last_position_error_m: Option<f64>,
    last_calib: Option<(f64, f64)>,
    last_gravity_err_deg: Option<f64>,
}

impl Checkpoint {
    /// The pairs its sums are of.
    pub fn pairs(&self) -> u64 {
        self.counters.pairs
    }

    /// Whether every figure in it is one a run could have produced (a
    /// file read back is outside input).
    pub fn is_plausible(&self) -> bool {
        let w = &self.world_from_estimator_world;
        let q = w.rotation.quaternion();
        let finite = |xs: &[f64]| xs.iter().all(|x| x.is_finite());
        let opt = |x: Option<f64>| x.is_none_or(|v| v.is_finite() && v >= 0.0);
        let a = &self.aligned;
        let nees_ok = |m: &MeanNees| m.sum.is_finite() && m.sum >= 0.0;
        finite(w.translation.vector.as_slice())
            && finite(q.coords.as_slice())
            && (q.norm() - 1.0).abs() < 1e-6
            && self.counters.pairs > 0
            && a.n.is_finite()
            && a.n >= 1.0
            && finite(a.mean_est.as_slice())
            && finite(a.mean_gt.as_slice())
            && finite(a.co.as_slice())
            && finite(&[a.s_est, a.s_gt, self.unaligned_sse])
            && a.s_est >= 0.0
            && a.s_gt >= 0.0
            && self.unaligned_sse >= 0.0
            && nees_ok(&self.nees_pos)
            && nees_ok(&self.nees_rot)
            && opt(self.last_position_error_m)
            && opt(self.last_gravity_err_deg)
            && opt(self.last_calib.map(|c| c.0))
            && opt(self.last_calib.map(|c| c.1))
    }
}

impl RunningMetrics {
    /// What a new process needs to go on with these metrics, once the
    /// first pair is made.
    pub fn checkpoint(&self) -> Option<Checkpoint> {
        Some(Checkpoint {
            newest_stamp_ns: self.newest_stamp_ns?,
            world_from_estimator_world: self.world_from_estimator_world?,
            counters: self.counters(),
            unaligned_sse: self.unaligned_sse,
            aligned: self.aligned,
            nees_pos: self.nees_pos,
            nees_rot: self.nees_rot,
            last_position_error_m: self.last_position_error_m,
            last_calib: self.last_calib,
            last_gravity_err_deg: self.last_gravity_err_deg,
        })
    }

    /// Metrics that go on from `checkpoint`, with `config`: the states
    /// that come next are compared in the checkpoint's relation of the
    /// two worlds, and added to its sums.
    pub fn resume(config: RunningConfig, checkpoint: &Checkpoint) -> RunningMetrics {
        let c = checkpoint;
        let mut m = RunningMetrics::new(config);
        let w = &c.world_from_estimator_world;
        m.world_from_estimator_world = Some(Isometry3::from_parts(
            w.translation,
            UnitQuaternion::new_normalize(*w.rotation.quaternion()),
        ));
        m.newest_stamp_ns = Some(c.newest_stamp_ns);
        m.counters = c.counters;
        m.unaligned_sse = c.unaligned_sse;
        m.aligned = c.aligned;
        m.nees_pos = c.nees_pos;
        m.nees_rot = c.nees_rot;
        m.last_position_error_m = c.last_position_error_m;
        m.last_calib = c.last_calib;
        m.last_gravity_err_deg = c.last_gravity_err_deg;
        m
    }

    /// Nothing compared yet.
    pub fn new(config: RunningConfig) -> RunningMetrics {
        RunningMetrics {
            config,
            gt: VecDeque::new(),
            pending: VecDeque::new(),
            world_from_estimator_world: None,
            counters: RunningCounters::default(),
            newest_stamp_ns: None,
            unaligned_sse: 0.0,
            aligned: AlignedAte::new(),
            rot_samples: Vec::new(),
            last_rot_sample_ns: None,
            nees_pos: MeanNees::default(),
            nees_rot: MeanNees::default(),
            last_position_error_m: None,
            last_calib: None,
            last_gravity_err_deg: None,
        }
    }

    /// What could not be used so far.
    pub fn counters(&self) -> RunningCounters {
        RunningCounters {
            nees_pos_skipped: self.nees_pos.skipped,
            nees_rot_skipped: self.nees_rot.skipped,
            ..self.counters
        }
    }

    /// The relation of the two worlds, once the first pair is made.
    pub fn world_from_estimator_world(&self) -> Option<Isometry3<f64>> {
        self.world_from_estimator_world
    }

    /// RMSE of the position error in the estimator's world, without any
    /// alignment beyond the first-pair relation, m.
    pub fn unaligned_rmse_m(&self) -> Option<f64> {
        (self.counters.pairs > 0).then(|| (self.unaligned_sse / self.counters.pairs as f64).sqrt())
    }

    /// States waiting for ground truth.
    pub fn pending_states(&self) -> usize {
        self.pending.len()
    }

    /// Adds a ground-truth sample (any order) and pairs the states it
    /// completes.
    pub fn push_ground_truth(&mut self, gt: &GroundTruth) {
        let Some(pose) = gt.world_from_body.to_nalgebra() else {
            self.counters.invalid += 1;
            return;
        };
        let sample = GtSample {
            stamp_ns: gt.stamp_ns,
            world_from_body: pose,
            gravity: Vector3::from(gt.gravity_world_m_s2),
        };
        let at = self.gt.partition_point(|g| g.stamp_ns < gt.stamp_ns);
        match self.gt.get(at) {
            // A repeated stamp: the newer message wins.
            Some(g) if g.stamp_ns == gt.stamp_ns => self.gt[at] = sample,
            _ => self.gt.insert(at, sample),
        }
        self.drain_pending();
    }

    /// Adds a state estimate: paired as soon as the ground truth around its
    /// stamp is there (perhaps now), counted as unpaired if it never comes.
    pub fn push_state(&mut self, state: &StateEstimate) {
        let Some(pose) = state.world_from_body.to_nalgebra() else {
            self.counters.invalid += 1;
            return;
        };
        let at = self
            .pending
            .partition_point(|(s, _)| s.stamp_ns <= state.stamp_ns);
        self.pending.insert(at, (state.clone(), pose));
        while self.pending.len() > self.config.max_pending_states {
            self.pending.pop_front();
            self.counters.unpaired_states += 1;
        }
        self.drain_pending();
    }

    /// Pairs the waiting states that the ground truth now brackets and
    /// gives up on those it has passed by more than the latency bound.
    fn drain_pending(&mut self) {
        let Some(newest_gt) = self.gt.back().map(|g| g.stamp_ns) else {
            return;
        };
        let mut i = 0;
        // Sorted by stamp: those past the newest ground truth must wait.
        while i < self.pending.len() && self.pending[i].0.stamp_ns <= newest_gt {
            // The first pair fixes the relation of the two worlds, so it
            // must be the earliest state, not merely the first whose ground
            // truth is complete: until then only the oldest may pair.
            if self.world_from_estimator_world.is_none() && i > 0 {
                break;
            }
            let stamp = self.pending[i].0.stamp_ns;
            if let Some(gt) = self.gt_at(stamp) {
                if let Some((state, pose)) = self.pending.remove(i) {
                    self.pair(&state, &pose, &gt);
                }
            } else if newest_gt.saturating_sub(stamp) > self.config.gt_latency_ns {
                self.pending.remove(i);
                self.counters.unpaired_states += 1;
            } else {
                i += 1;
            }
        }
    }

    /// Ground truth at `stamp_ns`, interpolated between its neighbours.
    fn gt_at(&self, stamp_ns: i64) -> Option<GtSample> {
        let i = self.gt.partition_point(|g| g.stamp_ns < stamp_ns);
        let after = self.gt.get(i)?;
        if after.stamp_ns == stamp_ns {
            return Some(*after);
        }
        let before = self.gt.get(i.checked_sub(1)?)?;
        let gap = after.stamp_ns - before.stamp_ns;
        if gap > self.config.max_gt_gap_ns {
            return None;
        }
        let f = (stamp_ns - before.stamp_ns) as f64 / gap as f64;
        let (a, b) = (&before.world_from_body, &after.world_from_body);
        let rotation = a
            .rotation
            .try_slerp(&b.rotation, f, 1e-12)
            .unwrap_or(a.rotation);
        Some(GtSample {
            stamp_ns,
            world_from_body: Isometry3::from_parts(
                Translation3::from(a.translation.vector.lerp(&b.translation.vector, f)),
                rotation,
            ),
            gravity: before.gravity.lerp(&after.gravity, f),
        })
    }

    fn pair(&mut self, state: &StateEstimate, est: &Isometry3<f64>, gt: &GtSample) {
        let est = *est;
        self.counters.pairs += 1;
        self.newest_stamp_ns = Some(
            self.newest_stamp_ns
                .map_or(state.stamp_ns, |t| t.max(state.stamp_ns)),
        );
        let w_from_e = *self
            .world_from_estimator_world
            .get_or_insert_with(|| gt.world_from_body * est.inverse());

        // Errors in the estimator's world, where its covariance lives.
        let truth_e = w_from_e.inverse() * gt.world_from_body;
        let err = pose_error(&est, &truth_e);
        let pos_err = err.position_world_m.norm();
        self.last_position_error_m = Some(pos_err);
        self.unaligned_sse += pos_err * pos_err;

        let cov = &state.covariance;
        self.nees_pos.add(block_nees(
            cov,
            cov_index::POSITION,
            err.position_world_m.as_slice(),
        ));
        self.nees_rot.add(block_nees(
            cov,
            cov_index::ROTATION,
            err.rotation_body_rad.as_slice(),
        ));

        // The aligned ATE compares in the ground truth's world, as evo does.
        self.aligned.push(
            &est.translation.vector,
            &gt.world_from_body.translation.vector,
        );
        if self
            .last_rot_sample_ns
            .is_none_or(|t| (state.stamp_ns - t).abs() >= self.config.rotation_sample_ns)
        {
            self.last_rot_sample_ns = Some(state.stamp_ns);
            self.rot_samples.push(RotSample {
                est: est.rotation,
                gt: gt.world_from_body.rotation,
            });
        }

        if let Some((cam, reference)) = state.cameras.iter().find(|c| c.camera == 0).and_then(|c| {
            Some((
                c.body_from_camera.to_nalgebra()?,
                self.config.reference_body_from_camera.first()?,
            ))
        }) {
            self.last_calib = Some(calib_errors(&cam, reference));
        }
        let g_true_e = w_from_e.rotation.inverse() * gt.gravity;
        self.last_gravity_err_deg =
            gravity_dir_err_deg(&Vector3::from(state.gravity_world_m_s2), &g_true_e);

        self.prune(state.stamp_ns);
    }

    /// Drops ground truth too old to be needed, keeping the sample before
    /// the history window so a late state inside it can still interpolate.
    fn prune(&mut self, stamp_ns: i64) {
        let horizon = stamp_ns.saturating_sub(self.config.gt_history_ns);
        while self.gt.len() > 2 && self.gt.get(1).is_some_and(|g| g.stamp_ns < horizon) {
            self.gt.pop_front();
        }
    }

    /// The metrics so far, as published on the bus.
    pub fn metrics(&self) -> Metrics {
        let solved = self.aligned.solve();
        let rot_align = solved
            .and_then(|(_, r)| r)
            .map(|r| UnitQuaternion::from_rotation_matrix(&r));
        // With a degenerate alignment (standing still, or moving on a
        // line) fall back to the first-pair relation of the two worlds.
        let rot_align = rot_align.or(self.world_from_estimator_world.map(|w| w.rotation));
        let ate_rot_deg = rot_align.filter(|_| !self.rot_samples.is_empty()).map(|r| {
            let sse: f64 = self
                .rot_samples
                .iter()
                .map(|s| {
                    rotation_angle_rad(&((r * s.est).inverse() * s.gt))
                        .to_degrees()
                        .powi(2)
                })
                .sum();
            (sse / self.rot_samples.len() as f64).sqrt()
        });
        Metrics {
            stamp_ns: self.newest_stamp_ns.unwrap_or(0),
            pairs: self.counters.pairs,
            ate_rmse_m: solved.map(|(rmse, _)| rmse),
            ate_rot_deg,
            position_error_m: self.last_position_error_m,
            nees_pos: self.nees_pos.mean(),
            nees_rot: self.nees_rot.mean(),
            calib_rot_err_deg: self.last_calib.map(|c| c.0),
            calib_trans_err_m: self.last_calib.map(|c| c.1),
            gravity_dir_err_deg: self.last_gravity_err_deg,
        }
    }
}
