//! Points: which tracks enter the state and how, and their removal.
//!
//! A track enters once it has been seen for `min_track_frames` and a
//! static point explains it. How:
//!
//! - **triangulated** from the oldest pose clone that saw it, when that
//!   gives its depth to `points.first_estimate_log_depth_sigma`: anchored at the
//!   body now (numbers), with first-estimate Jacobians and the
//!   correlation with the poses that its initialisation's Jacobian gives;
//! - **waiting** for a clone when none has seen it (or none long enough
//!   ago to show its parallax): a point at the depth prior anchored at
//!   numbers would let the updates read absolute position out of it;
//! - **at the depth prior**, anchored at the newest clone that saw it: its
//!   parameters then carry none of the body's error, whatever its depth
//!   does. Without clones (`clones.window: 0`) it enters at the body now.
//!
//! A track whose rays do not meet at a static point in front of both
//! cameras is refused.

use crate::features::triangulation::{
    triangulate, TriangulatedPoint, Triangulation, PARALLAX_SIGMAS,
};
use crate::filter::Filter;
use crate::numeric::numeric_jacobian;
use crate::state::layout::{PoseMountDx, CLONE, POS, POSE_MOUNT};
use crate::state::Point;
use nalgebra::{Matrix3, SMatrix, Vector2, Vector3};
use std::collections::HashMap;

