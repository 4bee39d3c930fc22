//! Anchors: a point is held as its projection and log-depth in a camera
//! that saw it: the body pose of that moment composed with the *current*
//! mounting estimate, so that a point moves with the mounting instead of
//! pinning it (from an unmoved camera the mounting is then unobservable at
//! every linearisation point, as it is physically).
//!
//! For a point that enters at the depth prior, that body pose is a pose
//! clone in the state where it can be (the newest one that saw the
//! track): relative to a state, a point's parameters carry none of the
//! body's error, so no rigid motion of the world moves them whatever
//! their depth does, and an update cannot read absolute position or yaw
//! out of a point whose depth it is still learning (a fixed anchor did
//! exactly that after a dropout, when every point was new). When the clone
//! leaves the window, a point whose depth is known is anchored at the
//! clone's estimate, held as numbers, and its Jacobians are first-estimate
//! ones from then on ([`crate::model::first_estimate_blocks`]); one whose
//! depth is still unknown moves to the newest clone instead. Either way
//! its covariance is carried through the change of variables. A point
//! triangulated from a clone, its depth known from the start, starts with
//! a numeric anchor (the body now), first-estimate Jacobians and the
//! correlation with the pose that its initialisation's Jacobian gives
//! (anchored at its clone instead, the long `circle` drifted further).

use crate::filter::Filter;
use crate::numeric::numeric_jacobian;
use crate::so3::exp;
use crate::state::PoseClone;
use nalgebra::{DMatrix, Isometry3, Translation3, Vector2, Vector3};

