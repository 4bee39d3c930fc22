//! Small numeric helpers: central-difference Jacobians (for the changes
//! of variables whose analytic Jacobians would be long and fragile) and
//! the RANSAC's seeded random numbers.

use nalgebra::{SMatrix, Vector3};

/// Central differences of a function of `N` error-state coordinates.
pub(crate) fn numeric_jacobian<const N: usize>(
    f: &impl Fn(&[f64; N]) -> Vector3<f64>,
) -> SMatrix<f64, 3, N> {
    let mut j = SMatrix::<f64, 3, N>::zeros();
    let h = 1e-6;
    for i in 0..N {
        let mut a = [0.0; N];
        let mut b = [0.0; N];
        a[i] = h;
        b[i] = -h;
        j.set_column(i, &((f(&a) - f(&b)) / (2.0 * h)));
    }
    j
}

/// SplitMix64: the next number of a seeded stream, the same on every
/// machine.
pub(crate) fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}
