//! The multi-state-constraint update (Mourikis & Roumeliotis 2007) for
//! the tracks that are not points in the state.
//!
//! A track that is not a point leaves, at each pose clone that saw it, one
//! observation (`Track::at_clones`). When the track ends, or once the
//! whole clone window has seen it, those observations are used once:
//!
//! 1. its point is triangulated from the clones' cameras (anchored inverse
//!    depth, Gauss-Newton), and refused if it is not in front of every one
//!    of them or nearer than a track that slid;
//! 2. each observation is linearised in the clone's pose, the camera's
//!    mounting and the point, and whitened by its noise (the learnt pixel
//!    noise through the lens, `Mount::noise_at`);
//! 3. the stack is projected onto the left null space of its point
//!    Jacobian (Givens rotations): what is left depends on the clones and
//!    the mounting only, to first order not on where the point is;
//! 4. a χ² gate at `window.chi2_quantile` of its `2m − 3` degrees of
//!    freedom refuses tracks no static point explains;
//! 5. the tracks of the frame are stacked, QR-compressed when taller than
//!    the window's columns, and update the state as one EKF update.
//!
//! The clones are the body poses at the images' times, so the time offset
//! reaches this update through them (see [`crate::clones`]): no column of
//! its own. The points in the state stay the paper's log-depth points with
//! their gauge; this is a hybrid, as OpenVINS's SLAM and MSCKF features
//! are.

use crate::filter::Filter;
use crate::so3::skew;
use crate::state::layout::{CLONE, MOUNT, POSE_MOUNT};
use nalgebra::{DMatrix, DVector, Isometry3, Matrix2x3, Matrix3, Vector2, Vector3};
use serde::{Deserialize, Serialize};

/// The multi-state-constraint update's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WindowOptions {
    /// Use the tracks that are not points in the state through the clone
    /// window. Off, their observations are thrown away (the paper's
    /// filter).
    pub enabled: bool,
    /// Fewest clones that must have seen a track for it to be used: two
    /// rays leave one constraint and no check, so a track that slid
    /// passes them.
    pub min_clones: usize,
    /// The χ² gate's quantile, of the `2m − 3` degrees of freedom of a
    /// track seen by `m` clones.
    pub chi2_quantile: f64,
    /// Nearer than this to any of its cameras, a triangulated point is
    /// taken for a track that slid, m.
    pub min_depth_m: f64,
    /// The most a track's triangulated inverse depth may be uncertain,
    /// relative to itself (1σ under the pixel noise): its Jacobians on the
    /// clones' translations scale with the inverse depth. A track seen
    /// from one place (at rest, in a turn on the spot) fits its depth to
    /// the noise and to the clones' estimated motion, and would read a
    /// baseline out of nothing.
    pub max_depth_rel_sigma: f64,
    /// A track id that the first camera and another camera both see at
    /// one instant names one point: a stereo tracker matched it across
    /// the cameras (isfm's `StereoKltTracker`, `isfm sim
    /// --stereo-matched`). The other camera's views then join the first
    /// camera's track here, and give its point the stereo baseline from
    /// the first clone on; while either camera has the point in the
    /// state, the other camera's views are its own track, as without
    /// stereo. Off (the bus contract: ids are unique within one camera's
    /// stream only), each camera's tracks are its own.
    pub stereo: bool,
}

impl Default for WindowOptions {
    fn default() -> Self {
        WindowOptions {
            enabled: true,
            min_clones: 3,
            chi2_quantile: 0.95,
            min_depth_m: 0.2,
            max_depth_rel_sigma: 0.1,
            stereo: false,
        }
    }
}

/// One track's observations at the clones: clone id, the index of the
/// camera (its mounting) that saw it, normalised coordinates. With
/// `window.stereo` a track of the first camera holds the other cameras'
/// observations of its point too.
pub(crate) type WindowTrack = Vec<(u64, usize, Vector2<f64>)>;

/// A window track's observations at the clones still in the state:
/// clone index, camera index, normalised coordinates.
pub(crate) type Found = [(usize, usize, Vector2<f64>)];

/// What one frame's window update did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct WindowReport {
    /// Tracks that updated the state.
    pub(crate) used: usize,
    /// Tracks refused by the χ² gate.
    pub(crate) gated: usize,
    /// Tracks whose point could not be triangulated.
    pub(crate) untriangulated: usize,
}

