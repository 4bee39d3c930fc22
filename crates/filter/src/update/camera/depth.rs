//! An uncertain depth in the observation of a point: the projection is
//! far from linear in the log-depth while its σ is near one (a new point's
//! is), so the first-order `H·P·Hᵀ` finds depth information that is not
//! there. Two ways to take the nonlinearity into account:
//!
//! - [`taylor`]: the Gaussian second-order filter's terms, from the first
//!   and second derivatives at the estimate;
//! - [`sigma_points`]: the projection evaluated at Gauss–Hermite points
//!   along the log-depth (the rest of the state moved with it by its
//!   correlation), linear in what is left of the state given the
//!   log-depth. Exact where the Taylor series is poor: at σ_ρ = 1 the
//!   inverse depth's variance is three times its second-order expansion.
//!
//! Both work on the observation's own columns ([`OBS_COLS`]) and their
//! block of the covariance.

use super::observation::{obs_rows, OBS_COLS, OBS_RHO};
use crate::model::{predict_point, PointPrediction};
use crate::so3::exp;
use crate::state::layout::POSE_MOUNT;
use nalgebra::{Isometry3, Matrix2, Translation3, UnitQuaternion, Vector2, Vector3};

/// Where an observation is linearised: the camera's pose and mounting,
/// the point's anchor and coordinates, and the motion that carries the
/// time offset's column.
pub(crate) struct At {
    pub(crate) r: UnitQuaternion<f64>,
    pub(crate) p: Vector3<f64>,
    pub(crate) r_bc: UnitQuaternion<f64>,
    pub(crate) p_bc: Vector3<f64>,
    pub(crate) anchor: Isometry3<f64>,
    pub(crate) y0: Vector2<f64>,
    pub(crate) rho: f64,
    /// Whether the anchor is a clone in the state (its six columns used).
    pub(crate) with_clone: bool,
    pub(crate) omega: Vector3<f64>,
    pub(crate) velocity: Vector3<f64>,
}

impl At {
    /// Columns of [`OBS_COLS`] in use.
    pub(crate) fn used(&self) -> usize {
        if self.with_clone {
            OBS_COLS
        } else {
            super::observation::OBS_COLS_NO_CLONE
        }
    }

    /// The prediction at this point moved by `d`, in the observation's
    /// columns and the filter's error conventions (rotations on the
    /// right; the time offset turns and moves the pose by the motion).
    fn predict(&self, d: &[f64; OBS_COLS]) -> Option<PointPrediction> {
        let v3 = |j: usize| Vector3::new(d[j], d[j + 1], d[j + 2]);
        let dt = d[POSE_MOUNT - 1];
        let anchor = if self.with_clone {
            let a = POSE_MOUNT + 3;
            Isometry3::from_parts(
                Translation3::from(self.anchor.translation.vector + v3(a + 3)),
                self.anchor.rotation * exp(&v3(a)),
            )
        } else {
            self.anchor
        };
        let pt = POSE_MOUNT;
        predict_point(
            &(self.r * exp(&(v3(0) + self.omega * dt))),
            &(self.p + v3(3) + self.velocity * dt),
            &(self.r_bc * exp(&v3(6))),
            &(self.p_bc + v3(9)),
            &anchor,
            &(self.y0 + Vector2::new(d[pt], d[pt + 1])),
            self.rho + d[pt + 2],
        )
    }

    fn rows(&self, pred: &PointPrediction) -> [[f64; OBS_COLS]; 2] {
        obs_rows(pred, self.with_clone, &self.omega, &self.velocity)
    }
}

