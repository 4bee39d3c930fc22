//! The two dense kernels of the covariance update, arranged so that nearly
//! all their work goes through `gemm`: of nalgebra's kernels it is the one
//! that is blocked and vectorised (by `matrixmultiply`), several times
//! faster than its triangular solve, which runs one column at a time.

use nalgebra::{DMatrix, DMatrixView};

/// Rows of a block row in the products with a triangular or symmetric
/// result. Smaller blocks skip more of the zero (or mirrored) triangle but
/// give `gemm` thinner panels.
const BLOCK: usize = 48;

/// Side of the tiles the upper triangle is mirrored in: the column-major
/// reads and the strided writes of a tile both stay in the L1 cache.
const TILE: usize = 32;

/// `L⁻¹·B` for a lower-triangular `L` (m×m; its upper triangle is not
/// read) and `B` (m×n). `None` if `L` has a zero (or non-finite entry) on
/// its diagonal.
///
/// It inverts `L` (m³/6 multiply-adds, a small share of the m²n/2 of the
/// product for n ≫ m) and multiplies by block rows, each only with the
/// columns of `L⁻¹` left of its diagonal: nalgebra's own triangular solve
/// goes one column of `B` at a time, several times slower than `gemm`.
pub fn lower_solve(l: &DMatrix<f64>, b: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let m = l.nrows();
    debug_assert_eq!(l.ncols(), m);
    debug_assert_eq!(b.nrows(), m);
    let inv = lower_inverse(l)?;
    let mut out = DMatrix::zeros(m, b.ncols());
    let mut r0 = 0;
    while r0 < m {
        let r1 = (r0 + BLOCK).min(m);
        out.view_mut((r0, 0), (r1 - r0, b.ncols())).gemm(
            1.0,
            &inv.view((r0, 0), (r1 - r0, r1)),
            &b.rows(0, r1),
            0.0,
        );
        r0 = r1;
    }
    Some(out)
}

/// The inverse of a lower-triangular matrix, column by column by forward
/// substitution (each step a contiguous axpy down a column of `L`).
fn lower_inverse(l: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let m = l.nrows();
    let ls = l.as_slice();
    let mut inv = DMatrix::zeros(m, m);
    let xs = inv.as_mut_slice();
    for j in 0..m {
        let x = &mut xs[j * m..(j + 1) * m];
        x[j] = 1.0;
        for k in j..m {
            let d = ls[k * m + k];
            if d == 0.0 || !d.is_finite() {
                return None;
            }
            x[k] /= d;
            let xk = x[k];
            for (xi, lik) in x[k + 1..].iter_mut().zip(&ls[k * m + k + 1..(k + 1) * m]) {
                *xi -= xk * lik;
            }
        }
    }
    Some(inv)
}

/// `T ← T − A·B` on the trailing block `T = M[off.., off..]` of a
/// square matrix, for a product known to be symmetric (`A` p×k, `B` k×p,
/// `T` p×p and symmetric): only the block rows' parts on and left of the
/// diagonal are computed and the upper triangle is mirrored from the
/// lower, a little over half the work of the whole product. `T` comes out
/// exactly symmetric.
pub fn sub_symmetric_product(
    mat: &mut DMatrix<f64>,
    off: usize,
    a: DMatrixView<'_, f64>,
    b: DMatrixView<'_, f64>,
) {
    let p = mat.nrows() - off;
    debug_assert_eq!(mat.ncols(), mat.nrows());
    debug_assert_eq!(a.nrows(), p);
    debug_assert_eq!(b.ncols(), p);
    let mut r0 = 0;
    while r0 < p {
        let r1 = (r0 + BLOCK).min(p);
        mat.view_mut((off + r0, off), (r1 - r0, r1)).gemm(
            -1.0,
            &a.rows(r0, r1 - r0),
            &b.columns(0, r1),
            1.0,
        );
        r0 = r1;
    }
    mirror_lower(mat, off);
}

/// Copies the lower triangle of `M[off.., off..]` onto its upper one.
fn mirror_lower(mat: &mut DMatrix<f64>, off: usize) {
    let ld = mat.nrows();
    let data = mat.as_mut_slice();
    for i0 in (off..ld).step_by(TILE) {
        for j0 in (i0..ld).step_by(TILE) {
            // A tile of rows i0.., columns j0.. on or above the diagonal:
            // M[i, j] = M[j, i], read down column i.
            for i in i0..(i0 + TILE).min(ld) {
                for j in j0.max(i + 1)..(j0 + TILE).min(ld) {
                    data[i + j * ld] = data[j + i * ld];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Entries in [-1, 1) from a fixed seed.
    fn seeded(rows: usize, cols: usize, seed: u64) -> DMatrix<f64> {
        let mut s = seed;
        DMatrix::from_fn(rows, cols, |_, _| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (s >> 11) as f64 / (1u64 << 52) as f64 - 1.0
        })
    }

    #[test]
    fn triangular_solve_matches_nalgebras() {
        // Sizes below, at and across the block size.
        for m in [1, 7, 47, 48, 49, 100] {
            let a = seeded(m, m, m as u64);
            let spd = &a * a.transpose() + DMatrix::identity(m, m) * m as f64;
            let mut l = spd.cholesky().expect("positive definite").l();
            let b = seeded(m, 33, 7);
            let expect = l.solve_lower_triangular(&b).expect("invertible");
            // The upper triangle is not read.
            for j in 1..m {
                l[(0, j)] = f64::NAN;
            }
            let x = lower_solve(&l, &b).expect("invertible");
            assert!((&x - &expect).amax() < 1e-12, "m = {m}");
        }
    }

    #[test]
    fn triangular_solve_refuses_a_singular_factor() {
        let mut l = DMatrix::<f64>::identity(20, 20);
        l[(18, 18)] = 0.0;
        assert!(lower_solve(&l, &seeded(20, 3, 1)).is_none());
        l[(18, 18)] = f64::NAN;
        assert!(lower_solve(&l, &seeded(20, 3, 1)).is_none());
    }

    #[test]
    fn symmetric_product_matches_the_whole_product() {
        for (p, k) in [(1, 3), (31, 2), (47, 5), (48, 10), (49, 1), (210, 100)] {
            let a = seeded(p, k, p as u64);
            let w = seeded(k, k, 3);
            // A·(W·Wᵀ)·Aᵀ: symmetric, as in both uses.
            let b = &w * w.transpose() * a.transpose();
            // On the trailing block of a bigger matrix, whose other
            // entries stay as they are.
            for off in [0, 5] {
                let c = seeded(p + off, p + off, 11);
                let m0 = &c + c.transpose();
                let mut m = m0.clone();
                sub_symmetric_product(&mut m, off, a.as_view(), b.as_view());
                let mut expect = m0.clone();
                let block = m0.view((off, off), (p, p)) - &a * &b;
                expect.view_mut((off, off), (p, p)).copy_from(&block);
                assert!((&m - &expect).amax() < 1e-10 * (k as f64), "p = {p}");
                assert_eq!(m, m.transpose());
            }
        }
    }
}
