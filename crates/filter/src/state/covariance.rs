//! The error-state covariance, and the one API that changes it.
//!
//! Every change the filter makes to its covariance goes through a method
//! here: propagation of the core, an update by core measurements in the
//! compressed form, the flush that brings the passive blocks up to date,
//! an EKF update by any measurement (with the Schmidt treatment of
//! consider states), augmentation (a pose clone, a new point),
//! marginalisation and a change of variables of a point. The index
//! arithmetic of those operations lives here and nowhere else; which
//! index is which state is [`super::layout`]'s.
//!
//! The core (motion, gravity, biases: the first [`CORE`] error states) is
//! what the IMU moves and measures, 200 times a second. Its covariance is
//! kept apart and current; the blocks that correlate it with the passive
//! states (mountings, clones, points), and the passive block itself, are
//! brought up to date only when a camera frame needs them (Guivant and
//! Nebot's compressed filter): exact, and O(30³) per IMU sample whatever
//! the number of points.

use super::layout::CORE;
use crate::dense::{lower_solve, sub_symmetric_product};
use nalgebra::{Cholesky, DMatrix, DVector, Dyn, Matrix3, SMatrix, SVector};

/// The covariance of the error state.
#[derive(Clone, Debug)]
pub struct Covariance {
    /// The full covariance. Its core block and the blocks that correlate
    /// the core with the passive states are stale while `phi`, `psi` and
    /// `beta` hold pending IMU updates (see [`Covariance::flush`]).
    full: DMatrix<f64>,
    /// The current core covariance.
    core: SMatrix<f64, CORE, CORE>,
    /// Pending: `P_cp(now) = Φ · P_cp(stale)`.
    phi: SMatrix<f64, CORE, CORE>,
    /// Pending: `P_pp(now) = P_pp(stale) − P_pc(stale) · Ψ · P_cp(stale)`.
    psi: SMatrix<f64, CORE, CORE>,
    /// Pending: passive correction `δp = P_pc(stale) · β`.
    beta: SVector<f64, CORE>,
    /// IMU steps since the last flush.
    pending: u32,
}

impl Default for Covariance {
    /// An empty covariance: the filter before its first IMU sample.
    fn default() -> Covariance {
        Covariance {
            full: DMatrix::zeros(0, 0),
            core: SMatrix::zeros(),
            phi: SMatrix::identity(),
            psi: SMatrix::zeros(),
            beta: SVector::zeros(),
            pending: 0,
        }
    }
}

/// `H·X` for a core measurement Jacobian `H`, which has a dozen non-zero
/// entries in 7 rows: rows of `X` are added only where `H` is not zero.
fn sparse_rows_times<const M: usize>(
    h: &SMatrix<f64, M, CORE>,
    x: &SMatrix<f64, CORE, CORE>,
) -> SMatrix<f64, M, CORE> {
    let mut out = SMatrix::<f64, M, CORE>::zeros();
    for i in 0..M {
        for j in 0..CORE {
            let hij = h[(i, j)];
            if hij != 0.0 {
                for c in 0..CORE {
                    out[(i, c)] += hij * x[(j, c)];
                }
            }
        }
    }
    out
}

impl Covariance {
    /// The initial covariance (at least the core).
    pub fn new(initial: DMatrix<f64>) -> Covariance {
        debug_assert!(initial.nrows() >= CORE && initial.is_square());
        Covariance {
            core: initial.fixed_view::<CORE, CORE>(0, 0).into_owned(),
            full: initial,
            ..Covariance::default()
        }
    }

    /// Dimension of the error state.
    pub fn dim(&self) -> usize {
        self.full.nrows()
    }

    /// Whether the passive blocks are current (no IMU update pending).
    pub fn is_flushed(&self) -> bool {
        self.pending == 0
    }

    /// Whether the full covariance is exactly symmetric, as every
    /// operation here keeps it.
    pub fn is_symmetric(&self) -> bool {
        self.full == self.full.transpose()
    }

    // --- Reads -------------------------------------------------------