/// The Gaussian second-order terms: what they add to the predicted
/// measurement and to the observation's block of `S`. `p` is the
/// covariance on the observation's columns; `None` when a neighbouring
/// prediction fails (the point behind the camera).
pub(crate) fn taylor(
    at: &At,
    pred: &PointPrediction,
    p: &[[f64; OBS_COLS]; OBS_COLS],
) -> Option<(Vector2<f64>, Matrix2<f64>)> {
    // The projection depends on the baseline times the inverse depth:
    // near zero estimated baseline, and while both are uncertain, the
    // linearisation finds depth information that is not there (at a
    // start from rest, with the velocity known to about 1 m/s, a few
    // frames made the points' depths look known at the prior's value, and
    // the filter then measured the speed by that wrong scale). Expanding
    // to second order in the log-depth adds, for the rows a, b of this
    // observation, `σ²_ρ·mₐᵀPm_b + (mₐᵀP·ρ)(m_bᵀP·ρ) + σ²_ρ·(h″ₐ·m_bᵀP·ρ +
    // h″_b·mₐᵀP·ρ) + ½h″ₐh″_bσ⁴_ρ` to `S` (mₐ the mixed derivatives of row
    // a by ρ and the other columns, h″ₐ its second derivative by ρ), and
    // `mₐᵀP·ρ + ½h″ₐσ²_ρ` to the predicted measurement.
    const EPS: f64 = 1e-3;
    let used = at.used();
    let var_rho = p[OBS_RHO][OBS_RHO];
    let mut d = [0.0; OBS_COLS];
    d[OBS_RHO] = EPS;
    let up = at.predict(&d)?;
    d[OBS_RHO] = -EPS;
    let down = at.predict(&d)?;
    let (hu, hd) = (at.rows(&up), at.rows(&down));
    let mut mp_rho = [0.0; 2];
    let mut m = [[0.0; OBS_COLS]; 2];
    for row in 0..2 {
        for c in 0..used {
            if c != OBS_RHO {
                m[row][c] = (hu[row][c] - hd[row][c]) / (2.0 * EPS);
            }
        }
        mp_rho[row] = (0..used).map(|c| m[row][c] * p[c][OBS_RHO]).sum();
    }
    let h2 = (up.h - 2.0 * pred.h + down.h) / (EPS * EPS);
    let mut pm = [[0.0; OBS_COLS]; 2];
    for row in 0..2 {
        for a in 0..used {
            pm[row][a] = (0..used).map(|c| p[a][c] * m[row][c]).sum();
        }
    }
    let mut shift = Vector2::zeros();
    let mut extra = Matrix2::zeros();
    for a in 0..2 {
        for b in 0..2 {
            let mpm: f64 = (0..used).map(|c| m[a][c] * pm[b][c]).sum();
            extra[(a, b)] = var_rho * mpm
                + mp_rho[a] * mp_rho[b]
                + var_rho * (h2[a] * mp_rho[b] + h2[b] * mp_rho[a])
                + 0.5 * h2[a] * h2[b] * var_rho * var_rho;
        }
        shift[a] = mp_rho[a] + 0.5 * h2[a] * var_rho;
    }
    Some((shift, extra))
}

/// Nodes and weights of the five-point Gauss–Hermite rule for a standard
/// normal: exact for polynomials up to degree nine.
const GAUSS_HERMITE_5: [(f64, f64); 5] = [
    (0.0, 8.0 / 15.0),
    (1.355_626_179_974_266, 0.222_075_922_005_612_6),
    (-1.355_626_179_974_266, 0.222_075_922_005_612_6),
    (2.856_970_013_872_806, 0.011_257_411_327_720_69),
    (-2.856_970_013_872_806, 0.011_257_411_327_720_69),
];

/// The observation statistically linearised along the log-depth.
pub(crate) struct SigmaPoints {
    /// The mean of the prediction.
    pub(crate) mean: Vector2<f64>,
    /// The rows `H` whose `P·Hᵀ` is the state's cross-covariance with the
    /// prediction.
    pub(crate) h: [[f64; OBS_COLS]; 2],
    /// What `S` holds beyond `H·P·Hᵀ` (positive semi-definite).
    pub(crate) extra: Matrix2<f64>,
}

