//! Triangulation: the depth a track's rays give, the point's parameters
//! as a function of the states they came from, and whether that depth is
//! known well enough to enter with.

use crate::filter::Filter;
use crate::numeric::numeric_jacobian;
use crate::state::layout::{CLONE, MOUNT, POSE_MOUNT};
use nalgebra::{Isometry3, Matrix3, Matrix4, SMatrix, Vector2, Vector3};

/// Nearer than this, a triangulated point is taken for a track that slid.
pub(crate) const MIN_TRIANGULATED_DEPTH_M: f64 = 0.2;

/// The states a triangulated point depends on: the pose now, the mounting
/// of the camera that sees it now and the time offset, the clone it was
/// seen from, and the mounting of the camera that saw it there.
pub(crate) const TRIANGULATION_STATES: usize = POSE_MOUNT + CLONE + MOUNT;

/// A triangulated point's parameters `(y0, ρ)` (y0 the current
/// observation) and their error, `jx · δx[cols] + noise`. When the clone's
/// view is the same camera's, the last [`MOUNT`] columns of `jx` are zero
/// (that camera's mounting is in the first [`POSE_MOUNT`]).
pub(crate) struct TriangulatedPoint {
    pub(crate) rho: f64,
    pub(crate) cols: Vec<usize>,
    pub(crate) jx: SMatrix<f64, 3, TRIANGULATION_STATES>,
    pub(crate) noise: Matrix3<f64>,
}

/// What the first and the current ray of a track say about its point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Triangulation {
    /// Depth along the current ray (its uncertainty comes from the
    /// initialisation Jacobian, see `Filter::add_triangulated_point`).
    Depth(f64),
    /// Too little parallax to say more than the prior.
    NoParallax,
    /// The rays miss each other, or meet behind a camera: no static point
    /// explains the track (a tracker that slid, a spot on the lens).
    Inconsistent,
}

/// The parallax, in units of the pixel noise (normalised), below which
/// two rays give a depth no better than the prior: a few pixels.
pub(crate) const PARALLAX_SIGMAS: f64 = 8.0;

/// The depth along the current ray `z` (camera `world_from_camera`) of the
/// point also seen along `first` (origin, direction in the world), by the
/// midpoint of the two rays; `sigma_n`, the ray noise, sets what counts as
/// parallax and as a miss.
pub(crate) fn triangulate(
    first: (Vector3<f64>, Vector3<f64>),
    world_from_camera: &Isometry3<f64>,
    z: Vector2<f64>,
    sigma_n: f64,
) -> Triangulation {
    let (o1, d1) = first;
    let o2 = world_from_camera.translation.vector;
    let ray = Vector3::new(z.x, z.y, 1.0);
    let d2 = world_from_camera.rotation * ray.normalize();
    let parallax = d1.cross(&d2).norm().atan2(d1.dot(&d2));
    if parallax < PARALLAX_SIGMAS * sigma_n {
        return Triangulation::NoParallax;
    }
    // Closest points of the two rays: o1 + s·d1 ≈ o2 + t·d2.
    let w = o1 - o2;
    let b = d1.dot(&d2);
    let den = 1.0 - b * b;
    if den < 1e-12 {
        return Triangulation::NoParallax;
    }
    let t = (d2.dot(&w) - b * d1.dot(&w)) / den;
    let s = (b * d2.dot(&w) - d1.dot(&w)) / den;
    if t <= 0.0 || s <= 0.0 {
        return Triangulation::Inconsistent;
    }
    // The rays' miss distance as an angle seen from the nearer camera: a
    // static point leaves only the ray noise and the drift of the pose
    // estimate over the track's life, well under this.
    let miss = ((o1 + s * d1) - (o2 + t * d2)).norm() / s.min(t);
    if miss > 12.0 * sigma_n {
        return Triangulation::Inconsistent;
    }
    // Range along the normalised ray → depth along the optical axis.
    let depth = t / ray.norm();
    // Parallax without the baseline to make it: the track moved while the
    // camera did not (a tracker sliding while the vehicle stands still).
    // Taken as a point, it would sit centimetres from the lens and pull the
    // velocity after it.
    if depth < MIN_TRIANGULATED_DEPTH_M {
        return Triangulation::Inconsistent;
    }
    Triangulation::Depth(depth)
}

