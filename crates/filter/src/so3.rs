//! The rotation group, as the filter uses it.
//!
//! Rotations are kept as unit quaternions and perturbed on the RIGHT:
//! `R = R̂ · Exp(δθ)`, with `δθ` in the body frame. This is how the filter
//! avoids the singularity of the paper's global coordinates `Ω` at
//! `|Ω| = π`: the error state is always small, whatever the attitude.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

/// `[v]×`, the matrix of the cross product `v × ·`.
pub fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Re-normalises a quaternion after a product, against rounding drift.
pub fn renorm(mut q: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    q.renormalize();
    q
}

/// The exponential map `so(3) → SO(3)`.
pub fn exp(v: &Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(*v)
}

/// The logarithm `SO(3) → so(3)`, angle in `[0, π]`.
pub fn log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    q.scaled_axis()
}

/// The right Jacobian of `Exp`: `Exp(φ + δ) ≈ Exp(φ) · Exp(J_r(φ) δ)`.
pub fn right_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let th = phi.norm();
    let k = skew(phi);
    if th < 1e-6 {
        return Matrix3::identity() - 0.5 * k + k * k / 6.0;
    }
    let th2 = th * th;
    Matrix3::identity() - (1.0 - th.cos()) / th2 * k + (th - th.sin()) / (th2 * th) * k * k
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn right_jacobian_matches_finite_differences() {
        let phi = Vector3::new(0.7, -1.2, 2.1);
        let j = right_jacobian(&phi);
        let h = 1e-6;
        for i in 0..3 {
            let mut d = Vector3::zeros();
            d[i] = h;
            let num = log(&(exp(&phi).inverse() * exp(&(phi + d)))) / h;
            assert!(
                (num - j.column(i)).norm() < 1e-5,
                "{num} vs {}",
                j.column(i)
            );
        }
    }

    #[test]
    fn exp_log_round_trip_near_pi() {
        for a in [0.0, 1e-9, 1.0, 3.0, std::f64::consts::PI - 1e-6] {
            let v = Vector3::new(1.0, 2.0, -0.5).normalize() * a;
            assert!((log(&exp(&v)) - v).norm() < 1e-8, "{a}");
        }
    }
}