impl Filter {
    pub(crate) fn add_points(&mut self, k: usize, seen: &HashMap<u64, [f64; 2]>) {
        let cam = self.state.mounts[k].camera;
        let room = self
            .cfg
            .points
            .max_points
            .saturating_sub(self.state.points.len());
        if room == 0 {
            return;
        }
        let in_state = self.state.point_tracks(cam);
        // Buckets of 96 px: spread the points over the image.
        let bucket = |px: [f64; 2]| ((px[0] / 96.0).floor() as i64, (px[1] / 96.0).floor() as i64);
        let mut occupancy: HashMap<(i64, i64), usize> = HashMap::new();
        for id in &in_state {
            if let Some(t) = self.tracks.get(&(cam, *id)) {
                *occupancy.entry(bucket(t.last_pixel)).or_default() += 1;
            }
        }
        let mut cands: Vec<(u64, u32, [f64; 2])> = seen
            .keys()
            .filter(|id| !in_state.contains(id))
            .filter_map(|id| {
                self.tracks
                    .get(&(cam, *id))
                    .map(|t| (*id, t.frames, t.last_pixel))
            })
            .filter(|(_, frames, _)| *frames >= self.cfg.points.min_track_frames)
            .collect();
        // Deterministic order whatever the hash map did.
        cands.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        let depth = self
            .typical_depth(k)
            .unwrap_or(self.cfg.points.default_depth_m);
        let world_from_camera = self.state.world_from_camera(k, &[0.0; POSE_MOUNT]);
        let mut added = 0;
        while added < room && !cands.is_empty() {
            let (best, _) = cands
                .iter()
                .enumerate()
                .map(|(i, c)| {
                    let occ = occupancy.get(&bucket(c.2)).copied().unwrap_or(0) as f64;
                    (i, c.1.min(20) as f64 - 6.0 * occ)
                })
                .fold(
                    (0, f64::NEG_INFINITY),
                    |acc, x| if x.1 > acc.1 { x } else { acc },
                );
            let (id, _, px) = cands.swap_remove(best);
            let z = Vector2::new(seen[&id][0], seen[&id][1]);
            let sn = self.state.mounts[k].sigma_n();
            let whole = self
                .tracks
                .get(&(cam, id))
                .and_then(|t| t.first_ray)
                .map(|first| triangulate(first, &world_from_camera, z, sn))
                .unwrap_or(Triangulation::NoParallax);
            if whole == Triangulation::Inconsistent {
                self.stats.candidates_refused += 1;
                continue;
            }
            // The oldest clone the track was seen at: the longest baseline.
            let at_clone = self
                .tracks
                .get(&(cam, id))
                .and_then(|t| t.at_clones.iter().find(|o| o.1 == k).copied())
                .and_then(|(cid, _, zc)| {
                    let ci = self.state.clones.iter().position(|c| c.id == cid)?;
                    Some((ci, zc))
                });
            let tri = match at_clone {
                Some((ci, zc)) => triangulate(self.clone_ray(k, ci, zc), &world_from_camera, z, sn),
                None => Triangulation::NoParallax,
            };
            if tri == Triangulation::Inconsistent {
                self.stats.candidates_refused += 1;
                continue;
            }
            let mut precise = match (tri, at_clone) {
                (Triangulation::Depth(d), Some((ci, zc))) => {
                    match self.triangulated_point(k, z, (ci, k, zc), d) {
                        Some(t) if self.precise_triangulation(&t) => Some(t),
                        Some(_) => {
                            self.stats.triangulations_declined += 1;
                            None
                        }
                        None => {
                            self.stats.candidates_refused += 1;
                            continue;
                        }
                    }
                }
                _ => None,
            };
            // The rig's baseline where the motion gave none (yet): a
            // precise depth enters as a triangulated point; a looser one
            // (the mountings not known well enough yet) is still a better
            // guess of the depth than the other points' median, and sets
            // the mean of the depth prior below, whose σ stays the prior's.
            let mut stereo_world = None;
            if precise.is_none() {
                if let Some((xw, t)) = self.stereo_triangulation(k, id, z) {
                    precise = t;
                    stereo_world = Some(xw);
                }
            }
            if stereo_world.is_some()
                && (precise.is_some() || !self.defers(tri, at_clone.is_some(), whole))
            {
                self.stats.stereo_points += 1;
            }
            if let Some(t) = precise {
                self.add_triangulated_point(k, id, z, t);
            } else if self.defers(tri, at_clone.is_some(), whole) {
                // No clone has seen the track, or none long enough to
                // show the parallax it has: it waits rather than enter at
                // the depth prior (unless there are no clones to wait
                // for). Entered now, it would be anchored at the body's
                // estimate held as numbers, with Jacobians at the current
                // estimate until its depth is known, and in a fast turn
                // such points read absolute position out of the updates
                // (the position σ collapsed within a few frames of a fast
                // turn while the error stayed; a clone is at most one
                // clone interval away).
                self.stats.candidates_deferred += 1;
                continue;
            } else {
                // The newest clone that saw the track: it stays in the
                // state the longest.
                let newest = self
                    .tracks
                    .get(&(cam, id))
                    .and_then(|t| t.at_clones.iter().rev().find(|o| o.1 == k).copied())
                    .and_then(|(cid, _, zc)| {
                        Some((self.state.clones.iter().position(|c| c.id == cid)?, zc))
                    });
                // The stereo depth in the anchor's camera, when it is in
                // front of it.
                let depth_in = |c: nalgebra::Isometry3<f64>| {
                    stereo_world
                        .map(|xw| (c.inverse() * nalgebra::Point3::from(xw)).z)
                        .filter(|d| *d > 0.0)
                        .unwrap_or(depth)
                };
                match newest {
                    Some((ci, zc)) => {
                        let c =
                            self.state
                                .world_from_clone_camera(k, ci, &[0.0; POSE_MOUNT + CLONE]);
                        self.add_point_at_clone(
                            k,
                            id,
                            ci,
                            zc,
                            depth_in(c),
                            self.cfg.points.log_depth_sigma,
                        )
                    }
                    None => {
                        let d = depth_in(world_from_camera);
                        self.add_point(k, id, z, d, self.cfg.points.log_depth_sigma)
                    }
                }
            }
            *occupancy.entry(bucket(px)).or_default() += 1;
            added += 1;
        }
    }

    /// Whether a track without a precise triangulation waits for a clone
    /// (see `add_points`): `tri` from its oldest clone (`seen_at_clone`
    /// whether one saw it), `whole` from its first ray.
    fn defers(&self, tri: Triangulation, seen_at_clone: bool, whole: Triangulation) -> bool {
        self.cfg.clones.window > 0
            && tri == Triangulation::NoParallax
            && (!seen_at_clone || matches!(whole, Triangulation::Depth(..)))
    }

    /// Where another camera's view of camera `k`'s track `id` (seen now
    /// at `z`) puts its point in the world, from the newest clone where one
    /// saw it (with `window.stereo`, those views join this camera's
    /// track), and the triangulated point when its depth is as well known
    /// as a frozen point's: the mountings' own uncertainty is in that σ,
    /// so until they are known the point only gets a better depth prior.
    /// `None` without such a view, or when its rays do not meet.
    fn stereo_triangulation(
        &mut self,
        k: usize,
        id: u64,
        z: Vector2<f64>,
    ) -> Option<(Vector3<f64>, Option<TriangulatedPoint>)> {
        let cam = self.state.mounts[k].camera;
        let (cid, kc, zc) = self
            .tracks
            .get(&(cam, id))?
            .at_clones
            .iter()
            .rev()
            .find(|o| o.1 != k)
            .copied()?;
        let ci = self.state.clones.iter().position(|c| c.id == cid)?;
        let now = self.state.world_from_camera(k, &[0.0; POSE_MOUNT]);
        let sn = self.state.mounts[k].sigma_n();
        let Triangulation::Depth(d) = triangulate(self.clone_ray(kc, ci, zc), &now, z, sn) else {
            return None;
        };
        let xw = now.translation.vector + d * (now.rotation * Vector3::new(z.x, z.y, 1.0));
        let t = self.triangulated_point(k, z, (ci, kc, zc), d)?;
        // A loose one is not counted as declined: the track's own clone
        // view, if it had parallax, was.
        Some((xw, self.precise_triangulation(&t).then_some(t)))
    }

