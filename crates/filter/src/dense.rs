//! The two dense kernels of the covariance update, arranged so that nearly
//! all their work goes through `gemm`: of nalgebra's kernels it is the one
//! that is blocked and vectorised (by `matrixmultiply`), several times
//! faster than its triangular solve, which runs one column at a time.

use nalgebra::{DMatrix, Dyn, Matrix, MatrixView, Storage};

/// Rows of a block row in the products with a triangular or symmetric
/// result. Smaller blocks skip more of the zero (or mirrored) triangle but
/// give `gemm` thinner panels.
const BLOCK: usize = 32;

/// Splits `0..p` into block ranges of about `BLOCK` rows (at most 8
/// more) and nearly the same size, cut at multiples of `gemm`'s 8-row
/// kernel where possible (edge tiles take its slower masked kernel). A
/// remainder of a few rows would send its product down nalgebra's path
/// for thin matrices (one column at a time, for any side of 5 or less)
/// instead of `gemm`'s.
fn blocks(p: usize) -> impl Iterator<Item = (usize, usize)> {
    let count = p.div_ceil(BLOCK).max(1);
    let cut = move |i: usize| match i {
        0 => 0,
        i if i == count => p,
        i => (i * p / count + 4) / 8 * 8,
    };
    (0..count).map(move |i| (cut(i), cut(i + 1)))
}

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
    for (r0, r1) in blocks(m) {
        out.view_mut((r0, 0), (r1 - r0, b.ncols())).gemm(
            1.0,
            &inv.view((r0, 0), (r1 - r0, r1)),
            &b.rows(0, r1),
            0.0,
        );
    }
    Some(out)
}

/// The inverse of a lower-triangular matrix by forward substitution,
/// four columns at a time: each column of `L` below the diagonal is read
/// once for the four (a contiguous axpy into each, fused), and the
/// diagonal is inverted once rather than divided by at every step.
fn lower_inverse(l: &DMatrix<f64>) -> Option<DMatrix<f64>> {
    let m = l.nrows();
    let ls = l.as_slice();
    let mut recip = Vec::with_capacity(m);
    for k in 0..m {
        let d = ls[k * m + k];
        if d == 0.0 || !d.is_finite() {
            return None;
        }
        recip.push(1.0 / d);
    }
    let mut inv = DMatrix::zeros(m, m);
    let xs = inv.as_mut_slice();
    let mut blocks = xs.chunks_mut(4 * m);
    for j0 in (0..m).step_by(4) {
        let Some(block) = blocks.next() else { break };
        let mut cols: Vec<&mut [f64]> = block.chunks_exact_mut(m).collect();
        for (c, x) in cols.iter_mut().enumerate() {
            x[j0 + c] = 1.0;
        }
        // Column j0 + c is zero above row j0 + c, so it takes no part in
        // the steps before its own (its x[k] is zero there): all the
        // block's columns go through every step from j0 on.
        for k in j0..m {
            let lcol = &ls[k * m + k + 1..(k + 1) * m];
            if let [a, b, c, d] = &mut cols[..] {
                a[k] *= recip[k];
                b[k] *= recip[k];
                c[k] *= recip[k];
                d[k] *= recip[k];
                let (xa, xb, xc, xd) = (a[k], b[k], c[k], d[k]);
                // Slices of one length, so that the loop carries no
                // bounds checks and vectorises.
                let n = lcol.len();
                let (a, b, c, d) = (
                    &mut a[k + 1..k + 1 + n],
                    &mut b[k + 1..k + 1 + n],
                    &mut c[k + 1..k + 1 + n],
                    &mut d[k + 1..k + 1 + n],
                );
                for i in 0..n {
                    let lik = lcol[i];
                    a[i] -= xa * lik;
                    b[i] -= xb * lik;
                    c[i] -= xc * lik;
                    d[i] -= xd * lik;
                }
            } else {
                for x in cols.iter_mut() {
                    x[k] *= recip[k];
                    let xk = x[k];
                    for (xi, lik) in x[k + 1..].iter_mut().zip(lcol) {
                        *xi -= xk * lik;
                    }
                }
            }
        }
    }
    Some(inv)
}

