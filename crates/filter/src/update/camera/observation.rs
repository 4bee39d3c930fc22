//! The observation of a point in the state: its prediction, its Jacobian
//! on the few states it depends on, the Gaussian second-order terms of an
//! uncertain depth, and the products with the covariance that the update
//! needs (`P·Hᵀ`, `S`), arranged so that nearly all of their work is one
//! `gemm`.

use super::depth;
use crate::filter::Filter;
use crate::model::{first_estimate_blocks, predict_point, PointPrediction};
use crate::so3::exp;
use crate::state::layout::*;
use nalgebra::{DMatrix, DVector, Isometry3, Matrix2, Translation3, Vector2, Vector3};

/// Columns of one observation's Jacobian (see [`Obs`]): the pose, the
/// mounting and the time offset ([`POSE_MOUNT`]), the point (3) and its
/// anchor clone's pose (6).
pub(crate) const OBS_COLS: usize = POSE_MOUNT + 3 + CLONE;
/// Of those, the ones used without an anchor clone.
pub(crate) const OBS_COLS_NO_CLONE: usize = POSE_MOUNT + 3;
/// The point's log-depth among them.
pub(crate) const OBS_RHO: usize = POSE_MOUNT + 2;

/// An observation of a point in the state, linearised.
#[derive(Clone)]
pub(crate) struct Obs {
    /// The point's index.
    pub(crate) point: usize,
    /// The measurement.
    pub(crate) z: Vector2<f64>,
    /// Innovation `z − h(x)`.
    pub(crate) r: Vector2<f64>,
    /// The state columns the observation depends on: pose, mounting,
    /// point, and the anchor clone's pose if the point has one.
    pub(crate) cols: [usize; OBS_COLS],
    /// The two Jacobian rows on those columns.
    pub(crate) h: [[f64; OBS_COLS]; 2],
    /// What the second-order terms of the depth add to this
    /// observation's block of `S` (see [`Filter::observe`]).
    pub(crate) extra: Matrix2<f64>,
    /// The measurement's noise covariance (see [`Mount::noise_at`]).
    pub(crate) noise: Matrix2<f64>,
}

/// Observations linearised at one estimate (see [`Filter::linearise`]).
pub(crate) struct Linearised {
    pub(crate) obs: Vec<Obs>,
    /// `P·Hᵀ`, n×2m.
    pub(crate) pht: DMatrix<f64>,
    /// `H·P`, 2m×n.
    pub(crate) hp: DMatrix<f64>,
    /// `S = H·P·Hᵀ + R`, 2m×2m.
    pub(crate) s: DMatrix<f64>,
}

impl Linearised {
    /// Observation `j`'s χ² against its own block of `S` (infinite when
    /// that block is singular).
    pub(crate) fn chi2(&self, j: usize) -> f64 {
        let o = &self.obs[j];
        self.s
            .fixed_view::<2, 2>(2 * j, 2 * j)
            .into_owned()
            .try_inverse()
            .map_or(f64::INFINITY, |si| (o.r.transpose() * si * o.r)[(0, 0)])
    }

    /// Observations `idx` alone: their rows and columns.
    pub(crate) fn subset(&self, idx: &[usize]) -> Linearised {
        let rows: Vec<usize> = idx.iter().flat_map(|&i| [2 * i, 2 * i + 1]).collect();
        Linearised {
            obs: idx.iter().map(|&i| self.obs[i].clone()).collect(),
            pht: self.pht.select_columns(&rows),
            hp: self.hp.select_rows(&rows),
            s: self.s.select_rows(&rows).select_columns(&rows),
        }
    }
}

/// The two Jacobian rows of an observation on its [`OBS_COLS`] columns;
/// the anchor clone's six are zero without one. The time offset's column
/// is the pose's moved by the body's motion: an error `δt` in the offset
/// is a pose seen `ω·δt` turned and `v·δt` moved (`omega` in the body,
/// `velocity` in the world).
pub(crate) fn obs_rows(
    pred: &PointPrediction,
    with_clone: bool,
    omega: &Vector3<f64>,
    velocity: &Vector3<f64>,
) -> [[f64; OBS_COLS]; 2] {
    let mut h = [[0.0; OBS_COLS]; 2];
    let by_time = pred.by_theta * omega + pred.by_position * velocity;
    let (pt, an) = (POSE_MOUNT, POSE_MOUNT + 3);
    for (row, hr) in h.iter_mut().enumerate() {
        for c in 0..3 {
            hr[c] = pred.by_theta[(row, c)];
            hr[3 + c] = pred.by_position[(row, c)];
            hr[6 + c] = pred.by_mount_rotation[(row, c)];
            hr[9 + c] = pred.by_mount_translation[(row, c)];
            hr[pt + c] = pred.by_point[(row, c)];
            if with_clone {
                hr[an + c] = pred.by_anchor_theta[(row, c)];
                hr[an + 3 + c] = pred.by_anchor_position[(row, c)];
            }
        }
        hr[POSE_MOUNT - 1] = by_time[row];
    }
    h
}