impl Filter {
    /// Before clone `ci` leaves the state, its points change anchor.
    ///
    /// - A point whose depth is known is anchored at the clone's estimate,
    ///   held as numbers from now on, and its Jacobians are frozen there
    ///   (first estimates). The depth has had the clone's window to
    ///   converge, so the gauge directions the covariance now holds are
    ///   those at a better estimate than the entry's.
    /// - A point whose depth is still unknown moves to the newest clone
    ///   instead: anchored at numbers, its Jacobians would have to be
    ///   frozen at a depth still to be learnt (wrong by the factor the
    ///   depth later moves: `circle`'s far points drift) or left live (they
    ///   then read the body's absolute pose out of the point's parameters,
    ///   which carry none: a standstill, where no depth ever converges,
    ///   made the position over-confident). Relative to a clone that is a
    ///   state, neither happens.
    ///
    /// Either way the parameters take a change of variables `q' = g(q, c,
    /// …)`, and the covariance its linearisation
    /// ([`crate::state::Covariance::change_variables`]).
    /// Needs a flushed filter.
    pub(crate) fn reanchor(&mut self, ci: usize) {
        let id = self.state.clones[ci].id;
        let cb = self.state.clone_base() + 6 * ci;
        let base = self.state.point_base();
        let pose_of = |c: &PoseClone| Isometry3::from_parts(Translation3::from(c.p), c.r);
        let clone = pose_of(&self.state.clones[ci]);
        // The newest clone stays longest; none if it is the one leaving.
        let newest = (self.state.clones.len() - 1 != ci).then(|| self.state.clones.len() - 1);
        let freeze_below = self.cfg.points.first_estimate_log_depth_sigma.powi(2);
        for i in 0..self.state.points.len() {
            if self.state.points[i].anchor_clone != Some(id) {
                continue;
            }
            let Some(k) = self
                .state
                .mounts
                .iter()
                .position(|m| m.camera == self.state.points[i].camera)
            else {
                continue;
            };
            let q = base + 3 * i;
            let pt = &self.state.points[i];
            let m = &self.state.mounts[k];
            let mi = self.state.mount_index(k);
            let v = |d: &[f64], j: usize| Vector3::new(d[j], d[j + 1], d[j + 2]);
            let moved = |c: &Isometry3<f64>, d: &[f64]| {
                Isometry3::from_parts(
                    Translation3::from(c.translation.vector + v(d, 3)),
                    c.rotation * exp(&v(d, 0)),
                )
            };
            let params = |x: nalgebra::Point3<f64>| Vector3::new(x.x / x.z, x.y / x.z, x.z.ln());
            let known = self.state.cov.get(q + 2, q + 2) <= freeze_below;
            let to = newest.filter(|_| !known).and_then(|ni| {
                let target = pose_of(&self.state.clones[ni]);
                let (y0, rho) = (pt.y0, pt.rho);
                // (δy0, δρ, δc, δc_new, δmount) ↦ the parameters relative
                // to the new clone.
                let g = |d: &[f64; 21]| -> Vector3<f64> {
                    let camera = Isometry3::from_parts(
                        Translation3::from(m.p_bc + v(d, 18)),
                        m.r_bc * exp(&v(d, 15)),
                    );
                    let xa = (rho + d[2]).exp() * Vector3::new(y0.x + d[0], y0.y + d[1], 1.0);
                    let world = moved(&clone, &d[3..9]) * camera * nalgebra::Point3::from(xa);
                    params((moved(&target, &d[9..15]) * camera).inverse() * world)
                };
                let now = g(&[0.0; 21]);
                // A point behind the new clone's camera cannot be
                // parametrised there.
                now.iter()
                    .all(|x| x.is_finite())
                    .then(|| (ni, numeric_jacobian(&g), now))
            });
            let nb = self.state.clone_base() + 6 * to.as_ref().map_or(0, |t| t.0);
            let (new, cols, j) = match to {
                Some((ni, j, now)) => {
                    let mut cols = vec![q, q + 1, q + 2];
                    cols.extend(cb..cb + 6);
                    cols.extend(nb..nb + 6);
                    cols.extend(mi..mi + 6);
                    let new_id = self.state.clones[ni].id;
                    (
                        (now, Some(new_id)),
                        cols,
                        DMatrix::from_column_slice(3, 21, j.as_slice()),
                    )
                }
                None => {
                    // Held as numbers: the mounting drops out to first
                    // order (it is on both sides of the change).
                    let camera = Isometry3::from_parts(Translation3::from(m.p_bc), m.r_bc);
                    let xa = pt.rho.exp() * Vector3::new(pt.y0.x, pt.y0.y, 1.0);
                    let to_fixed = (clone * camera).inverse();
                    let g = |d: &[f64; 6]| -> Vector3<f64> {
                        params(to_fixed * (moved(&clone, d) * camera * nalgebra::Point3::from(xa)))
                    };
                    let mut j = DMatrix::zeros(3, 9);
                    j.view_mut((0, 0), (3, 3)).fill_with_identity();
                    j.view_mut((0, 3), (3, 6)).copy_from(&numeric_jacobian(&g));
                    let mut cols = vec![q, q + 1, q + 2];
                    cols.extend(cb..cb + 6);
                    let now = Vector3::new(pt.y0.x, pt.y0.y, pt.rho);
                    ((now, None), cols, j)
                }
            };
            self.state.cov.change_variables(q, &cols, &j);
            let ((now, anchor_clone), rho_var) = (new, self.state.cov.get(q + 2, q + 2));
            let pt = &mut self.state.points[i];
            pt.y0 = Vector2::new(now.x, now.y);
            pt.rho = now.z;
            pt.anchor_clone = anchor_clone;
            if anchor_clone.is_none() {
                pt.world_from_anchor_body = clone;
                pt.first = (rho_var <= freeze_below).then_some((pt.y0, pt.rho));
                self.stats.points_reanchored += 1;
            } else {
                self.stats.points_moved_to_newer_clone += 1;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::*;

    #[test]
    fn a_point_anchored_again_when_its_clone_leaves_is_the_same_point() {
        let at_clone = || {
            let (mut f, _, zc, _) = filter_seeing_a_point_from_a_clone(Isometry3::identity());
            f.add_point_at_clone(0, 9, 0, zc, 2.5, 1.0);
            // Some updates, for correlations with everything.
            let z = f
                .state
                .predict_obs(&f.state.points[0], 0)
                .expect("in front")
                .h;
            let seen: HashMap<u64, [f64; 2]> = [(9, [z.x + 1e-3, z.y - 2e-3])].into();
            f.camera_update(0, &seen);
            f
        };
        let mut f = at_clone();
        assert_eq!(f.state.points[0].anchor_clone, Some(f.state.clones[0].id));
        let before = point_world_moments(&f, 0);
        f.reanchor(0);
        assert_eq!(f.state.points[0].anchor_clone, None);
        assert_eq!(f.stats.points_reanchored, 1);
        assert_same_moments(before, point_world_moments(&f, 0));
        assert!(f.state.cov.full().clone().cholesky().is_some());
        // And when the window pushes the clone out, the point stays.
        let mut g = at_clone();
        // A short window: the fixture's fast turn would take the point
        // behind the camera over the default's.
        g.cfg.clones.window = 4;
        let (x0, sxx0, _) = point_world_moments(&g, 0);
        let window = g.cfg.clones.window;
        for step in 0..window {
            g.predict_to(800_000_000 + 600_000_000 * step as i64);
            g.state.flush();
            g.maybe_clone().expect("a clone");
        }
        assert_eq!(g.state.points[0].anchor_clone, None);
        let (x1, sxx1, _) = point_world_moments(&g, 0);
        // The prediction adds no uncertainty to a static point.
        assert_same_point((x0, sxx0), (x1, sxx1));
    }

    #[test]
    fn a_point_of_unknown_depth_moves_to_the_newest_clone_unchanged() {
        let (mut f, z, zc, _) = filter_seeing_a_point_from_a_clone(Isometry3::identity());
        f.add_point_at_clone(0, 9, 0, zc, 2.5, 1.0);
        // A second clone, where the body is now; no update has told the
        // depth.
        f.state.clones[0].stamp_ns -= (f.cfg.clones.interval_s * 1e9) as i64;
        f.maybe_clone().expect("a second clone");
        assert_eq!(f.state.clones.len(), 2);
        let before = point_world_moments(&f, 0);
        let seen_before = f
            .state
            .predict_obs(&f.state.points[0], 0)
            .expect("in front")
            .h;
        f.reanchor(0);
        assert_eq!(f.state.points[0].anchor_clone, Some(f.state.clones[1].id));
        assert_eq!(f.state.points[0].first, None);
        assert_eq!(f.stats.points_moved_to_newer_clone, 1);
        assert_eq!(f.stats.points_reanchored, 0);
        // The same point, seen where it was, with the same moments.
        let seen_after = f
            .state
            .predict_obs(&f.state.points[0], 0)
            .expect("in front")
            .h;
        assert!((seen_after - seen_before).norm() < 1e-12);
        assert!(
            (seen_after - z).norm() > 1e-3,
            "the observation differs from the truth"
        );
        assert_same_moments(before, point_world_moments(&f, 0));
        // Still a covariance (positive semi-definite: the new clone is a
        // copy of the pose, so not definite).
        let eig = f.state.cov.full().clone().symmetric_eigenvalues();
        assert!(eig.min() > -1e-12 * eig.max(), "{}", eig.min());
        let q = f.state.point_base();
        assert!(
            f.state.cov.get(q + 2, q + 2) > 0.5,
            "the depth is still unknown"
        );
    }
}