impl Filter {
    /// A point triangulated between clone `ci`, where camera `kc` saw the
    /// track at `zc`, and camera `k` now: its parameters are a function of
    /// the two poses, the mountings and the two observations, so the point
    /// enters correlated with the baseline's own error and the scale it
    /// implies is not counted as news. With `kc` another camera of the
    /// rig (stereo), the baseline is the two mountings' as much as the
    /// motion's, and a point has a depth from its first clone even when
    /// the rig has not moved. `None` when the parameters are not finite.
    pub(crate) fn triangulated_point(
        &self,
        k: usize,
        z: Vector2<f64>,
        (ci, kc, zc): (usize, usize, Vector2<f64>),
        depth: f64,
    ) -> Option<TriangulatedPoint> {
        // dx: pose, mounting and time offset (13), clone (6), the clone
        // camera's mounting (6, unused when it is camera `k`), then the
        // noise of the current and of the clone's observation (2 + 2).
        const X: usize = TRIANGULATION_STATES;
        let anchor_inv = self.state.world_from_body(&[0.0; POSE_MOUNT]).inverse();
        let params = |dx: &[f64; X + 4]| -> Vector3<f64> {
            let mut pm = [0.0; POSE_MOUNT];
            pm.copy_from_slice(&dx[..POSE_MOUNT]);
            let mut pc = [0.0; POSE_MOUNT + CLONE];
            pc.copy_from_slice(&dx[..POSE_MOUNT + CLONE]);
            if kc != k {
                // The clone camera's own mounting: dx[6..12] of a pose-mount
                // perturbation is the mounting's.
                pc[6..12].copy_from_slice(&dx[POSE_MOUNT + CLONE..X]);
            }
            let now = self.state.world_from_camera(k, &pm);
            let then = self.state.world_from_clone_camera(kc, ci, &pc);
            let d2 = now.rotation * Vector3::new(z.x + dx[X], z.y + dx[X + 1], 1.0);
            let d1 = then.rotation * Vector3::new(zc.x + dx[X + 2], zc.y + dx[X + 3], 1.0);
            let w = then.translation.vector - now.translation.vector;
            // Closest point of the current ray to the clone's ray.
            let (a, b, c) = (d1.dot(&d1), d1.dot(&d2), d2.dot(&d2));
            let den = a * c - b * b;
            let t = if den.abs() > 1e-15 {
                (a * d2.dot(&w) - b * d1.dot(&w)) / den
            } else {
                depth
            };
            let xw = now.translation.vector + t * d2;
            let anchor_camera_inv = self.state.body_from_camera(k, &pm).inverse() * anchor_inv;
            let xa = anchor_camera_inv * nalgebra::Point3::from(xw);
            Vector3::new(xa.x / xa.z, xa.y / xa.z, xa.z.ln())
        };
        let j = numeric_jacobian(&params);
        let base = params(&[0.0; X + 4]);
        let jx: SMatrix<f64, 3, X> = j.fixed_columns::<X>(0).into_owned();
        let jn: SMatrix<f64, 3, 4> = j.fixed_columns::<4>(X).into_owned();
        let mut obs_noise: Matrix4<f64> = Matrix4::zeros();
        obs_noise
            .fixed_view_mut::<2, 2>(0, 0)
            .copy_from(&self.state.mounts[k].noise_at(&z));
        obs_noise
            .fixed_view_mut::<2, 2>(2, 2)
            .copy_from(&self.state.mounts[kc].noise_at(&zc));
        let noise: Matrix3<f64> = jn * obs_noise * jn.transpose();
        let cb = self.state.clone_base() + CLONE * ci;
        let mut cols = self.state.pose_mount_columns(k).to_vec();
        cols.extend(cb..cb + CLONE);
        // The same camera: its mounting's columns again, with zero
        // coefficients, so the layout is one whatever the view.
        let mc = self.state.mount_index(kc);
        cols.extend(mc..mc + MOUNT);
        let rho = base.z;
        if !rho.is_finite() {
            return None;
        }
        Some(TriangulatedPoint {
            rho,
            cols,
            jx,
            noise,
        })
    }

    /// Whether a triangulation knows its log-depth (through the baseline's
    /// error and the pixel noise) as well as a point whose Jacobians the
    /// filter freezes at their first estimate. A looser one is no better
    /// than the depth prior, and worse for the filter: a track is tried at
    /// every frame and taken the first time its parallax clears the bar,
    /// so its measured parallax is most often one the noise has pushed up
    /// (our reading of the recorded trajectories' over-confidence before
    /// this bar): the point comes in nearer than it is, sure of it, and
    /// with every other such point tells the filter the scene is smaller
    /// than it is.
    pub(crate) fn precise_triangulation(&self, t: &TriangulatedPoint) -> bool {
        self.log_depth_sigma(t) <= self.cfg.points.first_estimate_log_depth_sigma
    }