    /// The ray camera `kc` saw `zc` along at clone `ci`: origin and
    /// direction in the world.
    fn clone_ray(&self, kc: usize, ci: usize, zc: Vector2<f64>) -> (Vector3<f64>, Vector3<f64>) {
        let c = self
            .state
            .world_from_clone_camera(kc, ci, &[0.0; POSE_MOUNT + CLONE]);
        (
            c.translation.vector,
            c.rotation * Vector3::new(zc.x, zc.y, 1.0).normalize(),
        )
    }

    /// Median depth of this camera's points, the prior for new ones.
    pub(crate) fn typical_depth(&self, k: usize) -> Option<f64> {
        let cam = self.state.mounts[k].camera;
        let mut d: Vec<f64> = self
            .state
            .points
            .iter()
            .filter(|p| p.camera == cam && p.updates >= 3)
            .filter_map(|p| self.state.predict_obs(p, k).map(|o| o.camera_m.z))
            .collect();
        if d.len() < 3 {
            return None;
        }
        d.sort_by(f64::total_cmp);
        Some(d[d.len() / 2])
    }

    /// Undelayed initialisation: the point is anchored at the current body
    /// estimate (fixed) and the mounting (a state); the covariance of its
    /// parameters comes from how the true parameters would move with the
    /// pose and mounting errors (numerical Jacobian: the mounting's part
    /// cancels, the anchor moving with it), the pixel noise and the depth
    /// prior.
    pub(crate) fn add_point(
        &mut self,
        k: usize,
        track_id: u64,
        z: Vector2<f64>,
        depth: f64,
        log_depth_sigma: f64,
    ) {
        let anchor_inv = self.state.world_from_body(&[0.0; POSE_MOUNT]).inverse();
        let xc = depth * Vector3::new(z.x, z.y, 1.0);
        let params = |dx: &PoseMountDx| -> Vector3<f64> {
            let anchor_camera_inv = self.state.body_from_camera(k, dx).inverse() * anchor_inv;
            let xa = anchor_camera_inv
                * (self.state.world_from_camera(k, dx) * nalgebra::Point3::from(xc));
            Vector3::new(xa.x / xa.z, xa.y / xa.z, xa.z.ln())
        };
        let jx = numeric_jacobian(&params);
        let noise = self.new_point_noise(k, &z, log_depth_sigma);
        let cols = self.state.pose_mount_columns(k).to_vec();
        self.insert_point(k, track_id, z, depth.ln(), &cols, &jx, noise, None, false);
    }

    /// The noise of a new point's parameters `(y0, ρ)` seen at `z`: the
    /// measurement's and the depth prior's.
    pub(crate) fn new_point_noise(
        &self,
        k: usize,
        z: &Vector2<f64>,
        log_depth_sigma: f64,
    ) -> Matrix3<f64> {
        let mut noise = Matrix3::zeros();
        noise
            .fixed_view_mut::<2, 2>(0, 0)
            .copy_from(&self.state.mounts[k].noise_at(z));
        noise[(2, 2)] = log_depth_sigma.powi(2);
        noise
    }

    /// Undelayed initialisation at the depth prior, anchored at clone
    /// `ci` where the track was seen at `zc`: relative to a pose in the
    /// state, the parameters' errors are the pixel noise and the depth
    /// prior's, independent of everything else.
    pub(crate) fn add_point_at_clone(
        &mut self,
        k: usize,
        track_id: u64,
        ci: usize,
        zc: Vector2<f64>,
        depth: f64,
        log_depth_sigma: f64,
    ) {
        let noise = self.new_point_noise(k, &zc, log_depth_sigma);
        let none: SMatrix<f64, 3, 0> = SMatrix::zeros();
        let id = self.state.clones[ci].id;
        self.insert_point(
            k,
            track_id,
            zc,
            depth.ln(),
            &[],
            &none,
            noise,
            Some(id),
            false,
        );
    }

