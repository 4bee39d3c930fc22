//! The camera update: the observations of the points in the state in one
//! frame, robustly.
//!
//! 1. Every observation is linearised once, and one innovation covariance
//!    `S` of them all is formed ([`observation`]).
//! 2. A loose χ² gate removes the absurd; 1-point RANSAC (the paper's
//!    robust filter, KALMANSAC-style) finds the consensus: each hypothesis
//!    is one observation's update, and the others are inliers when its
//!    prediction explains them within a few pixels.
//! 3. Young points of the consensus must also pass a χ² gate against
//!    their own `S` (relative to the consensus's spread).
//! 4. The consensus updates the state; the rest get a second chance,
//!    against the corrected state, through the χ² gate.
//! 5. Each point's run of rejections is kept: one that keeps failing is
//!    dropped by the point management ([`crate::features`]).

pub(crate) mod depth;
pub mod observation;

use crate::filter::Filter;
use crate::numeric::splitmix;
use crate::stats::CameraUpdateReport;
use nalgebra::{Cholesky, DMatrix, DVector, Dyn, Matrix2, Vector2};
use observation::{Linearised, Obs};
use std::collections::HashMap;

impl Filter {
    /// Updates the state with camera `k`'s observations `seen` (track id →
    /// normalised coordinates) of the points in the state.
    pub(crate) fn camera_update(
        &mut self,
        k: usize,
        seen: &HashMap<u64, [f64; 2]>,
    ) -> CameraUpdateReport {
        let cam = self.state.mounts[k].camera;
        let obs: Vec<Obs> = (0..self.state.points.len())
            .filter(|&i| self.state.points[i].camera == cam)
            .filter_map(|i| {
                let z = seen.get(&self.state.points[i].track_id)?;
                self.observe(k, i, Vector2::new(z[0], z[1]), None)
            })
            .collect();
        let mut report = CameraUpdateReport {
            observed: obs.len(),
            ..Default::default()
        };
        if obs.is_empty() {
            return report;
        }
        // One `S` of all the observations: its diagonal blocks are each
        // one's own, for the gates, and its off-diagonal blocks
        // `H_i·P·H_jᵀ` give RANSAC each hypothesis's prediction of every
        // other observation, and then the update its `S`, without another
        // pass over `P·Hᵀ`.
        let mut all = self.linearise(obs);
        // A point refused while the prediction is contradicted is not
        // held against it: the pose is what is off.
        let contradicted = self.widen_if_contradicted(&all);
        if contradicted {
            let again: Vec<Obs> = all
                .obs
                .iter()
                .filter_map(|o| self.observe(k, o.point, o.z, None))
                .collect();
            all = self.linearise(again);
        }
        // At a standstill the same patches are tracked from the same
        // viewpoint, and their errors repeat from frame to frame instead
        // of being white: the innovations would say the noise is smaller
        // than it is (a real tracker at rest drove it to the lower bound
        // before the detector could say still). While nothing has moved the noise
        // is learnt upwards only: errors that repeat cannot make the
        // innovations larger than white ones, and a start at rest with a
        // prior far below the truth is otherwise over-confident for as
        // long as it stands.
        if self.cfg.adapt.pixel_noise {
            self.learn_pixel_noise(k, &all, self.stillness.is_quiet());
        }
        report.pixel_sigma_px = self.state.mounts[k].pixel_sigma_px;
        let obs = all.obs.clone();
        let obs = &obs;
        let s_all = &all.s;
        let block = |i: usize, j: usize| -> Matrix2<f64> {
            s_all.fixed_view::<2, 2>(2 * i, 2 * j).into_owned()
        };
        // A loose individual gate (×4 the χ² gate: RANSAC decides, this
        // only removes the absurd), then 1-point RANSAC among the survivors.
        let gated: Vec<usize> = (0..obs.len())
            .filter(|&i| all.chi2(i) < 4.0 * self.cfg.camera.chi2_gate)
            .collect();
        // The threshold is in raw pixels: in normalised coordinates it is
        // the residual's Mahalanobis distance under the pixel noise (the
        // learnt one, which `noise` holds).
        let thr2 =
            (self.cfg.camera.ransac_threshold_px / self.state.mounts[k].pixel_sigma_px).powi(2);
        let noise_inv: Vec<Matrix2<f64>> = obs
            .iter()
            .map(|o| o.noise.try_inverse().unwrap_or_else(Matrix2::zeros))
            .collect();
        let mut best: Vec<usize> = Vec::new();
        let hyps = self.cfg.camera.ransac_hypotheses.min(gated.len());
        for hyp in 0..hyps {
            let pick = if hyps == gated.len() {
                gated[hyp]
            } else {
                gated[(splitmix(&mut self.rng) % gated.len() as u64) as usize]
            };
            let o = &obs[pick];
            let Some(si) = block(pick, pick).try_inverse() else {
                continue;
            };
            // After updating with this one observation, observation i's
            // residual is `r_i − H_i·P·H_pickᵀ·S_pick⁻¹·r_pick`; `S`'s
            // diagonal block holds the noise as well, which is not part of
            // `H·P·Hᵀ`.
            let g = si * o.r;
            let inl: Vec<usize> = gated
                .iter()
                .copied()
                .filter(|&i| {
                    let mut hph = block(i, pick);
                    if i == pick {
                        hph -= o.noise + o.extra;
                    }
                    let e = obs[i].r - hph * g;
                    (e.transpose() * noise_inv[i] * e)[(0, 0)] < thr2
                })
                .collect();
            if inl.len() > best.len() {
                best = inl;
            }
        }
        // RANSAC's threshold is in pixels, whatever the point's own
        // uncertainty; a track that follows a neighbour of its point fits
        // the consensus within it, and on a well-known point is still many
        // σ off. Young points get the χ² gate as well, and those that fail
        // it their second chance below, against the corrected state (see
        // `inlier_gate_below_updates` for why old ones do not). The gate
        // is relative to the consensus: when its median χ² is above the
        // 1.39 of 2 dof, the state is off for every track alike, and the
        // gate widens by as much, so that it never refuses the consensus
        // itself.
        let chi2: Vec<f64> = best.iter().map(|&i| all.chi2(i)).collect();
        let mut sorted = chi2.clone();
        sorted.sort_by(f64::total_cmp);
        const CHI2_2DOF_MEDIAN: f64 = 1.386;
        let spread = sorted
            .get(sorted.len() / 2)
            .map_or(1.0, |m| (m / CHI2_2DOF_MEDIAN).max(1.0));
        let gate = self.cfg.camera.inlier_chi2_gate * spread;
        let young = self.cfg.camera.inlier_gate_below_updates;
        best = best
            .iter()
            .zip(&chi2)
            .filter(|&(&i, &c)| c < gate || self.state.points[obs[i].point].updates >= young)
            .map(|(&i, _)| i)
            .collect();
        let mut accepted = vec![false; obs.len()];
        let mut innovations: Vec<Vector2<f64>> = Vec::new();
        if !best.is_empty() {
            for &i in &best {
                accepted[i] = true;
                innovations.push(obs[i].r);
            }
            // The first linearisation is the one RANSAC used: the same
            // estimate, so the same Jacobians, `P·Hᵀ` columns and `S`
            // (all of it, not a copy, when the consensus is everyone).
            let first = if best.len() == obs.len() {
                all
            } else {
                all.subset(&best)
            };
            self.iterated_update(k, first);
            // Second chance for the rest, against the corrected state.
            let again: Vec<(usize, Obs)> = obs
                .iter()
                .enumerate()
                .filter(|(i, _)| !accepted[*i])
                .filter_map(|(i, o)| Some((i, self.observe(k, o.point, o.z, None)?)))
                .collect();
            if !again.is_empty() {
                let (idx, again_obs): (Vec<usize>, Vec<Obs>) = again.into_iter().unzip();
                let again = self.linearise(again_obs);
                let rescue: Vec<usize> = (0..idx.len())
                    .filter(|&j| again.chi2(j) < self.cfg.camera.chi2_gate)
                    .collect();
                for &j in &rescue {
                    accepted[idx[j]] = true;
                    innovations.push(obs[idx[j]].r);
                }
                if !rescue.is_empty() {
                    self.stats.rescue_updates += 1;
                    self.iterated_update(k, again.subset(&rescue));
                }
            }
        }
        let base = self.state.point_base();
        let freeze_below = self.cfg.points.first_estimate_log_depth_sigma.powi(2);
        for (i, o) in obs.iter().enumerate() {
            let rho_var = self
                .state
                .cov
                .get(base + 3 * o.point + 2, base + 3 * o.point + 2);
            let pt = &mut self.state.points[o.point];
            if accepted[i] {
                pt.rejections = 0;
                pt.updates += 1;
                if pt.first.is_none() && pt.anchor_clone.is_none() && rho_var <= freeze_below {
                    pt.first = Some((pt.y0, pt.rho));
                }
            } else {
                if !contradicted {
                    pt.rejections += 1;
                }
                self.stats.features_rejected += 1;
            }
        }
        let used = innovations.len();
        self.stats.features_used += used as u64;
        if used > 0 {
            let f = self.priors[k].intrinsics.fx;
            let nf = used as f64;
            report.inliers = used;
            report.rms_innovation_px =
                (innovations.iter().map(|r| r.norm_squared()).sum::<f64>() / nf).sqrt() * f;
            let mean: Vector2<f64> = innovations.iter().sum::<Vector2<f64>>() / nf;
            report.mean_innovation_px = [mean.x * f, mean.y * f];
        }
        report
    }

