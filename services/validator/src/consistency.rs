//! Pose-error conventions, NEES, and calibration and gravity errors.
//!
//! ## Conventions
//!
//! The estimator's covariance ([`isfm_proto::state::cov_index`]) holds the
//! rotation error as a *right* perturbation in the body frame:
//! `R_true = R_est · Exp(δθ)`, so `δθ = Log(R_estᵀ · R_true)`, and the
//! position error in the world frame: `δp = p_true − p_est`. [`pose_error`]
//! returns exactly these, so that `nees(δθ, P_θθ)` and `nees(δp, P_pp)` are
//! meaningful. (With a left perturbation `R_true = Exp(δθ_w) · R_est` the
//! vector would be `δθ_w = R_est · δθ`, in world coordinates, and would need
//! the covariance rotated by `R_est`: mixing the two is the classic way to
//! get a NEES that looks fine only while the vehicle faces its start
//! direction.)

use nalgebra::{DMatrix, DVector, Isometry3, UnitQuaternion, Vector3};

/// The rotation angle of `q` in radians, in `[0, π]`.
///
/// `2·atan2(|v|, |w|)` rather than nalgebra's `2·acos(|w|)`: `acos` near 1
/// loses half the digits, about 3e-8 rad, which is the size of the
/// frame-to-frame rotations evo's RPE compares.
pub fn rotation_angle_rad(q: &UnitQuaternion<f64>) -> f64 {
    2.0 * q.imag().norm().atan2(q.w.abs())
}

/// The rotation vector `Log(q)` (axis × angle, angle in `[0, π]`), accurate
/// for tiny angles.
pub fn rotation_log(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    // q and −q are the same rotation; w ≥ 0 picks the angle in [0, π].
    let (w, v) = if q.w < 0.0 {
        (-q.w, -q.imag())
    } else {
        (q.w, q.imag())
    };
    let n = v.norm();
    if n < 1e-12 {
        // Log ≈ 2v/w to first order; exact at the identity.
        return v * (2.0 / w);
    }
    v * (2.0 * n.atan2(w) / n)
}

/// The angle between two rotations, degrees: the angle of `aᵀ b`.
pub fn rotation_error_deg(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
    rotation_angle_rad(&(a.inverse() * b)).to_degrees()
}

/// The error of an estimated pose against the truth, in the conventions of
/// the estimator's covariance (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PoseError {
    /// `δθ = Log(R_estᵀ R_true)`, rad, body frame (right perturbation).
    pub rotation_body_rad: Vector3<f64>,
    /// `δp = p_true − p_est`, m, world frame.
    pub position_world_m: Vector3<f64>,
}

/// The error of `world_from_body_est` against `world_from_body_true`, both
/// in the same world.
pub fn pose_error(
    world_from_body_est: &Isometry3<f64>,
    world_from_body_true: &Isometry3<f64>,
) -> PoseError {
    PoseError {
        rotation_body_rad: rotation_log(
            &(world_from_body_est.rotation.inverse() * world_from_body_true.rotation),
        ),
        position_world_m: world_from_body_true.translation.vector
            - world_from_body_est.translation.vector,
    }
}

/// The normalised estimation error squared `eᵀ P⁻¹ e` of `error` under the
/// row-major covariance `cov` (`n × n` for `n = error.len()`).
///
/// Solved through a Cholesky factor rather than an inverse, so that a
/// nearly singular `P` is not silently amplified into a huge but finite
/// number. `None` if the sizes disagree, a value is not finite, or `P`
/// (symmetrised, since a covariance from the wire carries rounding
/// asymmetry) is not positive definite.
pub fn nees(error: &[f64], cov: &[f64]) -> Option<f64> {
    let n = error.len();
    if n == 0 || cov.len() != n * n {
        return None;
    }
    if !error.iter().chain(cov).all(|v| v.is_finite()) {
        return None;
    }
    let p = DMatrix::from_row_slice(n, n, cov);
    let p = (&p + p.transpose()) * 0.5;
    let chol = p.cholesky()?;
    // Cholesky succeeds on matrices that are positive definite only by
    // rounding; reject a factor whose diagonal collapses relative to its
    // largest entry, where eᵀP⁻¹e would be numerically meaningless.
    let l = chol.l_dirty();
    let diag = l.diagonal();
    let dmax = diag.iter().fold(0.0_f64, |m, d| m.max(d.abs()));
    if diag.iter().any(|d| d.is_nan() || *d <= dmax * 1e-12) {
        return None;
    }
    let e = DVector::from_column_slice(error);
    let y = l.solve_lower_triangular(&e)?;
    Some(y.norm_squared())
}

/// The NEES of `error` against the block of `cov` it is the error of
/// (starting at row and column `start`, as big as `error`); `None` when
/// the block does not fit or is not a covariance.
pub fn block_nees(cov: &isfm_proto::Covariance, start: usize, error: &[f64]) -> Option<f64> {
    cov.block(start, error.len()).and_then(|p| nees(error, &p))
}

/// The error of an estimated camera mounting against a reference, both
/// `body_from_camera` (EuRoC's `T_BS`): `(rotation error in degrees,
/// translation error in metres)`. The translation error is the distance
/// between the two camera origins expressed in the body frame, which is
/// what a user who measures the rig would compare.
pub fn calib_errors(
    est_body_from_camera: &Isometry3<f64>,
    true_body_from_camera: &Isometry3<f64>,
) -> (f64, f64) {
    (
        rotation_error_deg(
            &est_body_from_camera.rotation,
            &true_body_from_camera.rotation,
        ),
        (est_body_from_camera.translation.vector - true_body_from_camera.translation.vector).norm(),
    )
}