    /// An entry of the full covariance as of the last flush (current for
    /// the passive states once flushed).
    pub fn get(&self, a: usize, b: usize) -> f64 {
        self.full[(a, b)]
    }

    /// The full covariance as of the last flush, read-only.
    pub fn full(&self) -> &DMatrix<f64> {
        &self.full
    }

    /// The current core covariance.
    pub fn core(&self) -> &SMatrix<f64, CORE, CORE> {
        &self.core
    }

    /// An entry of the current covariance, pending IMU updates included.
    pub fn now(&self, a: usize, b: usize) -> f64 {
        match (a < CORE, b < CORE) {
            (true, true) => self.core[(a, b)],
            (true, false) => self.core_passive_now(a, b),
            (false, true) => self.core_passive_now(b, a),
            (false, false) => self.passive_now(a, b),
        }
    }

    /// The whole current covariance (for tests and diagnostics:
    /// O(n²·30)).
    pub fn current(&self) -> DMatrix<f64> {
        let n = self.dim();
        DMatrix::from_fn(n, n, |i, j| self.now(i, j))
    }

    /// The current covariance of two passive states, pending IMU updates
    /// included, without flushing.
    fn passive_now(&self, a: usize, b: usize) -> f64 {
        let ca = self.full.fixed_view::<CORE, 1>(0, a);
        let cb = self.full.fixed_view::<CORE, 1>(0, b);
        self.full[(a, b)] - (ca.transpose() * self.psi * cb)[(0, 0)]
    }

    /// The current covariance of core state `c` with passive state `a`.
    fn core_passive_now(&self, c: usize, a: usize) -> f64 {
        (self.phi.row(c) * self.full.fixed_view::<CORE, 1>(0, a))[(0, 0)]
    }

    /// The pending correction of passive state `a`: what the next flush
    /// will add to it.
    pub fn passive_pending(&self, a: usize) -> f64 {
        (self.full.fixed_view::<CORE, 1>(0, a).transpose() * self.beta)[(0, 0)]
    }

    // --- Propagation and core updates --------------------------------

    /// One prediction step: `apply_rows(m)` computes `F·m` for the core's
    /// transition `F`; the core becomes `F·P·Fᵀ`, the pending
    /// cross-covariance factor `F·Φ`, and then `noise` adds the step's
    /// process noise to the core.
    pub fn propagate(
        &mut self,
        apply_rows: impl Fn(&mut SMatrix<f64, CORE, CORE>),
        noise: impl FnOnce(&mut SMatrix<f64, CORE, CORE>),
    ) {
        // P_cc is symmetric: F·P_cc·Fᵀ = F·(F·P_cc)ᵀ.
        apply_rows(&mut self.core);
        self.core.transpose_mut();
        apply_rows(&mut self.core);
        apply_rows(&mut self.phi);
        self.pending += 1;
        noise(&mut self.core);
        // F·(F·P)ᵀ is symmetric only up to rounding; the flush copies the
        // core into the full covariance, which must be exactly symmetric.
        self.core = (self.core + self.core.transpose()) * 0.5;
    }

    /// A Kalman update by measurements of core states only, in the
    /// compressed form: exact, and O(30³) whatever the number of points.
    /// The passive states — the mountings, clones and points, which
    /// neither move nor are measured by the IMU — receive their share of
    /// the update at the next [`Covariance::flush`]. Returns the core's
    /// correction, or `None` (nothing changed) when the innovation
    /// covariance is not positive definite.
    pub fn core_update<const M: usize>(
        &mut self,
        h: &SMatrix<f64, M, CORE>,
        r: &SVector<f64, M>,
        noise: &SVector<f64, M>,
    ) -> Option<(SVector<f64, CORE>, SMatrix<f64, M, M>)> {
        // P_cc is symmetric: P_cc·Hᵀ = (H·P_cc)ᵀ.
        let pht: SMatrix<f64, CORE, M> = sparse_rows_times(h, &self.core).transpose();
        let mut s: SMatrix<f64, M, M> = h * pht;
        for d in 0..M {
            s[(d, d)] += noise[d];
        }
        let s_out = s;
        let chol = s.cholesky()?;
        let g: SMatrix<f64, M, CORE> = sparse_rows_times(h, &self.phi);
        let sinv_r = chol.solve(r);
        let sinv_g = chol.solve(&g);
        self.beta += g.transpose() * sinv_r;
        self.psi += g.transpose() * sinv_g;
        let k: SMatrix<f64, CORE, M> = chol.solve(&pht.transpose()).transpose();
        self.phi -= k * g;
        self.core -= k * pht.transpose();
        self.core = (self.core + self.core.transpose()) * 0.5;
        Some((k * r, s_out))
    }