/// One track's constraint on the window: whitened (unit noise), on the
/// columns of [`Filter::window_columns`].
pub(crate) struct Constraint {
    pub(crate) h: DMatrix<f64>,
    pub(crate) r: DVector<f64>,
}

/// `∂(x/z, y/z)/∂(x, y, z)` at `p`.
fn projection_jacobian(p: &Vector3<f64>) -> Matrix2x3<f64> {
    let iz = 1.0 / p.z;
    Matrix2x3::new(iz, 0.0, -p.x * iz * iz, 0.0, iz, -p.y * iz * iz)
}

/// The point seen from the cameras `cams` (world from camera) along `zs`,
/// by Gauss-Newton on its inverse depth anchored at the first camera
/// (well conditioned for far points, whose depth the rays barely give).
/// `None` if it does not converge in front of every camera, beyond
/// `min_depth`.
pub(crate) fn triangulate_rays(
    cams: &[Isometry3<f64>],
    zs: &[Vector2<f64>],
    min_depth: f64,
) -> Option<RayPoint> {
    let anchor = cams.first()?;
    let ra = anchor.rotation.to_rotation_matrix().into_inner();
    let oa = anchor.translation.vector;
    // Each camera's view of the anchor's frame: `ρ·p_j = R_ja·(α, β, 1) +
    // ρ·t_j`, whose projection does not depend on the scale.
    let rel: Vec<(Matrix3<f64>, Vector3<f64>)> = cams
        .iter()
        .map(|c| {
            let rt = c.rotation.to_rotation_matrix().into_inner().transpose();
            (rt * ra, rt * (oa - c.translation.vector))
        })
        .collect();
    // Start from the two rays farthest apart in time, by their midpoint.
    let mut x = Vector3::new(zs[0].x, zs[0].y, 0.2);
    let last = cams.len() - 1;
    {
        let d1 = ra * Vector3::new(zs[0].x, zs[0].y, 1.0);
        let c2 = &cams[last];
        let d2 = c2.rotation * Vector3::new(zs[last].x, zs[last].y, 1.0);
        let w = oa - c2.translation.vector;
        let (a, b, c) = (d1.dot(&d1), d1.dot(&d2), d2.dot(&d2));
        let den = a * c - b * b;
        if den > 1e-12 {
            let s = (b * d2.dot(&w) - c * d1.dot(&w)) / den;
            if s > 0.0 {
                x.z = 1.0 / s;
            }
        }
    }
    let mut lambda = 1e-6;
    let cost = |x: &Vector3<f64>| -> Option<f64> {
        let mut c = 0.0;
        for ((r, t), z) in rel.iter().zip(zs) {
            let q = r * Vector3::new(x.x, x.y, 1.0) + x.z * t;
            if q.z <= 1e-9 {
                return None;
            }
            c += (z - Vector2::new(q.x / q.z, q.y / q.z)).norm_squared();
        }
        Some(c)
    };
    let mut c0 = cost(&x)?;
    for _ in 0..15 {
        let mut jtj = Matrix3::zeros();
        let mut jtr = Vector3::zeros();
        for ((r, t), z) in rel.iter().zip(zs) {
            let q = r * Vector3::new(x.x, x.y, 1.0) + x.z * t;
            let dq =
                Matrix3::from_columns(&[r.column(0).into_owned(), r.column(1).into_owned(), *t]);
            let pj = projection_jacobian(&q);
            let j = pj * dq;
            let e = z - Vector2::new(q.x / q.z, q.y / q.z);
            jtj += j.transpose() * j;
            jtr += j.transpose() * e;
        }
        let mut damped = jtj;
        for d in 0..3 {
            damped[(d, d)] *= 1.0 + lambda;
        }
        let step = damped.try_inverse()? * jtr;
        let next = x + step;
        match cost(&next) {
            Some(c) if c <= c0 => {
                x = next;
                lambda = (lambda * 0.1).max(1e-9);
                let done = c0 - c < 1e-12 * c0.max(1e-30) || step.norm() < 1e-10;
                c0 = c;
                if done {
                    break;
                }
            }
            _ => lambda *= 10.0,
        }
    }
    // The point in the world, and in front of every camera.
    if !(x.z.is_finite() && x.z > 0.0) {
        return None;
    }
    // How well the rays give the inverse depth: `(JᵀJ)⁻¹` at the solution
    // is its covariance under unit noise on the normalised coordinates.
    let mut jtj = Matrix3::zeros();
    for (r, t) in &rel {
        let q = r * Vector3::new(x.x, x.y, 1.0) + x.z * t;
        let dq = Matrix3::from_columns(&[r.column(0).into_owned(), r.column(1).into_owned(), *t]);
        let j = projection_jacobian(&q) * dq;
        jtj += j.transpose() * j;
    }
    let rho_rel_sigma = jtj
        .try_inverse()
        .map_or(f64::INFINITY, |c| c[(2, 2)].max(0.0).sqrt() / x.z);
    let p = oa + ra * Vector3::new(x.x, x.y, 1.0) / x.z;
    cams.iter()
        .all(|c| (c.inverse() * nalgebra::Point3::from(p)).z > min_depth)
        .then_some(p)
        .filter(|p| p.iter().all(|v| v.is_finite()))
        .map(|world| RayPoint {
            world,
            rho_rel_sigma,
        })
}

