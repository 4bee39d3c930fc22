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
//! says `IMU_CONTRADICTED` until a frame passes without. The reading may
//! stay wrong (a bias that jumped): the biases are widened too, by what
//! the innovations' angle and offset over the contradiction's length
//! allow, so that the update can put the error where it is.

use crate::filter::Filter;
use crate::state::layout::{BA, BG, POS, TH, VEL};
use crate::update::camera::observation::Linearised;

/// Established points a frame must observe before their verdict counts.
const MIN_ESTABLISHED: usize = 8;
/// Contradicted frames after which the biases are widened even while a
/// mounting is unconverged, and agreeing frames in a row after which a
/// contradiction is over.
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
        // While a mounting's rotation is still being learnt, the images
        // are weaker evidence against the IMU: the biases wait for the
        // contradiction to persist (a start from an identity guess met
        // one at once, and a bias widened by its angle lost vision).
        let learnt = (0..self.state.mounts.len()).all(|k| {
            let i = self.state.mount_index(k);
            self.state
                .sigma3(i)
                .into_iter()
                .all(|s| s <= self.cfg.health.converged_rotation_sigma_rad)
        });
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
        // The biases too, from the first contradicted frame: the whole
        // error since the last frame that updated, as a rate and as an
        // acceleration, is what a bias that jumped then has done by now.
        // Left tight, a gyro that jumped is explained by a sideways
        // velocity that makes the same flow (the rate times the scene's
        // depth), which the next frames then hold with confidence.
        if learnt || frames >= SETTLED_FRAMES {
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