    /// Applies the pending IMU updates to the passive blocks, so that the
    /// full covariance is current. Returns the passive states' pending
    /// correction (indexed from the first passive state; zero at the
    /// `consider` states, which are never corrected), or `None` when
    /// nothing was pending.
    pub fn flush(&mut self, consider: &[usize]) -> Option<DVector<f64>> {
        let n = self.dim();
        if self.pending == 0 || n == CORE {
            self.full
                .fixed_view_mut::<CORE, CORE>(0, 0)
                .copy_from(&self.core);
            self.reset_pending();
            return None;
        }
        let np = n - CORE;
        let cross_old = self.full.view((0, CORE), (CORE, np)).into_owned();
        let saved = self.consider_block(consider);
        let psi = DMatrix::from_column_slice(CORE, CORE, self.psi.as_slice());
        let t = psi * &cross_old;
        sub_symmetric_product(&mut self.full, CORE, &cross_old, &t);
        self.restore(saved);
        let phi = DMatrix::from_column_slice(CORE, CORE, self.phi.as_slice());
        let cross_new = phi * &cross_old;
        self.full
            .view_mut((0, CORE), (CORE, np))
            .copy_from(&cross_new);
        self.full
            .view_mut((CORE, 0), (np, CORE))
            .copy_from(&cross_new.transpose());
        self.full
            .fixed_view_mut::<CORE, CORE>(0, 0)
            .copy_from(&self.core);
        let beta = DVector::from_column_slice(self.beta.as_slice());
        let mut dp = cross_old.transpose() * beta;
        for &i in consider {
            dp[i - CORE] = 0.0;
        }
        self.reset_pending();
        Some(dp)
    }

    fn reset_pending(&mut self) {
        self.phi = SMatrix::identity();
        self.psi = SMatrix::zeros();
        self.beta = SVector::zeros();
        self.pending = 0;
    }

    // --- Updates of the whole state ----------------------------------

    /// The covariance update from `H·P` (m×n) and the Cholesky factor of
    /// `S` (m×m), `P ← P − P·Hᵀ·S⁻¹·H·P`, with the Schmidt treatment of
    /// the `consider` states: their own block of the covariance is left
    /// as is (and the caller gives them no correction), which is what
    /// keeps the filter consistent while they are frozen. Needs a flushed
    /// covariance. `false` (nothing changed) when `S`'s factor is
    /// singular.
    pub fn ekf_update(
        &mut self,
        hp: &DMatrix<f64>,
        chol: &Cholesky<f64, Dyn>,
        consider: &[usize],
    ) -> bool {
        debug_assert_eq!(self.pending, 0);
        // `W = L⁻¹·H·P`, so that `P·Hᵀ·S⁻¹·H·P = Wᵀ·W`.
        let updated = match lower_solve(&chol.l(), hp) {
            Some(w) => {
                let saved = self.consider_block(consider);
                sub_symmetric_product(&mut self.full, 0, &w, &w);
                self.restore(saved);
                true
            }
            None => false,
        };
        self.core = self.full.fixed_view::<CORE, CORE>(0, 0).into_owned();
        updated
    }

    /// The covariance among the consider states, to be put back after an
    /// update: the Schmidt filter leaves it as it was.
    fn consider_block(&self, consider: &[usize]) -> Vec<(usize, usize, f64)> {
        consider
            .iter()
            .flat_map(|&i| consider.iter().map(move |&j| (i, j)))
            .map(|(i, j)| (i, j, self.full[(i, j)]))
            .collect()
    }