    /// The σ of a triangulation's log-depth, from the state's covariance
    /// (flushed) and the pixel noise.
    pub(crate) fn log_depth_sigma(&self, t: &TriangulatedPoint) -> f64 {
        debug_assert!(self.state.cov.is_flushed());
        let mut var = t.noise[(2, 2)];
        // The same camera's view leaves a block of exact zeros.
        let used: Vec<(f64, usize)> = t
            .cols
            .iter()
            .enumerate()
            .map(|(a, &ca)| (t.jx[(2, a)], ca))
            .filter(|(j, _)| *j != 0.0)
            .collect();
        for &(ja, ca) in &used {
            for &(jb, cb) in &used {
                var += ja * self.state.cov.get(ca, cb) * jb;
            }
        }
        var.max(0.0).sqrt()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::*;

    #[test]
    fn a_triangulation_looser_than_a_known_depth_is_declined() {
        // 0.7 m of baseline to a point at 3 m: the rays meet at 13°.
        let (mut f, z, zc, _) = filter_seeing_a_point_from_a_clone(Isometry3::identity());
        let t = f.triangulated_point(0, z, (0, 0, zc), 1.0).expect("finite");
        // Just after the start the baseline is known to decimetres, and so
        // is the depth to a fraction of itself.
        let loose = f.log_depth_sigma(&t);
        assert!(loose > 0.5, "{loose}");
        assert!(!f.precise_triangulation(&t));
        // With the poses known, only the pixel noise is left: σ of about
        // a hundredth.
        *f.state.cov.full_mut() *= 1e-8;
        let t = f.triangulated_point(0, z, (0, 0, zc), 1.0).expect("finite");
        let tight = f.log_depth_sigma(&t);
        assert!(
            tight < 0.5 * f.cfg.points.first_estimate_log_depth_sigma,
            "{tight}"
        );
        assert!(f.precise_triangulation(&t));
        // The same point seen again from a tenth of that baseline: the
        // pixel noise alone makes it too loose.
        let now = f.state.world_from_camera(0, &[0.0; POSE_MOUNT]);
        let then = f
            .state
            .world_from_clone_camera(0, 0, &[0.0; POSE_MOUNT + CLONE]);
        let xw = then * nalgebra::Point3::new(zc.x * 3.0, zc.y * 3.0, 3.0);
        let near = Isometry3::from_parts(
            Translation3::from(then.translation.vector.lerp(&now.translation.vector, 0.1)),
            now.rotation,
        );
        let body_from_camera = f.state.body_from_camera(0, &[0.0; POSE_MOUNT]);
        let body = near * body_from_camera.inverse();
        f.state.p = body.translation.vector;
        f.state.r = body.rotation;
        let c = near.inverse() * xw;
        let z_near = Vector2::new(c.x / c.z, c.y / c.z);
        let t = f
            .triangulated_point(0, z_near, (0, 0, zc), 1.0)
            .expect("finite");
        let short = f.log_depth_sigma(&t);
        assert!(
            short > f.cfg.points.first_estimate_log_depth_sigma,
            "{short} (at the full baseline {tight})"
        );
        assert!(!f.precise_triangulation(&t));
        // And its depth is still where the rays meet.
        let xa = f.state.world_from_body(&[0.0; POSE_MOUNT]).inverse() * xw;
        let xa = body_from_camera.inverse() * xa;
        assert!(
            (t.rho - xa.z.ln()).abs() < 1e-6,
            "{} against {}",
            t.rho,
            xa.z.ln()
        );
    }

    #[test]
    fn a_point_triangulated_from_a_clone_is_where_the_rays_meet() {
        let (f, xw) = filter_with_a_triangulated_point(Isometry3::identity());
        assert_eq!(f.state.points.len(), 1);
        let pt = &f.state.points[0];
        assert_eq!(pt.anchor_clone, None);
        let est = f.state.point_world_of(pt).expect("a camera");
        assert!((est - xw).norm() < 1e-9, "{est} against {xw}");
        // It enters correlated with the clone it was triangulated from:
        // the clone's position error moves the point's inverse depth.
        let n = f.dim();
        let cb = f.state.clone_base();
        let corr: f64 = (0..3)
            .map(|d| f.state.cov.get(n - 1, cb + 3 + d).abs())
            .sum();
        assert!(corr > 1e-8, "no correlation with the clone: {corr}");
        assert!(f.state.cov.full().clone().cholesky().is_some());
    }

    /// A rig of two cameras standing where its one clone was taken, its
    /// state known but for the mountings, each to `mount_sigma` (radians,
    /// metres): the second camera saw a point at 1.5 m at the clone, the
    /// first sees it now.
    fn still_stereo_rig(mount_sigma: f64) -> (Filter, Vector2<f64>, Vector2<f64>, f64) {
        let mut f = moving_filter_with(vec![first_camera(), second_camera()]);
        f.state.gravity = Vector3::new(1.5, -2.0, -9.5).normalize() * 9.81;
        f.predict_to(200_000_000);
        f.state.flush();
        f.maybe_clone().expect("a first clone");
        *f.state.cov.full_mut() *= 1e-8;
        for k in 0..2 {
            let m = f.state.mount_index(k);
            for i in m..m + MOUNT {
                f.state.cov.full_mut()[(i, i)] = mount_sigma * mount_sigma;
            }
        }
        let now = f.state.world_from_camera(0, &[0.0; POSE_MOUNT]);
        let xw = now * nalgebra::Point3::new(0.2, -0.1, 1.5);
        let then = f
            .state
            .world_from_clone_camera(1, 0, &[0.0; POSE_MOUNT + CLONE])
            .inverse()
            * xw;
        let xc = now.inverse() * xw;
        let z = Vector2::new(xc.x / xc.z, xc.y / xc.z);
        let zc = Vector2::new(then.x / then.z, then.y / then.z);
        (f, z, zc, xc.z)
    }

    #[test]
    fn a_second_camera_gives_a_still_rig_its_depth() {
        let (f, z, zc, depth) = still_stereo_rig(1e-4);
        // The motion gives no depth: the same camera, the same pose.
        let own = f
            .state
            .world_from_clone_camera(0, 0, &[0.0; POSE_MOUNT + CLONE]);
        let ray = own.rotation * Vector3::new(z.x, z.y, 1.0).normalize();
        let now = f.state.world_from_camera(0, &[0.0; POSE_MOUNT]);
        let sn = f.state.mounts[0].sigma_n();
        assert_eq!(
            triangulate((own.translation.vector, ray), &now, z, sn),
            Triangulation::NoParallax
        );
        // The second camera's view does, through both mountings.
        let t = f.triangulated_point(0, z, (0, 1, zc), 1.0).expect("finite");
        assert!(
            (t.rho - depth.ln()).abs() < 1e-6,
            "{} against {}",
            t.rho,
            depth.ln()
        );
        let m1 = f.state.mount_index(1);
        assert_eq!(
            t.cols[POSE_MOUNT + CLONE..],
            (m1..m1 + MOUNT).collect::<Vec<_>>()[..]
        );
        let second: f64 = (0..MOUNT)
            .map(|i| t.jx[(2, POSE_MOUNT + CLONE + i)].abs())
            .sum();
        assert!(
            second > 0.1,
            "the depth does not see the second mounting: {second}"
        );
        assert!(f.precise_triangulation(&t), "σ {}", f.log_depth_sigma(&t));
        // With the mountings known to a centimetre and 0.6°, the
        // baseline's own error is most of the depth's: declined.
        let (f, z, zc, _) = still_stereo_rig(0.01);
        let t = f.triangulated_point(0, z, (0, 1, zc), 1.0).expect("finite");
        assert!(!f.precise_triangulation(&t), "σ {}", f.log_depth_sigma(&t));
    }

    #[test]
    fn triangulation_refuses_tracks_no_static_point_explains() {
        let sn = 0.7 / 458.0;
        let x = Vector3::new(0.3, -0.2, 4.0);
        let first = (Vector3::zeros(), x.normalize());
        // A static point seen again from 0.5 m to the side.
        let cam = Isometry3::translation(0.5, 0.0, 0.0);
        let xc = x - Vector3::new(0.5, 0.0, 0.0);
        let z = Vector2::new(xc.x / xc.z, xc.y / xc.z);
        match triangulate(first, &cam, z, sn) {
            Triangulation::Depth(d) => assert!((d - 4.0).abs() < 1e-9, "depth {d}"),
            other => panic!("{other:?}"),
        }
        // The same parallax with the camera standing still: the track slid.
        let still = Isometry3::translation(1e-4, 0.0, 0.0);
        assert_eq!(
            triangulate(first, &still, z, sn),
            Triangulation::Inconsistent
        );
        // Moved across the epipolar line by 20 px: the rays miss.
        let off = Vector2::new(z.x, z.y + 20.0 / 458.0);
        assert_eq!(
            triangulate(first, &cam, off, sn),
            Triangulation::Inconsistent
        );
        // Too little baseline and parallax to say anything.
        let near = Isometry3::translation(1e-3, 0.0, 0.0);
        let xn = x - Vector3::new(1e-3, 0.0, 0.0);
        let zn = Vector2::new(xn.x / xn.z, xn.y / xn.z);
        assert_eq!(triangulate(first, &near, zn, sn), Triangulation::NoParallax);
    }
}