    pub(crate) fn add_triangulated_point(
        &mut self,
        k: usize,
        track_id: u64,
        z: Vector2<f64>,
        t: TriangulatedPoint,
    ) {
        self.insert_point(k, track_id, z, t.rho, &t.cols, &t.jx, t.noise, None, true);
    }

    /// Appends a point with parameters `(y0, ρ)` whose error is
    /// `jx · δx[cols] + noise`, `noise` independent of the state;
    /// `triangulated`, its rays have shown their parallax.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn insert_point<const C: usize>(
        &mut self,
        k: usize,
        track_id: u64,
        y0: Vector2<f64>,
        rho: f64,
        cols: &[usize],
        jx: &SMatrix<f64, 3, C>,
        noise: Matrix3<f64>,
        anchor_clone: Option<u64>,
        triangulated: bool,
    ) {
        let pss = self.state.cov.append(cols, jx, noise);
        let known = anchor_clone.is_none()
            && pss[(2, 2)] <= self.cfg.points.first_estimate_log_depth_sigma.powi(2);
        self.state.points.push(Point {
            track_id,
            camera: self.state.mounts[k].camera,
            world_from_anchor_body: self.state.world_from_body(&[0.0; POSE_MOUNT]),
            anchor_clone,
            y0,
            rho,
            first: known.then_some((y0, rho)),
            reference: false,
            depth_seen: triangulated || !self.cfg.points.depth_waits_for_baseline,
            rejections: 0,
            updates: 0,
        });
        self.stats.points_added += 1;
    }

    /// Frees the log-depth of each of camera `k`'s points seen now (`seen`:
    /// track id → normalised coordinates) whose baseline, the body's
    /// estimated motion since the point's anchor across its ray, is
    /// `points.depth_baseline_sigmas` of its own σ (for a point anchored
    /// at numbers: whose rays show a triangulation's parallax). Until then
    /// the log-depth is a consider state: an observation's Jacobian on it
    /// is that baseline, and while the baseline is no more than its own
    /// error (at rest, in a turn on the spot) an EKF that updates the depth
    /// through it learns the depth from the noise of the pose estimate, and
    /// then the translation from those depths.
    pub(crate) fn release_depths(&mut self, k: usize, seen: &HashMap<u64, [f64; 2]>) {
        let cam = self.state.mounts[k].camera;
        let now = self.state.world_from_camera(k, &[0.0; POSE_MOUNT]).rotation;
        let needed = self.cfg.points.depth_baseline_sigmas;
        let m = &self.state.mounts[k];
        let (r_bc, parallax) = (m.r_bc, PARALLAX_SIGMAS * m.sigma_n());
        let cb = self.state.clone_base();
        let cov = self.state.cov.full();
        let block =
            |a: usize, b: usize| -> Matrix3<f64> { cov.fixed_view::<3, 3>(a, b).into_owned() };
        let p_now = block(POS, POS);
        let mut release = Vec::new();
        for (i, pt) in self.state.points.iter().enumerate() {
            if pt.depth_seen || pt.camera != cam {
                continue;
            }
            let Some(z) = seen.get(&pt.track_id) else {
                continue;
            };
            let (anchor, ci) = self.state.anchor_of(pt);
            let ray = (now * Vector3::new(z[0], z[1], 1.0)).normalize();
            let Some(ci) = ci else {
                // Anchored at numbers, the anchor's error is in the
                // point's parameters and the baseline has no σ of its own:
                // the rays' parallax, as a triangulation wants it.
                let d1 =
                    (anchor.rotation * (r_bc * Vector3::new(pt.y0.x, pt.y0.y, 1.0))).normalize();
                if d1.cross(&ray).norm().atan2(d1.dot(&ray)) >= parallax {
                    release.push(i);
                }
                continue;
            };
            let delta = self.state.p - anchor.translation.vector;
            let across = delta - ray * ray.dot(&delta);
            let len = across.norm();
            if len <= 0.0 {
                continue;
            }
            let e = across / len;
            // Relative to a clone: the two positions' covariances less
            // twice their correlation.
            let c = cb + CLONE * ci + 3;
            let rel = p_now + block(c, c) - block(POS, c) - block(c, POS);
            let sigma2 = (e.transpose() * rel * e)[(0, 0)];
            if len >= needed * sigma2.max(0.0).sqrt() {
                release.push(i);
            }
        }
        for i in release {
            self.state.points[i].depth_seen = true;
        }
    }

    /// Removes points `idx` (indices into the points) from the state.
    pub(crate) fn remove_points(&mut self, idx: &[usize]) {
        let base = self.state.point_base();
        self.state.cov.marginalise(
            idx.iter()
                .flat_map(|&i| (0..3).map(move |d| base + 3 * i + d)),
        );
        let mut i = 0;
        self.state.points.retain(|_| {
            let k = !idx.contains(&i);
            i += 1;
            k
        });
        self.stats.points_dropped += idx.len() as u64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::*;

    #[test]
    fn a_track_no_clone_has_seen_waits_for_one() {
        let (mut f, z, zc, _) = filter_seeing_a_point_from_a_clone(Isometry3::identity());
        let seen: HashMap<u64, [f64; 2]> = [(7, [z.x, z.y])].into_iter().collect();
        f.tracks.insert(
            (0, 7),
            Track {
                frames: 5,
                last_pixel: [300.0, 200.0],
                last_z: Some(z),
                ..Track::default()
            },
        );
        let before = f.state.points.len();
        f.add_points(0, &seen);
        assert_eq!(
            f.state.points.len(),
            before,
            "entered with no clone to anchor at"
        );
        assert_eq!(f.stats.candidates_deferred, 1);
        // Seen by a clone, it enters anchored there (the fixture's poses
        // are too uncertain for its triangulation to be taken).
        let id = f.state.clones[0].id;
        f.tracks
            .get_mut(&(0, 7))
            .expect("the track")
            .at_clones
            .push((id, 0, zc));
        f.add_points(0, &seen);
        assert_eq!(f.state.points.len(), before + 1);
        assert_eq!(f.state.points[before].anchor_clone, Some(id));
        assert_eq!(f.stats.triangulations_declined, 1);
        // Without clones there is nothing to wait for.
        let (mut g, z, _, _) = filter_seeing_a_point_from_a_clone(Isometry3::identity());
        g.cfg.clones.window = 0;
        g.tracks.insert(
            (0, 7),
            Track {
                frames: 5,
                last_z: Some(z),
                ..Track::default()
            },
        );
        g.add_points(0, &seen);
        assert_eq!(g.state.points.len(), before + 1);
        assert_eq!(g.state.points[before].anchor_clone, None);
    }

    #[test]
    fn a_depth_prior_is_not_learnt_until_the_baseline_shows() {
        let (mut f, z, zc, _) = filter_seeing_a_point_from_a_clone(Isometry3::identity());
        f.add_point_at_clone(0, 7, 0, zc, 3.0, 1.0);
        let i = f.state.points.len() - 1;
        let rho = f.state.point_base() + 3 * i + 2;
        assert!(!f.state.points[i].depth_seen);
        assert!(f.state.consider_indices().contains(&rho));
        let seen: HashMap<u64, [f64; 2]> = [(7, [z.x, z.y])].into_iter().collect();
        // Back at the clone's position: no baseline at all.
        let moved = f.state.p;
        f.state.p = f.state.clones[0].p;
        f.release_depths(0, &seen);
        assert!(!f.state.points[i].depth_seen, "released without a baseline");
        // Far across the ray, many times the relative position's σ.
        f.state.p = f.state.clones[0].p + 50.0 * (moved - f.state.clones[0].p);
        f.release_depths(0, &seen);
        assert!(f.state.points[i].depth_seen, "held with a baseline");
        assert!(!f.state.consider_indices().contains(&rho));
        // A triangulated point's depth is free from the start.
        let (g, _) = filter_with_a_triangulated_point(Isometry3::identity());
        assert!(g.state.points.iter().all(|p| p.depth_seen));
    }

    #[test]
    fn point_initialisation_jacobian_is_consistent_with_the_model() {
        // A point added from a noiseless observation predicts that same
        // observation, and its covariance is positive definite.
        let mut f = moving_filter();
        let z = Vector2::new(0.1, -0.05);
        f.add_point(0, 7, z, 4.0, 1.0);
        let pt = f.state.points[0].clone();
        let pred = f.state.predict_obs(&pt, 0).expect("in front");
        assert!((pred.h - z).norm() < 1e-12);
        assert!((pred.camera_m.z - 4.0).abs() < 1e-9);
        let n = f.dim();
        let block = f.state.cov.full().view((n - 3, n - 3), (3, 3)).into_owned();
        assert!(block.cholesky().is_some());
    }
}
