//! Not believing an IMU the images contradict.
//!
//! The IMU drives the prediction, and every reading is believed within
//! its noise. A stretch of wrong readings (samples forged on the bus, a
//! driver that repeats a stale one, a bias that jumps) moves the predicted
//! pose by more than its covariance allows. Then every point's innovation
//! fails the camera update's gate, no update comes, the points are
//! dropped for their rejections and new ones are entered from the wrong
//! pose: the map comes to follow the IMU, and the filter does not come
//! back (`docs/experiments.md`, "An IMU the images contradict").
//!
//! The points that have been seen many times are the best evidence there
//! is of where the camera is. When most of them, in one frame, are far
//! outside the gate, it is the prediction that is wrong, not they: the
//! pose's covariance is widened by as much as their innovations say (the
//! attitude by twice their median angle, the position by that at their
//! median depth, the velocity back to its initial uncertainty), the frame
//! is linearised again and the update goes on against the map. The state
//! says `IMU_CONTRADICTED` until a frame passes without. When frames keep
//! contradicting it, the reading stays wrong: a bias the filter must
//! learn again, and the biases are widened by what the innovations'
//! angle and offset over the contradiction's length allow.

use crate::filter::Filter;
use crate::state::layout::{BA, BG, POS, TH, VEL};
use crate::update::camera::observation::Linearised;

/// Established points a frame must observe before their verdict counts.
const MIN_ESTABLISHED: usize = 8;
/// Contradicted frames after which the biases are widened too, and
/// agreeing frames in a row after which a contradiction is over.
const SETTLED_FRAMES: u32 = 3;

/// An open contradiction.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Contradicted {
    /// The last frame that updated before it, ns.
    since_ns: i64,
    /// Frames that contradicted the prediction since.
    frames: u32,
    /// Frames in a row that have agreed with it since the last that did
    /// not.
    agreeing: u32,
}

/// The frame's case against the prediction.
#[derive(Clone, Copy, Debug)]
struct Verdict {
    /// The established points' median innovation, rad (normalised
    /// coordinates).
    angle: f64,
    /// Their median depth, m.
    depth: f64,
}

impl Filter {
    /// Whether a frame's observations `all` contradict the prediction;
    /// if so, the pose's covariance (and, when it persists, the biases')
    /// is widened and the caller linearises again.
    pub(crate) fn widen_if_contradicted(&mut self, all: &Linearised) -> bool {
        let share = self.cfg.health.imu_contradicted_share;
        if share >= 1.0 {
            return false;
        }
        // Once contradicted, a smaller share of refusals is enough: the
        // readings that were wrong may still be.
        let open = self.contradicted.is_some();
        let bar = if open { 0.5 * share } else { share };
        let Some(v) = self.verdict(all, bar) else {
            let enough = self.established_seen(all) >= MIN_ESTABLISHED;
            if let Some(c) = &mut self.contradicted {
                if enough {
                    c.agreeing += 1;
                    if c.agreeing >= SETTLED_FRAMES {
                        self.contradicted = None;
                    }
                }
            }
            return false;
        };
        let now = self.stamp_ns;
        let c = match &mut self.contradicted {
            Some(c) => c,
            None => {
                self.stats.imu_contradictions += 1;
                // It began after the last frame that updated.
                self.contradicted.insert(Contradicted {
                    since_ns: self.last_vision_ns.unwrap_or(self.start_ns).min(now),
                    frames: 0,
                    agreeing: 0,
                })
            }
        };
        c.frames += 1;
        c.agreeing = 0;
        let (since, frames) = (c.since_ns, c.frames);
        self.stats.contradicted_frames += 1;
        let att = 2.0 * v.angle;
        let pos = att * v.depth;
        let vel = self.cfg.initial.velocity_sigma_m_s;
        let cov = &mut self.state.cov;
        for d in 0..3 {
            cov.widen_core(TH + d, att * att);
            cov.widen_core(POS + d, pos * pos);
            cov.widen_core(VEL + d, vel * vel);
        }
        if frames >= SETTLED_FRAMES {
            // The whole error over the contradiction's length, as a rate
            // and as an acceleration: what a bias that jumped at its
            // start has done by now.
            let t = ((now - since) as f64 * 1e-9).max(1e-3);
            let bg = att / t;
            let ba = 2.0 * pos / (t * t);
            for d in 0..3 {
                cov.widen_core(BG + d, bg * bg);
                cov.widen_core(BA + d, ba * ba);
            }
        }
        true
    }

    /// Observations in `all` of points updated at least
    /// `camera.inlier_gate_below_updates` times.
    fn established_seen(&self, all: &Linearised) -> usize {
        let young = self.cfg.camera.inlier_gate_below_updates;
        all.obs
            .iter()
            .filter(|o| self.state.points[o.point].updates >= young)
            .count()
    }

    /// The case against the prediction, when more than `share` of the
    /// established points fail the loose gate.
    fn verdict(&self, all: &Linearised, share: f64) -> Option<Verdict> {
        let young = self.cfg.camera.inlier_gate_below_updates;
        let gate = 4.0 * self.cfg.camera.chi2_gate;
        let mut seen = 0usize;
        let mut angles = Vec::new();
        let mut depths = Vec::new();
        for (j, o) in all.obs.iter().enumerate() {
            let pt = &self.state.points[o.point];
            if pt.updates < young {
                continue;
            }
            seen += 1;
            if all.chi2(j) >= gate {
                angles.push(o.r.norm());
                depths.push(pt.rho.exp());
            }
        }
        if seen < MIN_ESTABLISHED || (angles.len() as f64) <= share * seen as f64 {
            return None;
        }
        Some(Verdict {
            angle: median(&mut angles),
            depth: median(&mut depths),
        })
    }

    /// Whether the states say `IMU_CONTRADICTED`.
    pub(crate) fn imu_contradicted(&self) -> bool {
        self.contradicted.is_some()
    }
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}