impl Filter {
    /// The prediction of point `i`'s observation in camera `k` at the
    /// nominal state moved by `dx` (error-state coordinates; `None` = at
    /// the nominal state).
    pub(crate) fn observe(
        &self,
        k: usize,
        i: usize,
        z: Vector2<f64>,
        dx: Option<&DVector<f64>>,
    ) -> Option<Obs> {
        let pt = &self.state.points[i];
        let m = &self.state.mounts[k];
        let base = self.state.point_base();
        let mi = self.state.mount_index(k);
        let j = base + 3 * i;
        // Where the observation is linearised: the estimate, or an iterate.
        let (mut anchor, anchor_clone) = self.state.anchor_of(pt);
        let ab = anchor_clone.map(|ci| self.state.clone_base() + CLONE * ci);
        let td = self.state.time_offset_index();
        let (omega, vel) = (self.state.omega, self.state.v);
        let (r, p, r_bc, p_bc, y0, rho) = match dx {
            None => (self.state.r, self.state.p, m.r_bc, m.p_bc, pt.y0, pt.rho),
            Some(d) => {
                let v3 = |j: usize| Vector3::new(d[j], d[j + 1], d[j + 2]);
                if let Some(a) = ab {
                    anchor = Isometry3::from_parts(
                        Translation3::from(anchor.translation.vector + v3(a + 3)),
                        anchor.rotation * exp(&v3(a)),
                    );
                }
                (
                    self.state.r * exp(&(v3(TH) + omega * d[td])),
                    self.state.p + v3(POS) + vel * d[td],
                    m.r_bc * exp(&v3(mi)),
                    m.p_bc + v3(mi + 3),
                    pt.y0 + Vector2::new(d[j], d[j + 1]),
                    pt.rho + d[j + 2],
                )
            }
        };
        let mut pred = predict_point(&r, &p, &r_bc, &p_bc, &anchor, &y0, rho)?;
        if let Some((y0_first, rho_first)) = pt.first {
            (pred.by_theta, pred.by_point) = first_estimate_blocks(
                &r,
                &p,
                &pred.by_position,
                &pt.world_from_anchor_body,
                &r_bc,
                &p_bc,
                &y0_first,
                rho_first,
            );
        }
        let mut cols = [0; OBS_COLS];
        cols[..POSE_MOUNT].copy_from_slice(&self.state.pose_mount_columns(k));
        cols[POSE_MOUNT..POSE_MOUNT + 3].copy_from_slice(&[j, j + 1, j + 2]);
        // A fixed anchor leaves the last six columns at zero (any index).
        if let Some(a) = ab {
            for (c, col) in cols[POSE_MOUNT + 3..].iter_mut().enumerate() {
                *col = a + c;
            }
        }
        let mut h = obs_rows(&pred, ab.is_some(), &omega, &vel);
        let mut innovation = z - pred.h;
        let mut extra = Matrix2::zeros();
        let var_rho = self.state.cov.get(j + 2, j + 2);
        if self.cfg.camera.depth_second_order
            && pt.first.is_none()
            && var_rho > self.cfg.points.first_estimate_log_depth_sigma.powi(2)
        {
            let at = depth::At {
                r,
                p,
                r_bc,
                p_bc,
                anchor,
                y0,
                rho,
                with_clone: ab.is_some(),
                omega,
                velocity: vel,
            };
            let used = at.used();
            let mut local = [[0.0; OBS_COLS]; OBS_COLS];
            for a in 0..used {
                for b in 0..used {
                    local[a][b] = self.state.cov.get(cols[a], cols[b]);
                }
            }
            if self.cfg.camera.depth_sigma_points {
                if let Some(sp) = depth::sigma_points(&at, &local) {
                    h = sp.h;
                    innovation = z - sp.mean;
                    extra = sp.extra;
                }
            } else if let Some((shift, more)) = depth::taylor(&at, &pred, &local) {
                innovation -= shift;
                extra = more;
            }
        }
        Some(Obs {
            point: i,
            z,
            r: innovation,
            cols,
            h,
            extra,
            noise: self.state.mounts[k].noise_at(&z),
        })
    }