/// `T ← T − Xᵀ·Y` on the trailing block `T = M[off.., off..]` of a
/// square matrix, for a product known to be symmetric (`X`, `Y` k×p, `T`
/// p×p and symmetric): only the block rows' parts on and left of the
/// diagonal are computed and the upper triangle is mirrored from the
/// lower, a little over half the work of the whole product. `T` comes out
/// exactly symmetric.
///
/// `Xᵀ` is read in place through a strided view: `gemm` packs its operands
/// into blocks anyway, where a transposed copy would be a strided pass over
/// the whole matrix. Only nalgebra's path for thin products (a side of 5 or
/// less, one column at a time) cannot take such a view, so there `Xᵀ` is
/// copied.
pub fn sub_symmetric_product(
    mat: &mut DMatrix<f64>,
    off: usize,
    x: &DMatrix<f64>,
    y: &DMatrix<f64>,
) {
    let p = mat.nrows() - off;
    debug_assert_eq!(mat.ncols(), mat.nrows());
    debug_assert_eq!(x.shape(), (y.nrows(), p));
    debug_assert_eq!(y.ncols(), p);
    if x.nrows() > THIN && p > THIN {
        lower_blocks_sub(mat, off, &transposed(x), y);
    } else {
        lower_blocks_sub(mat, off, &x.transpose(), y);
    }
    mirror_lower(mat, off);
}

/// The sides at or under which nalgebra's `gemm` takes its path for thin
/// products instead of `matrixmultiply`.
const THIN: usize = 5;

/// The lower block rows of `M[off.., off..] −= A·B`.
fn lower_blocks_sub<SA: Storage<f64, Dyn, Dyn>>(
    mat: &mut DMatrix<f64>,
    off: usize,
    a: &Matrix<f64, Dyn, Dyn, SA>,
    b: &DMatrix<f64>,
) {
    for (r0, r1) in blocks(mat.nrows() - off) {
        mat.view_mut((off + r0, off), (r1 - r0, r1)).gemm(
            -1.0,
            &a.rows(r0, r1 - r0),
            &b.columns(0, r1),
            1.0,
        );
    }
}

/// `Mᵀ` as a view of `M`'s own storage.
fn transposed(m: &DMatrix<f64>) -> MatrixView<'_, f64, Dyn, Dyn, Dyn, Dyn> {
    MatrixView::from_slice_with_strides_generic(
        m.as_slice(),
        Dyn(m.ncols()),
        Dyn(m.nrows()),
        Dyn(m.nrows()),
        Dyn(1),
    )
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
    fn blocks_cover_the_rows_evenly() {
        for p in 1..400 {
            let b: Vec<_> = blocks(p).collect();
            assert_eq!(b[0].0, 0);
            assert_eq!(b[b.len() - 1].1, p);
            assert!(b.windows(2).all(|w| w[0].1 == w[1].0));
            let sizes: Vec<usize> = b.iter().map(|(a, b)| b - a).collect();
            let (lo, hi) = (sizes.iter().min(), sizes.iter().max());
            assert!(hi <= Some(&(BLOCK + 8)), "p = {p}: {b:?}");
            assert!(
                hi.zip(lo).is_some_and(|(h, l)| h - l <= 16),
                "p = {p}: {b:?}"
            );
            assert!(
                b[..b.len() - 1].iter().all(|(_, e)| e % 8 == 0),
                "p = {p}: {b:?}"
            );
            assert!(lo > Some(&5) || b.len() == 1, "p = {p}: {b:?}");
        }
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
        // Thin and thick on either side, below, at and across the blocks.
        for (p, k) in [
            (1, 3),
            (5, 8),
            (6, 8),
            (31, 2),
            (47, 5),
            (48, 6),
            (49, 1),
            (210, 100),
        ] {
            let x = seeded(k, p, p as u64);
            let w = seeded(k, k, 3);
            // Xᵀ·(W·Wᵀ)·X: symmetric, as in both uses.
            let y = &w * w.transpose() * &x;
            // On the trailing block of a bigger matrix, whose other
            // entries stay as they are.
            for off in [0, 5] {
                let c = seeded(p + off, p + off, 11);
                let m0 = &c + c.transpose();
                let mut m = m0.clone();
                sub_symmetric_product(&mut m, off, &x, &y);
                let mut expect = m0.clone();
                let block = m0.view((off, off), (p, p)) - x.transpose() * &y;
                expect.view_mut((off, off), (p, p)).copy_from(&block);
                assert!(
                    (&m - &expect).amax() < 1e-10 * (k as f64),
                    "p = {p}, k = {k}"
                );
                assert_eq!(m, m.transpose());
            }
        }
    }
}