/// A point triangulated from rays.
#[derive(Clone, Copy, Debug)]
pub(crate) struct RayPoint {
    /// Where it is, in the world.
    pub(crate) world: Vector3<f64>,
    /// The σ of its inverse depth in the first camera, relative to the
    /// inverse depth, per unit σ of the normalised coordinates: times the
    /// pixel noise (normalised), how well the rays' parallax fixes it.
    pub(crate) rho_rel_sigma: f64,
}

/// The `p` quantile of χ² with `dof` degrees of freedom (exact up to 2,
/// Wilson–Hilferty above: within a per cent from 3 dof up).
pub(crate) fn chi2_quantile(dof: usize, p: f64) -> f64 {
    match dof {
        // Exact where the approximation is worst.
        0 | 1 => return normal_quantile(0.5 + 0.5 * p).powi(2),
        2 => return -2.0 * (1.0 - p).max(1e-300).ln(),
        _ => {}
    }
    let k = dof as f64;
    let z = normal_quantile(p);
    let a = 2.0 / (9.0 * k);
    k * (1.0 - a + z * a.sqrt()).powi(3)
}

/// The standard normal's `p` quantile (Acklam's rational approximation,
/// relative error below 1.2e-9).
fn normal_quantile(p: f64) -> f64 {
    let p = p.clamp(1e-12, 1.0 - 1e-12);
    const A: [f64; 6] = [
        -3.969_683_028_665_376e1,
        2.209_460_984_245_205e2,
        -2.759_285_104_469_687e2,
        1.383_577_518_672_69e2,
        -3.066_479_806_614_716e1,
        2.506_628_277_459_239,
    ];
    const B: [f64; 5] = [
        -5.447_609_879_822_406e1,
        1.615_858_368_580_409e2,
        -1.556_989_798_598_866e2,
        6.680_131_188_771_972e1,
        -1.328_068_155_288_572e1,
    ];
    const C: [f64; 6] = [
        -7.784_894_002_430_293e-3,
        -3.223_964_580_411_365e-1,
        -2.400_758_277_161_838,
        -2.549_732_539_343_734,
        4.374_664_141_464_968,
        2.938_163_982_698_783,
    ];
    const D: [f64; 4] = [
        7.784_695_709_041_462e-3,
        3.224_671_290_700_398e-1,
        2.445_134_137_142_996,
        3.754_408_661_907_416,
    ];
    let tail = |q: f64| {
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    };
    if p < 0.02425 {
        tail((-2.0 * p.ln()).sqrt())
    } else if p > 1.0 - 0.02425 {
        -tail((-2.0 * (1.0 - p).ln()).sqrt())
    } else {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    }
}