/// The angle between the estimated and the true gravity vectors, degrees,
/// both in the same frame; `None` if either is zero or not finite.
/// `atan2(|a × b|, a · b)` keeps its precision at small angles, where
/// `acos` of the normalised dot product does not.
pub fn gravity_dir_err_deg(est: &Vector3<f64>, truth: &Vector3<f64>) -> Option<f64> {
    let finite = |v: &Vector3<f64>| v.iter().all(|x| x.is_finite()) && v.norm() > 0.0;
    if !finite(est) || !finite(truth) {
        return None;
    }
    Some(est.cross(truth).norm().atan2(est.dot(truth)).to_degrees())
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use nalgebra::{Matrix3, Translation3};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::StandardNormal;

    #[test]
    fn log_inverts_exp_including_tiny_and_near_pi_angles() {
        for v in [
            Vector3::new(1e-9, -2e-9, 3e-10),
            Vector3::new(0.3, -0.2, 0.1),
            Vector3::new(0.0, 0.0, std::f64::consts::PI - 1e-6),
        ] {
            let q = UnitQuaternion::from_scaled_axis(v);
            assert_relative_eq!(rotation_log(&q), v, max_relative = 1e-9);
            assert_relative_eq!(rotation_angle_rad(&q), v.norm(), max_relative = 1e-12);
        }
    }

    #[test]
    fn pose_error_is_a_right_perturbation_in_the_body_frame() {
        let r_est = UnitQuaternion::from_euler_angles(0.4, -0.3, 2.0);
        let dtheta = Vector3::new(0.01, -0.02, 0.03);
        let est = Isometry3::from_parts(Translation3::new(1.0, 2.0, 3.0), r_est);
        let truth = Isometry3::from_parts(
            Translation3::new(1.1, 2.0, 2.9),
            r_est * UnitQuaternion::from_scaled_axis(dtheta),
        );
        let e = pose_error(&est, &truth);
        assert_relative_eq!(e.rotation_body_rad, dtheta, max_relative = 1e-12);
        assert_relative_eq!(
            e.position_world_m,
            Vector3::new(0.1, 0.0, -0.1),
            epsilon = 1e-12
        );
    }

    #[test]
    fn nees_of_samples_drawn_from_the_covariance_averages_to_the_dimension() {
        // A correlated 3×3 covariance P = A Aᵀ; samples e = A z, z ~ N(0, I).
        let a = Matrix3::new(0.2, 0.0, 0.0, 0.05, 0.1, 0.0, -0.03, 0.02, 0.3);
        let p = a * a.transpose();
        let cov: Vec<f64> = (0..9).map(|i| p[(i / 3, i % 3)]).collect();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let n = 20_000;
        let mean = (0..n)
            .map(|_| {
                let z = Vector3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal));
                let e = a * z;
                nees(e.as_slice(), &cov).unwrap()
            })
            .sum::<f64>()
            / n as f64;
        // χ²(3) has variance 6: the mean of 20 000 has σ ≈ 0.017.
        assert!((mean - 3.0).abs() < 0.07, "mean NEES {mean}");
    }

    #[test]
    fn nees_rejects_what_is_not_a_covariance() {
        assert_eq!(nees(&[1.0, 2.0], &[4.0, 0.0, 0.0, 1.0]), Some(0.25 + 4.0));
        assert!(nees(&[1.0, 2.0], &[1.0, 0.0, 0.0, -1.0]).is_none());
        assert!(nees(&[1.0, 2.0], &[1.0, 1.0, 1.0, 1.0]).is_none());
        assert!(nees(&[1.0, 2.0], &[0.0; 4]).is_none());
        assert!(nees(&[1.0, 2.0], &[1.0, 0.0, 0.0]).is_none());
        assert!(nees(&[f64::NAN, 2.0], &[1.0, 0.0, 0.0, 1.0]).is_none());
    }

    #[test]
    fn the_nees_of_a_block_reads_its_rows_and_columns() {
        let cov = isfm_proto::Covariance {
            dim: 4,
            data: vec![
                9.0, 0.0, 0.0, 0.0, //
                0.0, 4.0, 0.0, 0.0, //
                0.0, 0.0, 1.0, 0.0, //
                0.0, 0.0, 0.0, 25.0,
            ],
        };
        let got = block_nees(&cov, 1, &[2.0, 1.0]).unwrap();
        assert!((got - 2.0).abs() < 1e-12, "{got}");
        assert!(block_nees(&cov, 3, &[1.0, 1.0]).is_none());
    }

    #[test]
    fn calibration_and_gravity_errors() {
        let truth = Isometry3::from_parts(
            Translation3::new(0.1, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 1.0),
        );
        let est = Isometry3::from_parts(
            Translation3::new(0.1, 0.003, 0.004),
            truth.rotation * UnitQuaternion::from_euler_angles(0.01_f64.to_radians(), 0.0, 0.0),
        );
        let (r, t) = calib_errors(&est, &truth);
        assert_relative_eq!(r, 0.01, max_relative = 1e-9);
        assert_relative_eq!(t, 0.005, max_relative = 1e-12);
        let g = Vector3::new(0.0, 0.0, -9.81);
        let tilted = UnitQuaternion::from_euler_angles(1e-6, 0.0, 0.0) * g;
        assert_relative_eq!(
            gravity_dir_err_deg(&tilted, &g).unwrap(),
            1e-6_f64.to_degrees(),
            max_relative = 1e-9
        );
        assert!(gravity_dir_err_deg(&Vector3::zeros(), &g).is_none());
    }
}