    fn restore(&mut self, saved: Vec<(usize, usize, f64)>) {
        for (i, j, x) in saved {
            self.full[(i, j)] = x;
        }
    }

    /// Adds `q` to the variance of core state `i` (its uncertainty
    /// widened: what is known of it is no longer trusted). Needs a flushed
    /// covariance.
    pub fn widen_core(&mut self, i: usize, q: f64) {
        debug_assert!(i < CORE && self.pending == 0);
        self.core[(i, i)] += q;
        self.full[(i, i)] += q;
    }

    /// Adds `q` to the 3×3 block of core states `i..i+3` (an uncertainty
    /// along a direction that is not an axis). Needs a flushed covariance.
    pub fn widen_core_block(&mut self, i: usize, q: &nalgebra::Matrix3<f64>) {
        debug_assert!(i + 3 <= CORE && self.pending == 0);
        for a in 0..3 {
            for b in 0..3 {
                self.core[(i + a, i + b)] += q[(a, b)];
                self.full[(i + a, i + b)] += q[(a, b)];
            }
        }
    }

    /// Forgets what is known of core state `i`: its correlations with
    /// everything go and its variance becomes `variance` (a state started
    /// over). Needs a flushed covariance.
    pub fn restart_core(&mut self, i: usize, variance: f64) {
        debug_assert!(i < CORE && self.pending == 0);
        self.full.row_mut(i).fill(0.0);
        self.full.column_mut(i).fill(0.0);
        self.full[(i, i)] = variance;
        self.core.row_mut(i).fill(0.0);
        self.core.column_mut(i).fill(0.0);
        self.core[(i, i)] = variance;
    }

    /// Adds `q` to the variance of passive state `i` (a random walk of a
    /// state nothing measures between frames). Needs a flushed covariance.
    pub fn add_variance(&mut self, i: usize, q: f64) {
        debug_assert!(i >= CORE && self.pending == 0);
        self.full[(i, i)] += q;
    }

    // --- Augmentation, marginalisation, change of variables ----------

    /// Inserts, before index `at`, states whose errors are `a · δx[cols]`
    /// (a pose clone: the pose's error, moved by the time offset's). Needs
    /// a flushed covariance.
    pub fn augment_linear(&mut self, at: usize, cols: &[usize], a: &DMatrix<f64>) {
        debug_assert_eq!(self.pending, 0);
        debug_assert_eq!(a.ncols(), cols.len());
        let n = self.dim();
        let k = a.nrows();
        // B = A·P[cols, :], the new states' covariance with every old one.
        let mut b = DMatrix::zeros(k, n);
        for (c, &i) in cols.iter().enumerate() {
            for r in 0..k {
                let w = a[(r, c)];
                if w != 0.0 {
                    for (col, x) in self.full.column(i).iter().enumerate() {
                        b[(r, col)] += w * x;
                    }
                }
            }
        }
        let mut bb = DMatrix::zeros(k, k);
        for r in 0..k {
            for q in 0..k {
                bb[(r, q)] = cols
                    .iter()
                    .enumerate()
                    .map(|(c, &i)| b[(r, i)] * a[(q, c)])
                    .sum::<f64>();
            }
        }
        // Exactly symmetric, as every operation keeps the covariance.
        let bb = (&bb + bb.transpose()) * 0.5;
        let old = &self.full;
        self.full = DMatrix::from_fn(n + k, n + k, |i, j| match (i, j) {
            (i, j) if i < at && j < at => old[(i, j)],
            (i, j) if i >= at + k && j >= at + k => old[(i - k, j - k)],
            (i, j) if i < at && j >= at + k => old[(i, j - k)],
            (i, j) if i >= at + k && j < at => old[(i - k, j)],
            (i, j) if i >= at && i < at + k && j >= at && j < at + k => bb[(i - at, j - at)],
            (i, j) if i >= at && i < at + k => b[(i - at, if j < at { j } else { j - k })],
            (i, j) => b[(j - at, if i < at { i } else { i - k })],
        });
    }