/// Projects `[h_f | h_x | r]` onto the left null space of `h_f` (2m×3)
/// by Givens rotations that zero `h_f` below its diagonal; returns the
/// last `2m − 3` rows of `h_x` and `r`. An orthonormal projection: unit
/// noise stays unit noise.
pub(crate) fn null_space_project(
    mut hf: DMatrix<f64>,
    mut hx: DMatrix<f64>,
    mut r: DVector<f64>,
) -> (DMatrix<f64>, DVector<f64>) {
    let rows = hf.nrows();
    let cols_f = hf.ncols();
    for c in 0..cols_f {
        for m in (c + 1..rows).rev() {
            let (a, b) = (hf[(m - 1, c)], hf[(m, c)]);
            if b == 0.0 {
                continue;
            }
            let rho = a.hypot(b);
            let (cs, sn) = (a / rho, b / rho);
            let rot = |mat: &mut DMatrix<f64>, from: usize| {
                for j in from..mat.ncols() {
                    let (u, v) = (mat[(m - 1, j)], mat[(m, j)]);
                    mat[(m - 1, j)] = cs * u + sn * v;
                    mat[(m, j)] = -sn * u + cs * v;
                }
            };
            rot(&mut hf, c);
            rot(&mut hx, 0);
            let (u, v) = (r[m - 1], r[m]);
            r[m - 1] = cs * u + sn * v;
            r[m] = -sn * u + cs * v;
        }
    }
    let keep = rows.saturating_sub(cols_f);
    (
        hx.rows(cols_f, keep).into_owned(),
        r.rows(cols_f, keep).into_owned(),
    )
}

impl Filter {
    /// The error-state columns the window update measures: every
    /// camera's mounting (a track of one camera leaves the others' at
    /// zero), then every clone.
    pub(crate) fn window_columns(&self) -> Vec<usize> {
        let mi = self.state.mount_index(0);
        let cb = self.state.clone_base();
        (mi..mi + MOUNT * self.state.mounts.len())
            .chain(cb..cb + CLONE * self.state.clones.len())
            .collect()
    }

    /// A track's observations at the clones still in the state: clone
    /// index, normalised coordinates.
    fn found_at_clones(&self, track: &WindowTrack) -> Vec<(usize, usize, Vector2<f64>)> {
        track
            .iter()
            .filter_map(|(id, k, z)| {
                let ci = self.state.clones.iter().position(|c| c.id == *id)?;
                (*k < self.state.mounts.len()).then_some((ci, *k, *z))
            })
            .collect()
    }

    /// A track's constraint on the window (see the module's steps 1–3),
    /// `None` if fewer than `window.min_clones` clones saw it or no point
    /// explains it. A second camera's view at a clone adds the stereo
    /// baseline to the triangulation and two rows to the constraint, not
    /// a clone.
    pub(crate) fn window_constraint(&self, track: &WindowTrack) -> Option<Constraint> {
        let found = self.found_at_clones(track);
        let mut clones: Vec<usize> = found.iter().map(|f| f.0).collect();
        clones.sort_unstable();
        clones.dedup();
        if clones.len() < self.cfg.window.min_clones.max(2) {
            return None;
        }
        let cams: Vec<Isometry3<f64>> = found
            .iter()
            .map(|(ci, k, _)| {
                self.state
                    .world_from_clone_camera(*k, *ci, &[0.0; POSE_MOUNT + CLONE])
            })
            .collect();
        let zs: Vec<Vector2<f64>> = found.iter().map(|f| f.2).collect();
        let point = triangulate_rays(&cams, &zs, self.cfg.window.min_depth_m)?;
        let sn = found
            .iter()
            .map(|f| self.state.mounts[f.1].sigma_n())
            .fold(0.0, f64::max);
        if point.rho_rel_sigma * sn > self.cfg.window.max_depth_rel_sigma {
            return None;
        }
        self.constraint_at(&found, &point.world)
    }