    /// `P·Hᵀ` (n×2m) of m observations of one camera. Their first 12
    /// columns (the pose and the camera's mounting) are common, so that
    /// part is one `gemm`; each point's own 3 (9 with its anchor clone)
    /// columns are added by axpy.
    pub(crate) fn pht_matrix(&self, obs: &[Obs]) -> DMatrix<f64> {
        let n = self.dim();
        let m = 2 * obs.len();
        let mut out = DMatrix::zeros(n, m);
        let Some(first) = obs.first() else {
            return out;
        };
        let shared = &first.cols[..POSE_MOUNT];
        debug_assert!(obs.iter().all(|o| o.cols[..POSE_MOUNT] == *shared));
        let h_shared = DMatrix::from_fn(POSE_MOUNT, m, |c, a| obs[a / 2].h[a % 2][c]);
        out.gemm(
            1.0,
            &self.state.cov.full().select_columns(shared),
            &h_shared,
            0.0,
        );
        let cov = self.state.cov.full().as_slice();
        let dst = out.as_mut_slice();
        for (j, o) in obs.iter().enumerate() {
            for row in 0..2 {
                let d = &mut dst[(2 * j + row) * n..(2 * j + row + 1) * n];
                for (&c, &h) in o.cols[POSE_MOUNT..]
                    .iter()
                    .zip(o.h[row][POSE_MOUNT..].iter())
                {
                    if h != 0.0 {
                        // Column c of the symmetric P is its row c.
                        for (x, p) in d.iter_mut().zip(&cov[c * n..(c + 1) * n]) {
                            *x += h * p;
                        }
                    }
                }
            }
        }
        out
    }

    /// `S = H·P·Hᵀ + R` from `H·P` (m×n), `R` the observations' noise
    /// and second-order blocks. Row a of `S` sums the
    /// columns of `H·P` at observation a's columns, which are contiguous.
    pub(crate) fn innovation_covariance(obs: &[Obs], hp: &DMatrix<f64>) -> DMatrix<f64> {
        let m = 2 * obs.len();
        let src = hp.as_slice();
        let mut s = DMatrix::zeros(m, m);
        let dst = s.as_mut_slice();
        for (j, o) in obs.iter().enumerate() {
            for row in 0..2 {
                let a = 2 * j + row;
                // S is symmetric: its row a is its column a, and only its
                // part down to this observation's diagonal block is
                // summed; the rest is mirrored below.
                let end = 2 * j + 2;
                let d = &mut dst[a * m..a * m + end];
                for (&c, &h) in o.cols.iter().zip(o.h[row].iter()) {
                    if h != 0.0 {
                        for (x, p) in d.iter_mut().zip(&src[c * m..c * m + end]) {
                            *x += h * p;
                        }
                    }
                }
                let add = o.extra + o.noise;
                d[2 * j] += add[(row, 0)];
                d[2 * j + 1] += add[(row, 1)];
            }
        }
        // Exactly symmetric for the Cholesky factorisation: each diagonal
        // block's two off-diagonal entries were both summed, every other
        // entry once.
        for j in 0..obs.len() {
            let (a, b) = (2 * j, 2 * j + 1);
            let mean = 0.5 * (s[(a, b)] + s[(b, a)]);
            s[(a, b)] = mean;
            s[(b, a)] = mean;
        }
        for col in 0..m {
            for row in (col + 1)..m {
                s[(row, col)] = s[(col, row)];
            }
        }
        s
    }

    /// `H·x` of one observation for a state-sized vector or matrix column.
    pub(crate) fn h_dot(o: &Obs, row: usize, x: impl Fn(usize) -> f64) -> f64 {
        o.cols
            .iter()
            .zip(o.h[row].iter())
            .map(|(c, h)| h * x(*c))
            .sum()
    }