    /// Appends three states (a point's parameters) whose error is
    /// `jx · δx[cols] + noise`, `noise` independent of the state. Returns
    /// their own covariance block. Needs a flushed covariance.
    pub fn append<const C: usize>(
        &mut self,
        cols: &[usize],
        jx: &SMatrix<f64, 3, C>,
        noise: Matrix3<f64>,
    ) -> Matrix3<f64> {
        debug_assert_eq!(self.pending, 0);
        let n = self.dim();
        let mut cross = DMatrix::zeros(3, n);
        for (c, &i) in cols.iter().enumerate() {
            for row in 0..3 {
                let j = jx[(row, c)];
                if j != 0.0 {
                    // The covariance is symmetric: its column i is row i.
                    for (c, x) in self.full.column(i).iter().enumerate() {
                        cross[(row, c)] += j * x;
                    }
                }
            }
        }
        let mut pss = noise;
        for a in 0..3 {
            for b in 0..3 {
                pss[(a, b)] += (0..C)
                    .map(|c| cross[(a, cols[c])] * jx[(b, c)])
                    .sum::<f64>();
            }
        }
        // Exactly symmetric, as every update keeps the whole covariance
        // (the observation Jacobians read its columns as its rows).
        pss = (pss + pss.transpose()) * 0.5;
        let mut full = DMatrix::zeros(n + 3, n + 3);
        full.view_mut((0, 0), (n, n)).copy_from(&self.full);
        full.view_mut((n, 0), (3, n)).copy_from(&cross);
        full.view_mut((0, n), (n, 3)).copy_from(&cross.transpose());
        full.view_mut((n, n), (3, 3)).copy_from(&pss);
        self.full = full;
        pss
    }

    /// Marginalises states out: their rows and columns go. Needs a
    /// flushed covariance.
    pub fn marginalise(&mut self, gone: impl Iterator<Item = usize>) {
        debug_assert_eq!(self.pending, 0);
        let n = self.dim();
        let mut keep_state = vec![true; n];
        for i in gone {
            keep_state[i] = false;
        }
        let keep: Vec<usize> = (0..n).filter(|&i| keep_state[i]).collect();
        let m = keep.len();
        let old = &self.full;
        self.full = DMatrix::from_fn(m, m, |i, j| old[(keep[i], keep[j])]);
    }

    /// The covariance after the change of variables `q' = q₀' + J·δx[cols]`
    /// of the three states `q..q+3` (`cols` may include `q`'s own):
    /// `T·P·Tᵀ` row by row, from the old rows alone. Needs a flushed
    /// covariance.
    pub fn change_variables(&mut self, q: usize, cols: &[usize], j: &DMatrix<f64>) {
        debug_assert_eq!(self.pending, 0);
        let n = self.dim();
        let mut a = DMatrix::zeros(3, n);
        for row in 0..3 {
            for col in 0..n {
                a[(row, col)] = cols
                    .iter()
                    .enumerate()
                    .map(|(t, &c)| j[(row, t)] * self.full[(c, col)])
                    .sum::<f64>();
            }
        }
        let mut qq = Matrix3::zeros();
        for r in 0..3 {
            for c in 0..3 {
                qq[(r, c)] = cols
                    .iter()
                    .enumerate()
                    .map(|(t, &col)| a[(r, col)] * j[(c, t)])
                    .sum::<f64>();
            }
        }
        for row in 0..3 {
            for col in 0..n {
                self.full[(q + row, col)] = a[(row, col)];
                self.full[(col, q + row)] = a[(row, col)];
            }
        }
        for r in 0..3 {
            for c in 0..3 {
                self.full[(q + r, q + c)] = 0.5 * (qq[(r, c)] + qq[(c, r)]);
            }
        }
    }

    /// The full covariance, writable, for tests that build a state by
    /// hand; [`Covariance::sync_core`] afterwards when the core changed.
    #[cfg(test)]
    pub fn full_mut(&mut self) -> &mut DMatrix<f64> {
        &mut self.full
    }

    /// The core as the full covariance has it (tests only).
    #[cfg(test)]
    pub fn sync_core(&mut self) {
        self.core = self.full.fixed_view::<CORE, CORE>(0, 0).into_owned();
    }
}