    /// Camera `k`'s pixel noise from this frame's innovations, before any
    /// gate (see [`crate::adaptation`]); used from the next frame on.
    fn learn_pixel_noise(&mut self, k: usize, all: &Linearised, upwards_only: bool) {
        let samples: Vec<(f64, f64)> = all
            .obs
            .iter()
            .enumerate()
            .filter_map(|(i, o)| {
                let s = all.s.fixed_view::<2, 2>(2 * i, 2 * i).into_owned();
                let inv = s.try_inverse()?;
                let nu = (o.r.transpose() * inv * o.r)[(0, 0)];
                Some((nu, o.noise.trace() / s.trace().max(1e-300)))
            })
            .collect();
        let a = &self.cfg.adapt;
        // A running mean from the first frame on, then one over
        // `pixel_frames`: the prior is a guess, and while it is far off
        // (0.3 px for 1 px) every frame taken at its weight makes the state
        // over-confident for good.
        let m = &mut self.state.mounts[k];
        let n = (f64::from(m.pixel_frames_learnt) + 1.0).min(a.pixel_frames.max(1.0));
        let Some(step) = crate::adaptation::pixel_step(&samples, 1.0 / n) else {
            return;
        };
        if upwards_only && step <= 0.0 {
            return;
        }
        m.pixel_frames_learnt = m.pixel_frames_learnt.saturating_add(1);
        let sigma = (m.pixel_sigma_px * (0.5 * step).exp())
            .clamp(a.pixel_sigma_min_px, a.pixel_sigma_max_px);
        m.pixel_sigma_px = sigma;
    }