/// The observation's moments with the log-depth ρ integrated by
/// quadrature. The local state is split as `x = μ + g·s + ε`, `s = δρ`,
/// `g = P·ρ / σ²_ρ` its regression (the rest of the state moved with the
/// depth), `ε` independent of `s` with covariance `Σε = P − g·gᵀσ²_ρ`; the
/// projection is evaluated exactly along `g·s` and linearly in `ε` at each
/// node. Then the prediction's mean is `E[h(μ+g·s)]`, its covariance
/// `Var[h(μ+g·s)] + E[H(s)·Σε·H(s)ᵀ]`, and its cross-covariance with the
/// state `g·Cov(s, h) + Σε·E[H]ᵀ` (Stein's lemma for the first part). The
/// rows returned reproduce that cross-covariance as `P·Hᵀ`, so the update
/// needs nothing else; with a projection linear in ρ they are its
/// Jacobian. `None` when a node's prediction fails.
pub(crate) fn sigma_points(at: &At, p: &[[f64; OBS_COLS]; OBS_COLS]) -> Option<SigmaPoints> {
    let used = at.used();
    let var_rho = p[OBS_RHO][OBS_RHO];
    let sd = var_rho.sqrt();
    let mut g = [0.0; OBS_COLS];
    for (c, gc) in g.iter_mut().enumerate().take(used) {
        *gc = p[c][OBS_RHO] / var_rho;
    }
    g[OBS_RHO] = 1.0;
    let mut nodes = Vec::with_capacity(GAUSS_HERMITE_5.len());
    for &(u, w) in &GAUSS_HERMITE_5 {
        let s = u * sd;
        let mut d = [0.0; OBS_COLS];
        for c in 0..used {
            d[c] = g[c] * s;
        }
        let pred = at.predict(&d)?;
        nodes.push((s, w, pred.h, at.rows(&pred)));
    }
    let mean: Vector2<f64> = nodes.iter().map(|(_, w, h, _)| *w * h).sum();
    let mut var_h = Matrix2::zeros();
    let mut cov_sh = Vector2::zeros();
    let mut h_mean = [[0.0; OBS_COLS]; 2];
    for (s, w, h, rows) in &nodes {
        let e = h - mean;
        var_h += *w * e * e.transpose();
        cov_sh += *w * *s * e;
        for row in 0..2 {
            for c in 0..used {
                if c != OBS_RHO {
                    h_mean[row][c] += w * rows[row][c];
                }
            }
        }
    }
    // Σε: the covariance left once the depth is known; its ρ row and
    // column are zero.
    let mut cov_eps = [[0.0; OBS_COLS]; OBS_COLS];
    for a in 0..used {
        for b in 0..used {
            if a != OBS_RHO && b != OBS_RHO {
                cov_eps[a][b] = p[a][b] - p[a][OBS_RHO] * p[OBS_RHO][b] / var_rho;
            }
        }
    }
    let quad = |ha: &[f64; OBS_COLS], hb: &[f64; OBS_COLS], m: &[[f64; OBS_COLS]; OBS_COLS]| {
        let mut sum = 0.0;
        for a in 0..used {
            if ha[a] == 0.0 {
                continue;
            }
            let row: f64 = (0..used).map(|b| m[a][b] * hb[b]).sum();
            sum += ha[a] * row;
        }
        sum
    };
    let mut s_total = var_h;
    for (_, w, _, rows) in &nodes {
        let mut r = *rows;
        for row in r.iter_mut() {
            row[OBS_RHO] = 0.0;
        }
        for a in 0..2 {
            for b in 0..2 {
                s_total[(a, b)] += w * quad(&r[a], &r[b], &cov_eps);
            }
        }
    }
    let mut h = h_mean;
    for row in 0..2 {
        let along: f64 = (0..used).map(|c| p[OBS_RHO][c] * h_mean[row][c]).sum();
        h[row][OBS_RHO] = (cov_sh[row] - along) / var_rho;
    }
    let mut extra = s_total;
    for a in 0..2 {
        for b in 0..2 {
            extra[(a, b)] -= quad(&h[a], &h[b], p);
        }
    }
    // Symmetric to rounding; the Cholesky of `S` wants it exactly.
    let off = 0.5 * (extra[(0, 1)] + extra[(1, 0)]);
    extra[(0, 1)] = off;
    extra[(1, 0)] = off;
    Some(SigmaPoints { mean, h, extra })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::Filter;
    use crate::state::layout::POS;
    use crate::tests::*;
    use nalgebra::{DMatrix, DVector, SMatrix};
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    /// A point of uncertain depth seen after a baseline, its log-depth
    /// correlated with the position: the case the expansions are for.
    fn uncertain_point(log_depth_sigma: f64) -> (Filter, Vector2<f64>) {
        let mut f = moving_filter();
        // The time offset held exact: its variance at a fast turn would
        // make its own nonlinearity, not the depth's, the limit here.
        let td = f.state.time_offset_index();
        f.state.cov.full_mut()[(td, td)] = 0.0;
        let z = Vector2::new(0.1, -0.05);
        f.add_point(0, 7, z, 4.0, log_depth_sigma);
        f.state.flush();
        f.state.p += Vector3::new(0.1, -0.03, 0.06);
        for d in 0..3 {
            f.state.cov.full_mut()[(POS + d, POS + d)] += 0.05 * 0.05;
        }
        let rho = f.state.point_base() + 2;
        for d in 0..3 {
            let c = 0.5 * (f.state.cov.get(POS + d, POS + d) * f.state.cov.get(rho, rho)).sqrt();
            f.state.cov.full_mut()[(POS + d, rho)] = c;
            f.state.cov.full_mut()[(rho, POS + d)] = c;
        }
        f.state.cov.sync_core();
        (f, z)
    }

    /// Mean, covariance and cross-covariance with the state of the
    /// prediction, by sampling the state (seeded).
    fn sampled(
        f: &Filter,
        z: Vector2<f64>,
        n: usize,
    ) -> (Vector2<f64>, Matrix2<f64>, DMatrix<f64>) {
        let dim = f.dim();
        let cov = f.covariance();
        // A semi-definite factor: the held time offset has a zero row.
        let eig = cov.clone().symmetric_eigen();
        let factor =
            &eig.eigenvectors * DMatrix::from_diagonal(&eig.eigenvalues.map(|l| l.max(0.0).sqrt()));
        let mut plain = f.clone();
        plain.cfg.camera.depth_second_order = false;
        let mut rng = rand::rngs::StdRng::seed_from_u64(17);
        let mut hs = Vec::with_capacity(n);
        let mut xs = Vec::with_capacity(n);
        for _ in 0..n {
            let w = DVector::from_fn(dim, |_, _| StandardNormal.sample(&mut rng));
            let dx = &factor * w;
            // A draw that puts the point behind the camera has no
            // projection; the test needs them to be rare.
            if let Some(o) = plain.observe(0, 0, z, Some(&dx)) {
                hs.push(z - o.r);
                xs.push(dx);
            }
        }
        assert!(
            hs.len() > n * 999 / 1000,
            "{} of {n} draws behind the camera",
            n - hs.len()
        );
        let n = hs.len();
        let mean: Vector2<f64> = hs.iter().sum::<Vector2<f64>>() / n as f64;
        let mut c = Matrix2::zeros();
        let mut cross = DMatrix::zeros(dim, 2);
        for (h, x) in hs.iter().zip(&xs) {
            let e = h - mean;
            c += e * e.transpose();
            cross += x * e.transpose();
        }
        (mean, c / n as f64, cross / n as f64)
    }

    /// The observation's own moments: mean, `S − R` and `P·Hᵀ`.
    fn moments(
        f: &Filter,
        z: Vector2<f64>,
        sigma_points: bool,
    ) -> (Vector2<f64>, Matrix2<f64>, DMatrix<f64>) {
        let mut f = f.clone();
        f.cfg.camera.depth_sigma_points = sigma_points;
        let o = f.observe(0, 0, z, None).expect("in front");
        let dim = f.dim();
        let cov = f.covariance();
        let h = DMatrix::from_fn(2, dim, |a, c| {
            o.cols
                .iter()
                .zip(o.h[a].iter())
                .filter(|(&col, _)| col == c)
                .map(|(_, v)| v)
                .sum()
        });
        let pht = &cov * h.transpose();
        let hph = &h * &pht;
        let s = SMatrix::<f64, 2, 2>::from_fn(|a, b| hph[(a, b)]) + o.extra;
        (z - o.r, s, pht)
    }

    /// The filter with every covariance entry zeroed but those of the
    /// log-depth and, with `position`, the position.
    fn only_depth(mut f: Filter, position: bool) -> Filter {
        let n = f.dim();
        let rho = f.state.point_base() + 2;
        let keep = |c: usize| c == rho || (position && (POS..POS + 3).contains(&c));
        for a in 0..n {
            for b in 0..n {
                if !(keep(a) && keep(b)) {
                    f.state.cov.full_mut()[(a, b)] = 0.0;
                }
            }
        }
        f.state.cov.sync_core();
        f
    }

    #[test]
    fn sigma_points_integrate_the_depth_where_taylor_does_not() {
        // The log-depth alone uncertain, σ_ρ = 1: the quadrature is exact
        // but for the inverse depth's heavy tail.
        let (f, z) = uncertain_point(1.0);
        let f = only_depth(f, false);
        let (mc_mean, mc_s, mc_cross) = sampled(&f, z, 40_000);
        let (mean, s, cross) = moments(&f, z, true);
        let (t_mean, t_s, _) = moments(&f, z, false);
        eprintln!("S sampled {mc_s}, sigma points {s}, Taylor {t_s}");
        let rel = |a: Matrix2<f64>| (a - mc_s).norm() / mc_s.norm();
        assert!(rel(s) < 0.12, "S {s} against sampled {mc_s}");
        let cross_err = (&cross - &mc_cross).norm() / mc_cross.norm();
        assert!(cross_err < 0.05, "P·Hᵀ off by {cross_err}");
        let scale = mc_s.trace().sqrt();
        assert!(
            (mean - mc_mean).norm() < 0.05 * scale,
            "mean {mean} against {mc_mean}"
        );
        // Taylor's terms find a fraction of the variance: the filter
        // would take a new point's observations for far more than they
        // are.
        assert!(t_s.trace() < 0.3 * mc_s.trace(), "Taylor's S {t_s}");
        assert!((t_mean - mc_mean).norm() > 3.0 * (mean - mc_mean).norm());
    }

    #[test]
    fn with_the_position_uncertain_too_sigma_points_stay_closer() {
        // The position's error divided by an uncertain depth: linear in
        // the position at each node, which a point 30 cm away at −3σ is
        // not, so only the ranking is asserted.
        let (f, z) = uncertain_point(1.0);
        let f = only_depth(f, true);
        let (mc_mean, mc_s, mc_cross) = sampled(&f, z, 40_000);
        let (mean, s, cross) = moments(&f, z, true);
        let (t_mean, t_s, t_cross) = moments(&f, z, false);
        let rel = |a: Matrix2<f64>| (a - mc_s).norm() / mc_s.norm();
        let rel_cross = |c: &DMatrix<f64>| (c - &mc_cross).norm() / mc_cross.norm();
        eprintln!(
            "S off by {} (Taylor {}), P·Hᵀ by {} ({}), mean by {:e} ({:e})",
            rel(s),
            rel(t_s),
            rel_cross(&cross),
            rel_cross(&t_cross),
            (mean - mc_mean).norm(),
            (t_mean - mc_mean).norm()
        );
        assert!(rel(s) < 0.7 * rel(t_s));
        assert!(rel_cross(&cross) <= rel_cross(&t_cross));
        assert!((mean - mc_mean).norm() < (t_mean - mc_mean).norm());
    }

    #[test]
    fn with_a_small_depth_sigma_both_expansions_agree() {
        // Where the log-depth is nearly known the projection is nearly
        // linear in it, and the two ways meet.
        let (f, z) = uncertain_point(0.1);
        let (mean, s, cross) = moments(&f, z, true);
        let (t_mean, t_s, t_cross) = moments(&f, z, false);
        let (dm, ds, dc) = (
            (mean - t_mean).norm() / s.trace().sqrt(),
            (s - t_s).norm() / s.norm(),
            (&cross - &t_cross).norm() / cross.norm(),
        );
        eprintln!("relative differences: mean {dm:e}, S {ds:e}, P·Hᵀ {dc:e}");
        assert!(dm < 1e-2 && ds < 5e-2 && dc < 5e-2);
    }

    #[test]
    fn the_extra_covariance_is_positive_semi_definite() {
        for sigma in [0.3, 1.0, 2.0] {
            let (mut f, z) = uncertain_point(sigma);
            f.cfg.camera.depth_sigma_points = true;
            let o = f.observe(0, 0, z, None).expect("in front");
            let e = o.extra.symmetric_eigenvalues();
            assert!(e.min() >= -1e-12 * e.max().abs(), "σ_ρ {sigma}: {e}");
        }
    }
}