    /// Observations linearised together: their `P·Hᵀ` (n×2m), its
    /// transpose `H·P` and their innovation covariance `S` (2m×2m).
    pub(crate) fn linearise(&self, obs: Vec<Obs>) -> Linearised {
        let pht = self.pht_matrix(&obs);
        let hp = pht.transpose();
        let s = Self::innovation_covariance(&obs, &hp);
        Linearised { obs, pht, hp, s }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::*;

    #[test]
    fn second_order_depth_terms_match_finite_differences() {
        // The terms `observe` adds for a point of uncertain depth are the
        // Gaussian second-order filter's, `½·tr(Hₐ·P)` to the prediction
        // and `½·tr(Hₐ·P·H_b·P)` to `S`, with Hₐ the Hessian of row a kept
        // on the log-depth's row and column. Here that Hessian comes from
        // second differences of the prediction itself.
        let mut f = moving_filter();
        // The time offset held exact: its column's large variance (tens of
        // ms at a fast turn) would make the finite differences, not the
        // terms, the limit of this test (its column is checked below).
        let td = f.state.time_offset_index();
        f.state.cov.full_mut()[(td, td)] = 0.0;
        let z = Vector2::new(0.1, -0.05);
        f.add_point(0, 7, z, 4.0, 0.6);
        f.state.flush();
        // A baseline since the point entered, and a position known to
        // 5 cm: the case where the mixed terms matter.
        f.state.p += Vector3::new(0.03, -0.01, 0.02);
        for d in 0..3 {
            f.state.cov.full_mut()[(POS + d, POS + d)] += 0.05 * 0.05;
        }
        // And a log-depth correlated with the position, as updates leave
        // it: the terms that pair the mixed and the pure second
        // derivatives vanish without it.
        let rho = f.state.point_base() + 2;
        for d in 0..3 {
            let c = 0.5 * (f.state.cov.get(POS + d, POS + d) * f.state.cov.get(rho, rho)).sqrt();
            f.state.cov.full_mut()[(POS + d, rho)] = c;
            f.state.cov.full_mut()[(rho, POS + d)] = c;
        }
        f.state.cov.sync_core();
        let second = f.observe(0, 0, z, None).expect("in front");
        let mut plain_filter = f.clone();
        plain_filter.cfg.camera.depth_second_order = false;
        let plain = plain_filter.observe(0, 0, z, None).expect("in front");
        assert_eq!(plain.extra, Matrix2::zeros());
        let n = f.dim();
        let cols = &second.cols[..OBS_COLS_NO_CLONE];
        let rho_at = OBS_RHO;
        let h_at = |steps: &[(usize, f64)]| -> Vector2<f64> {
            let mut dx = DVector::zeros(n);
            for &(c, e) in steps {
                dx[cols[c]] += e;
            }
            let o = plain_filter.observe(0, 0, z, Some(&dx)).expect("in front");
            z - o.r
        };
        let eps = 1e-4;
        let mut hess = [SMatrix::<f64, OBS_COLS_NO_CLONE, OBS_COLS_NO_CLONE>::zeros(); 2];
        for c in 0..OBS_COLS_NO_CLONE {
            let v = if c == rho_at {
                (h_at(&[(c, eps)]) - 2.0 * h_at(&[]) + h_at(&[(c, -eps)])) / (eps * eps)
            } else {
                (h_at(&[(rho_at, eps), (c, eps)])
                    - h_at(&[(rho_at, eps), (c, -eps)])
                    - h_at(&[(rho_at, -eps), (c, eps)])
                    + h_at(&[(rho_at, -eps), (c, -eps)]))
                    / (4.0 * eps * eps)
            };
            for a in 0..2 {
                hess[a][(rho_at, c)] = v[a];
                hess[a][(c, rho_at)] = v[a];
            }
        }
        let p = SMatrix::<f64, OBS_COLS_NO_CLONE, OBS_COLS_NO_CLONE>::from_fn(|a, b| {
            f.state.cov.get(cols[a], cols[b])
        });
        for a in 0..2 {
            let shift = 0.5 * (hess[a] * p).trace();
            let got = plain.r[a] - second.r[a];
            assert!(
                (got - shift).abs() <= 1e-4 * shift.abs().max(1e-9),
                "row {a}: mean shift {got:e}, finite differences {shift:e}"
            );
            for b in 0..2 {
                let want = 0.5 * (hess[a] * p * hess[b] * p).trace();
                let got = second.extra[(a, b)];
                assert!(
                    (got - want).abs() <= 1e-4 * want.abs().max(1e-12),
                    "S[{a},{b}]: {got:e}, finite differences {want:e}"
                );
            }
        }
        // Here the terms are not negligible next to the first-order `S`.
        let h = SMatrix::<f64, 2, OBS_COLS_NO_CLONE>::from_fn(|a, c| second.h[a][c]);
        let first = h * p * h.transpose();
        assert!(second.extra.trace() > 0.2 * first.trace());
    }

    #[test]
    fn the_time_offset_column_matches_finite_differences() {
        // An image taken δt later than the filter thinks sees the body
        // turned by ω·δt and moved by v·δt.
        let mut f = moving_filter();
        // First order only: the second-order terms shift the prediction.
        f.cfg.camera.depth_second_order = false;
        f.add_point(0, 7, Vector2::new(0.1, -0.05), 4.0, 0.6);
        f.state.flush();
        f.state.p += Vector3::new(0.03, -0.01, 0.02);
        let z = Vector2::new(0.1, -0.05);
        let o = f.observe(0, 0, z, None).expect("in front");
        let td = f.state.time_offset_index();
        assert_eq!(o.cols[POSE_MOUNT - 1], td);
        let n = f.dim();
        let h = 1e-6;
        let at = |e: f64| {
            let mut dx = DVector::zeros(n);
            dx[td] = e;
            z - f.observe(0, 0, z, Some(&dx)).expect("in front").r
        };
        let fd = (at(h) - at(-h)) / (2.0 * h);
        for row in 0..2 {
            let got = o.h[row][POSE_MOUNT - 1];
            assert!(
                (got - fd[row]).abs() < 1e-6 * fd[row].abs().max(1.0),
                "row {row}: {got} against {}",
                fd[row]
            );
        }
        assert!(fd.norm() > 1e-3, "the body moves, so the offset shows");
    }
}