    /// An iterated EKF update by a set of observations, linearised first
    /// at the estimate (`obs` and their `P·Hᵀ`, n×2m): the mean is
    /// re-linearised until it settles, the covariance is updated once with
    /// the last Jacobian. New points start with a depth known only to a
    /// factor of a few, and a single linearisation there makes the filter
    /// over-confident.
    pub(crate) fn iterated_update(&mut self, k: usize, first: Linearised) {
        let n = self.dim();
        let consider = self.state.consider_indices();
        let set: Vec<(usize, Vector2<f64>)> = first.obs.iter().map(|o| (o.point, o.z)).collect();
        let mut dx = DVector::zeros(n);
        let mut lin = Some(first);
        let mut last: Option<(DMatrix<f64>, Cholesky<f64, Dyn>)> = None;
        for _ in 0..self.cfg.camera.update_iterations.max(1) {
            let Linearised { obs, pht, hp, s } = match lin.take() {
                Some(first) => first,
                None => {
                    let obs: Vec<Obs> = set
                        .iter()
                        .filter_map(|(i, z)| self.observe(k, *i, *z, Some(&dx)))
                        .collect();
                    if obs.len() != set.len() {
                        // A point went behind the camera at this iterate:
                        // keep the previous linearisation.
                        break;
                    }
                    self.linearise(obs)
                }
            };
            // Innovation about the prior: z − h(x_i) − H_i·(x̂ − x_i).
            let mut r = DVector::zeros(2 * obs.len());
            for (j, o) in obs.iter().enumerate() {
                r[2 * j] = o.r.x + Self::h_dot(o, 0, |c| dx[c]);
                r[2 * j + 1] = o.r.y + Self::h_dot(o, 1, |c| dx[c]);
            }
            let Some(chol) = s.cholesky() else {
                break;
            };
            let mut next = &pht * chol.solve(&r);
            for &i in &consider {
                next[i] = 0.0;
            }
            let change = (&next - &dx).amax();
            dx = next;
            last = Some((hp, chol));
            if change < 1e-9 {
                break;
            }
        }
        let Some((hp, chol)) = last else {
            self.stats.singular_updates += 1;
            return;
        };
        let before = *self.state.cov.core();
        if !self.state.cov.ekf_update(&hp, &chol, &consider) {
            self.stats.singular_updates += 1;
        }
        self.state.inject(&dx);
        self.note_correction(&dx, &before);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::*;

    #[test]
    fn a_young_consensus_member_many_sigma_off_gets_only_the_second_chance() {
        // Young, well-known points seen where they are predicted, but for
        // one seen 2.4 px off: inside RANSAC's 2.5 px, but χ² ≈ 12 against
        // its own S. It must not enter the update with the consensus, and
        // the second chance (χ² gate 6) refuses it too.
        let mut f = moving_filter();
        let px = 1.0 / 450.0;
        for id in 0..12u64 {
            let a = id as f64 * 0.5;
            let z = Vector2::new(0.3 * a.cos(), 0.2 * a.sin());
            f.add_point(0, id, z, 3.0 + 0.5 * id as f64, 0.005);
        }
        // Known to a tenth of their first sighting's noise (a congruence:
        // the covariance stays positive definite).
        for i in f.state.point_base()..f.dim() {
            f.state.cov.full_mut().row_mut(i).scale_mut(0.1);
            f.state.cov.full_mut().column_mut(i).scale_mut(0.1);
        }
        f.state.flush();
        let mut seen = HashMap::new();
        for (i, pt) in f.state.points.iter().enumerate() {
            let h = f.state.predict_obs(pt, 0).expect("in front").h;
            let off = if i == 5 { 2.4 * px } else { 0.0 };
            seen.insert(pt.track_id, [h.x + off, h.y]);
        }
        let mut old = f.clone();
        let report = f.camera_update(0, &seen);
        assert_eq!(report.observed, 12);
        assert_eq!(report.inliers, 11);
        assert_eq!(f.state.points[5].rejections, 1);
        assert!(f
            .state
            .points
            .iter()
            .enumerate()
            .all(|(i, p)| i == 5 || p.rejections == 0));
        // The same points with a long consistent history: RANSAC decides.
        for p in &mut old.state.points {
            p.updates = old.cfg.camera.inlier_gate_below_updates;
        }
        assert_eq!(old.camera_update(0, &seen).inliers, 12);
    }
}