    /// The whitened, stacked observations `found` of a point at `point` in
    /// the world: their residuals, Jacobians on the window's columns and on
    /// the point. `None` if the point is behind a camera.
    pub(crate) fn linearise_track(
        &self,
        found: &Found,
        point: &Vector3<f64>,
    ) -> Option<(DMatrix<f64>, DMatrix<f64>, DVector<f64>)> {
        let rows = 2 * found.len();
        let mounts = MOUNT * self.state.mounts.len();
        let ncols = mounts + CLONE * self.state.clones.len();
        let mut hf = DMatrix::zeros(rows, 3);
        let mut hx = DMatrix::zeros(rows, ncols);
        let mut r = DVector::zeros(rows);
        for (j, (ci, k, z)) in found.iter().enumerate() {
            let m = &self.state.mounts[*k];
            let rbc_t = m.r_bc.to_rotation_matrix().into_inner().transpose();
            let c = &self.state.clones[*ci];
            let rb_t = c.r.to_rotation_matrix().into_inner().transpose();
            // The point in the clone's body, then in its camera. (At the
            // clones' first estimates instead, OpenVINS's FEJ, `circle`
            // drifted further and the recorded trajectories' NEES grew:
            // the rest of the filter linearises at its current estimate.)
            let q = rb_t * (point - c.p);
            let pc = rbc_t * (q - m.p_bc);
            if pc.z <= 1e-9 {
                return None;
            }
            let proj = projection_jacobian(&pc);
            let e = z - Vector2::new(pc.x / pc.z, pc.y / pc.z);
            // Whitened by the observation's noise: `L⁻¹` of its Cholesky
            // factor, so that what follows has unit noise.
            let w = m.noise_at(z).cholesky()?.l().try_inverse()?;
            let wp = w * proj;
            let blocks = [
                (MOUNT * k, wp * skew(&pc)),
                (MOUNT * k + 3, -wp * rbc_t),
                (mounts + CLONE * ci, wp * rbc_t * skew(&q)),
                (mounts + CLONE * ci + 3, -wp * rbc_t * rb_t),
            ];
            for (at, b) in blocks {
                hx.view_mut((2 * j, at), (2, 3)).copy_from(&b);
            }
            hf.view_mut((2 * j, 0), (2, 3))
                .copy_from(&(wp * rbc_t * rb_t));
            r.rows_mut(2 * j, 2).copy_from(&(w * e));
        }
        Some((hf, hx, r))
    }

    /// [`Filter::linearise_track`] projected onto the left null space of
    /// the point's Jacobian.
    pub(crate) fn constraint_at(&self, found: &Found, point: &Vector3<f64>) -> Option<Constraint> {
        let (hf, hx, r) = self.linearise_track(found, point)?;
        let (h, r) = null_space_project(hf, hx, r);
        Some(Constraint { h, r })
    }

    /// The tracks of camera `k` the window update takes at this frame: those
    /// that `ended`, and those the whole clone window has seen (their
    /// observations are taken from them: each is used once). Points in
    /// the state are not among them.
    pub(crate) fn window_tracks_due(
        &mut self,
        k: usize,
        ended: Vec<WindowTrack>,
    ) -> Vec<WindowTrack> {
        if !self.cfg.window.enabled {
            return Vec::new();
        }
        let cam = self.state.mounts[k].camera;
        let full = self.cfg.clones.window.max(2);
        let in_state = self.state.point_tracks(cam);
        let mut due: Vec<(u64, WindowTrack)> = self
            .tracks
            .iter_mut()
            .filter(|((c, id), t)| {
                // Its own camera's views: one per clone.
                *c == cam
                    && !in_state.contains(id)
                    && t.at_clones.iter().filter(|o| o.1 == k).count() >= full
            })
            .map(|((_, id), t)| (*id, std::mem::take(&mut t.at_clones)))
            .collect();
        due.sort_by_key(|d| d.0);
        let mut out = ended;
        out.extend(due.into_iter().map(|d| d.1));
        out
    }

    /// The window update by `tracks` (see the module). Needs a flushed
    /// filter.
    pub(crate) fn window_update(&mut self, tracks: &[WindowTrack]) -> WindowReport {
        let mut report = WindowReport::default();
        if !self.cfg.window.enabled || tracks.is_empty() || self.state.clones.len() < 2 {
            return report;
        }
        debug_assert!(self.state.cov.is_flushed());
        let cols = self.window_columns();
        // The window's rows of `P`: its block gates each track, and the
        // whole rows give `H·P` once the tracks are stacked (nothing
        // changes the covariance in between).
        let p_rows = self.state.cov.full().select_rows(&cols);
        let pw = p_rows.select_columns(&cols);
        let mut kept: Vec<Constraint> = Vec::new();
        for t in tracks {
            let Some(c) = self.window_constraint(t) else {
                report.untriangulated += 1;
                continue;
            };
            let dof = c.r.len();
            if dof == 0 {
                report.untriangulated += 1;
                continue;
            }
            let s = &c.h * &pw * c.h.transpose() + DMatrix::identity(dof, dof);
            let chi2 = s
                .cholesky()
                .map_or(f64::INFINITY, |ch| c.r.dot(&ch.solve(&c.r)));
            if chi2 > chi2_quantile(dof, self.cfg.window.chi2_quantile) {
                report.gated += 1;
                continue;
            }
            kept.push(c);
        }
        self.stats.window_tracks_gated += report.gated as u64;
        self.stats.window_tracks_untriangulated += report.untriangulated as u64;
        if kept.is_empty() {
            return report;
        }
        let rows: usize = kept.iter().map(|c| c.r.len()).sum();
        let mut h = DMatrix::zeros(rows, cols.len());
        let mut r = DVector::zeros(rows);
        let mut at = 0;
        for c in &kept {
            h.rows_mut(at, c.r.len()).copy_from(&c.h);
            r.rows_mut(at, c.r.len()).copy_from(&c.r);
            at += c.r.len();
        }
        // Taller than the window: compressed by QR to as many rows as
        // columns, the same information (`Qᵀ` is orthonormal, the noise
        // stays unit).
        if rows > cols.len() {
            let qr = h.qr();
            qr.q_tr_mul(&mut r);
            h = qr.r();
            r = r.rows(0, h.nrows()).into_owned();
        }
        let hp = &h * &p_rows;
        let s = hp.select_columns(&cols) * h.transpose() + DMatrix::identity(h.nrows(), h.nrows());
        let Some(chol) = s.cholesky() else {
            self.stats.singular_updates += 1;
            return report;
        };
        let mut dx = hp.transpose() * chol.solve(&r);
        let consider = self.state.consider_indices();
        for &i in &consider {
            dx[i] = 0.0;
        }
        let before = *self.state.cov.core();
        if !self.state.cov.ekf_update(&hp, &chol, &consider) {
            self.stats.singular_updates += 1;
            return report;
        }
        self.state.inject(&dx);
        self.note_correction(&dx, &before);
        report.used = kept.len();
        self.stats.window_tracks_used += kept.len() as u64;
        self.stats.window_updates += 1;
        report
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::*;
    use nalgebra::Point3;

    /// A moving filter with four clones along an arc, and points in front
    /// of every clone's camera: what each clone saw of each (exactly).
    fn filter_with_a_window() -> (Filter, Vec<Vector3<f64>>, Vec<WindowTrack>) {
        window_of(moving_filter())
    }

    /// [`filter_with_a_window`] of `f`, what its first camera saw.
    fn window_of(mut f: Filter) -> (Filter, Vec<Vector3<f64>>, Vec<WindowTrack>) {
        f.cfg.clones.window = 4;
        // Slow, so that the points stay in front of every clone.
        f.state.omega = Vector3::new(0.02, -0.01, 0.03);
        f.state.v = Vector3::new(0.1, 0.05, -0.02);
        f.state.ang_acc = Vector3::zeros();
        f.state.acc = Vector3::zeros();
        f.state.jerk = Vector3::zeros();
        let dt = (f.cfg.clones.interval_s * 1e9) as i64;
        for step in 1..=4 {
            f.predict_to(step * dt);
            f.state.flush();
            f.state.r *= exp(&Vector3::new(0.03, -0.02, 0.04));
            f.state.p += Vector3::new(0.15, -0.1, 0.05);
            f.maybe_clone().expect("due");
        }
        let cam0 = f
            .state
            .world_from_clone_camera(0, 0, &[0.0; POSE_MOUNT + CLONE]);
        let points: Vec<Vector3<f64>> = [[0.3, -0.2, 4.0], [-0.5, 0.4, 2.5], [0.1, 0.3, 9.0]]
            .iter()
            .map(|p| (cam0 * Point3::new(p[0], p[1], p[2])).coords)
            .collect();
        let tracks = points
            .iter()
            .map(|x| {
                (0..f.state.clones.len())
                    .map(|ci| {
                        let c = f
                            .state
                            .world_from_clone_camera(0, ci, &[0.0; POSE_MOUNT + CLONE]);
                        let q = c.inverse() * Point3::from(*x);
                        (f.state.clones[ci].id, 0, Vector2::new(q.x / q.z, q.y / q.z))
                    })
                    .collect()
            })
            .collect();
        (f, points, tracks)
    }

    #[test]
    fn the_rays_of_a_track_meet_at_its_point() {
        let (f, points, tracks) = filter_with_a_window();
        for (x, t) in points.iter().zip(&tracks) {
            let c = f.window_constraint(t).expect("triangulated");
            let found = f.found_at_clones(t);
            let cams: Vec<_> = found
                .iter()
                .map(|(ci, k, _)| {
                    f.state
                        .world_from_clone_camera(*k, *ci, &[0.0; POSE_MOUNT + CLONE])
                })
                .collect();
            let zs: Vec<_> = found.iter().map(|f| f.2).collect();
            let p = triangulate_rays(&cams, &zs, 0.2).expect("in front").world;
            assert!((p - x).norm() < 1e-6 * x.norm(), "{p} {x}");
            // Exact observations leave nothing to explain.
            assert!(c.r.amax() < 1e-6, "{}", c.r.amax());
            assert_eq!(c.r.len(), 2 * 4 - 3);
        }
        // Behind the cameras: refused.
        let cams: Vec<_> = (0..4)
            .map(|ci| {
                f.state
                    .world_from_clone_camera(0, ci, &[0.0; POSE_MOUNT + CLONE])
            })
            .collect();
        let behind: Vec<_> = cams
            .iter()
            .map(|c| {
                let q = c.inverse() * Point3::from(points[0]);
                Vector2::new(-q.x / q.z, -q.y / q.z)
            })
            .collect();
        assert!(triangulate_rays(&cams, &behind, 0.2).is_none());
    }

    #[test]
    fn the_projected_residual_does_not_depend_on_where_the_point_is() {
        let (f, points, tracks) = filter_with_a_window();
        let found = f.found_at_clones(&tracks[0]);
        let x = points[0];
        let (_, _, r0) = f.linearise_track(&found, &x).expect("in front");
        let c0 = f.constraint_at(&found, &x).expect("in front");
        for d in 0..3 {
            let mut dx = Vector3::zeros();
            dx[d] = 1e-3;
            let (_, _, r1) = f.linearise_track(&found, &(x + dx)).expect("in front");
            let c1 = f.constraint_at(&found, &(x + dx)).expect("in front");
            let raw = (&r1 - &r0).norm();
            let projected = (&c1.r - &c0.r).norm();
            assert!(raw > 1e-2, "the point moves the raw residual: {raw}");
            assert!(projected < 1e-4 * raw, "{projected} vs {raw}");
        }
    }

    #[test]
    fn the_track_jacobian_matches_finite_differences() {
        let (f, points, tracks) = filter_with_a_window();
        assert_jacobian_matches(&f, &f.found_at_clones(&tracks[1]), &points[1]);
    }

    /// The Jacobian of `found` on every window column against finite
    /// differences of its residual; returns it.
    fn assert_jacobian_matches(f: &Filter, found: &Found, x: &Vector3<f64>) -> DMatrix<f64> {
        let (_, hx, r0) = f.linearise_track(found, x).expect("in front");
        let h = 1e-6;
        for (a, &col) in f.window_columns().iter().enumerate() {
            let mut g = f.clone();
            let mut d = DVector::zeros(f.dim());
            d[col] = h;
            g.state.inject(&d);
            let (_, _, r1) = g.linearise_track(found, x).expect("in front");
            // `r = z − h(x)`: the residual moves by −H·δx.
            let numeric = -(r1 - &r0) / h;
            let analytic = hx.column(a);
            assert!(
                (numeric - analytic).amax() < 1e-4 * analytic.amax().max(1.0),
                "column {a}"
            );
        }
        hx
    }

    /// What camera `k` of clone `ci` sees of `x`, exactly.
    fn view(f: &Filter, k: usize, ci: usize, x: &Vector3<f64>) -> (u64, usize, Vector2<f64>) {
        let c = f
            .state
            .world_from_clone_camera(k, ci, &[0.0; POSE_MOUNT + CLONE]);
        let q = c.inverse() * Point3::from(*x);
        (f.state.clones[ci].id, k, Vector2::new(q.x / q.z, q.y / q.z))
    }

    #[test]
    fn a_second_cameras_views_join_a_track_through_their_own_mounting() {
        let (f, points, tracks) =
            window_of(moving_filter_with(vec![first_camera(), second_camera()]));
        let x = points[1];
        let mut stereo = tracks[1].clone();
        for ci in [1, 3] {
            stereo.push(view(&f, 1, ci, &x));
        }
        // Six views at four clones: 2·6 − 3 rows, and nothing to explain.
        let c = f.window_constraint(&stereo).expect("triangulated");
        assert_eq!(c.r.len(), 2 * 6 - 3);
        assert!(c.r.amax() < 1e-6, "{}", c.r.amax());
        // The second camera's rows reach its mounting: finite differences
        // over both mountings and the clones.
        assert_eq!(f.window_columns().len(), 2 * MOUNT + 4 * CLONE);
        let hx = assert_jacobian_matches(&f, &f.found_at_clones(&stereo), &x);
        assert!(hx.view((0, MOUNT), (hx.nrows(), MOUNT)).amax() > 0.1);
        // A stereo pair at one clone alone is still one clone.
        let mut g = f.clone();
        g.cfg.window.min_clones = 2;
        let pair = vec![view(&f, 0, 2, &x), view(&f, 1, 2, &x)];
        assert!(g.window_constraint(&pair).is_none());
    }

    #[test]
    fn a_track_seen_by_one_clone_is_not_used() {
        let (mut f, _, tracks) = filter_with_a_window();
        f.cfg.window.min_clones = 2;
        let one: WindowTrack = vec![tracks[0][2]];
        assert!(f.window_constraint(&one).is_none());
        let before = f.state.cov.full().clone();
        let report = f.window_update(&[one]);
        assert_eq!((report.used, report.untriangulated), (0, 1));
        assert_eq!(f.state.cov.full(), &before);
        // Two clones are enough for one constraint.
        let two: WindowTrack = tracks[0][..2].to_vec();
        assert_eq!(f.window_constraint(&two).expect("used").r.len(), 1);
    }

    #[test]
    fn the_window_update_corrects_a_clone_and_refuses_a_track_that_slid() {
        let (mut f, _, mut tracks) = filter_with_a_window();
        // More points, so that the clones' poses are well constrained.
        let cam0 = f
            .state
            .world_from_clone_camera(0, 0, &[0.0; POSE_MOUNT + CLONE]);
        for i in 0..30 {
            let a = i as f64 * 0.7;
            let x = cam0 * Point3::new(0.6 * a.cos(), 0.4 * a.sin(), 1.5 + 0.1 * i as f64);
            tracks.push(
                (0..4)
                    .map(|ci| {
                        let c = f
                            .state
                            .world_from_clone_camera(0, ci, &[0.0; POSE_MOUNT + CLONE]);
                        let q = c.inverse() * x;
                        (f.state.clones[ci].id, 0, Vector2::new(q.x / q.z, q.y / q.z))
                    })
                    .collect(),
            );
        }
        // Everything known to a millimetre or a milliradian, as in a
        // filter that has been running, but for the three older clones and
        // the mounting, known far better: what the tracks say of the
        // newest clone is then said relative to fixed poses.
        let n = f.dim();
        let mut p = DMatrix::from_diagonal_element(n, n, 1e-6);
        for i in f.window_columns().into_iter().take(MOUNT + 3 * CLONE) {
            p[(i, i)] = 1e-12;
        }
        f.state.cov.full_mut().copy_from(&p);
        f.state.cov.sync_core();
        // One track slid by 20 px at its last clone.
        let px = 1.0 / f.state.mounts[0].intrinsics.fx;
        tracks[0][3].2.x += 20.0 * px;
        // A precise tracker: the clones' relative poses are then known far
        // better than the prior's millimetre.
        f.state.mounts[0].pixel_sigma_px = 0.1;
        // The newest clone's estimate is off by 3σ across the view.
        let cb = f.state.clone_base() + CLONE * 3;
        let truth = f.state.clones[3].p;
        let sigma = f.state.cov.get(cb + 3, cb + 3).sqrt();
        let across = cam0.rotation * Vector3::x();
        f.state.clones[3].p += 3.0 * sigma * across;
        let report = f.window_update(&tracks);
        assert_eq!(report.gated, 1, "{report:?}");
        assert_eq!(report.used, tracks.len() - 1);
        let err = (f.state.clones[3].p - truth).dot(&across);
        let after = (across.transpose()
            * f.state.cov.full().view((cb + 3, cb + 3), (3, 3))
            * across)[(0, 0)]
            .sqrt();
        assert!(
            after < 0.5 * sigma && err.abs() < 3.0 * after,
            "{err} σ {after}"
        );
        assert!(f.state.cov.is_symmetric());
    }

    #[test]
    fn chi2_quantiles_are_close_to_the_table() {
        for (dof, want) in [
            (1, 3.841),
            (2, 5.991),
            (5, 11.070),
            (10, 18.307),
            (21, 32.671),
        ] {
            let got = chi2_quantile(dof, 0.95);
            assert!((got / want - 1.0).abs() < 0.01, "{dof}: {got} vs {want}");
        }
        assert!((chi2_quantile(4, 0.99) / 13.277 - 1.0).abs() < 0.02);
    }
}
