//! The measurement models of the filter and their Jacobians, as pure
//! functions so that the tests can check each against finite differences.
//!
//! Error-state conventions (see [`crate::filter`] for the layout): body
//! rotation `R = R̂·Exp(δθ)`, camera mounting `R_bc = R̂_bc·Exp(δφ)`, every
//! other state additive.

use crate::so3::skew;
use nalgebra::{
    Isometry3, Matrix2x3, Matrix3, Point3, SMatrix, UnitQuaternion, Vector2, Vector3, Vector6,
};

/// The predicted IMU reading and its Jacobian.
#[derive(Clone, Debug)]
pub struct ImuPrediction {
    /// `[ω + b_g ; Rᵀ(α − γ) + b_a]`.
    pub h: Vector6<f64>,
    /// ∂h/∂(δθ, α, γ, ω, b_g, b_a), as blocks:
    /// accelerometer rows by δθ.
    pub accel_by_theta: Matrix3<f64>,
    /// Accelerometer rows by α (and −γ): `Rᵀ`.
    pub r_transpose: Matrix3<f64>,
}

/// The IMU measurement model of the paper's §4: the gyro measures the
/// angular-velocity state, the accelerometer the specific force
/// `Rᵀ(α − γ)`, both plus their biases.
pub fn predict_imu(
    r: &UnitQuaternion<f64>,
    omega: &Vector3<f64>,
    accel_world: &Vector3<f64>,
    gravity: &Vector3<f64>,
    gyro_bias: &Vector3<f64>,
    accel_bias: &Vector3<f64>,
) -> ImuPrediction {
    let rt = r.to_rotation_matrix().matrix().transpose();
    let f = rt * (accel_world - gravity);
    let mut h = Vector6::zeros();
    h.fixed_rows_mut::<3>(0).copy_from(&(omega + gyro_bias));
    h.fixed_rows_mut::<3>(3).copy_from(&(f + accel_bias));
    ImuPrediction {
        h,
        accel_by_theta: skew(&f),
        r_transpose: rt,
    }
}

/// A point's predicted projection and the Jacobian blocks of it.
#[derive(Clone, Debug)]
pub struct PointPrediction {
    /// Predicted normalised image coordinates.
    pub h: Vector2<f64>,
    /// The point in the camera frame (its depth must stay positive).
    pub camera_m: Vector3<f64>,
    /// ∂h/∂δθ (body rotation).
    pub by_theta: Matrix2x3<f64>,
    /// ∂h/∂p (body position).
    pub by_position: Matrix2x3<f64>,
    /// ∂h/∂δφ (mounting rotation).
    pub by_mount_rotation: Matrix2x3<f64>,
    /// ∂h/∂p_bc (mounting translation).
    pub by_mount_translation: Matrix2x3<f64>,
    /// ∂h/∂(y0, ρ) (the point's own states).
    pub by_point: Matrix2x3<f64>,
    /// ∂h/∂δθ of the anchor body pose, when that pose is a state (a
    /// clone, with the body's error convention).
    pub by_anchor_theta: Matrix2x3<f64>,
    /// ∂h/∂p of the anchor body pose, when that pose is a state.
    pub by_anchor_position: Matrix2x3<f64>,
}

/// The world position of a point held as its projection `y0` and
/// log-depth `ρ` in an anchor camera that saw it. That camera is the body
/// pose `world_from_anchor_body` of the moment (a pose clone in the state,
/// or numbers) composed with the *current* mounting `(r_bc, p_bc)`, so that the point moves with the
/// mounting estimate instead of pinning it: from a camera that has not
/// moved, the mounting is then exactly unobservable at any linearisation
/// point, as it is physically. (With the mounting frozen into the anchor,
/// an EKF gains false information about it from every point whose depth
/// it corrects.)
pub fn point_world(
    world_from_anchor_body: &Isometry3<f64>,
    r_bc: &UnitQuaternion<f64>,
    p_bc: &Vector3<f64>,
    y0: &Vector2<f64>,
    rho: f64,
) -> Vector3<f64> {
    let xa = rho.exp() * Vector3::new(y0.x, y0.y, 1.0);
    // A point, not a vector: the anchor's translation applies.
    (world_from_anchor_body * Point3::from(r_bc * xa + p_bc)).coords
}

/// The paper's vision measurement: the projection of a point into the
/// current camera, `π(R_bcᵀ(Rᵀ(X_w − T) − T_bc))`, with `X_w` from
/// [`point_world`]. `None` when the point is not in front of the camera
/// (depth below 1 cm).
#[allow(clippy::too_many_arguments)]
pub fn predict_point(
    r: &UnitQuaternion<f64>,
    p: &Vector3<f64>,
    r_bc: &UnitQuaternion<f64>,
    p_bc: &Vector3<f64>,
    world_from_anchor_body: &Isometry3<f64>,
    y0: &Vector2<f64>,
    rho: f64,
) -> Option<PointPrediction> {
    let e = rho.exp();
    let xa = e * Vector3::new(y0.x, y0.y, 1.0);
    let xw = point_world(world_from_anchor_body, r_bc, p_bc, y0, rho);
    let rt = r.to_rotation_matrix().matrix().transpose();
    let rbc = r_bc.to_rotation_matrix().into_inner();
    let rbct = rbc.transpose();
    let xb = rt * (xw - p);
    let xc = rbct * (xb - p_bc);
    if xc.z < 0.01 {
        return None;
    }
    let iz = 1.0 / xc.z;
    let h = Vector2::new(xc.x * iz, xc.y * iz);
    let jpi = Matrix2x3::new(iz, 0.0, -xc.x * iz * iz, 0.0, iz, -xc.y * iz * iz);
    let ra = world_from_anchor_body
        .rotation
        .to_rotation_matrix()
        .into_inner();
    let mut dxa: SMatrix<f64, 3, 3> = SMatrix::zeros();
    dxa[(0, 0)] = e;
    dxa[(1, 1)] = e;
    dxa.set_column(2, &(e * Vector3::new(y0.x, y0.y, 1.0)));
    let c_from_w = rbct * rt;
    // The current camera from the anchor body: how a change of the point in
    // the anchor body frame shows in the current camera.
    let c_from_ab = c_from_w * ra;
    let by_position = -(jpi * c_from_w);
    Some(PointPrediction {
        h,
        camera_m: xc,
        by_theta: jpi * rbct * skew(&xb),
        by_position,
        by_anchor_theta: by_position * ra * skew(&(rbc * xa + p_bc)),
        by_anchor_position: -by_position,
        by_mount_rotation: jpi * (skew(&xc) - c_from_ab * rbc * skew(&xa)),
        by_mount_translation: jpi * (c_from_ab - rbct),
        by_point: jpi * c_from_ab * rbc * dxa,
    })
}

/// How a point's world position moves with its parameters,
/// `∂X/∂(y0, ρ)` of [`point_world`].
pub fn point_world_by_params(
    world_from_anchor_body: &Isometry3<f64>,
    r_bc: &UnitQuaternion<f64>,
    y0: &Vector2<f64>,
    rho: f64,
) -> Matrix3<f64> {
    let e = rho.exp();
    let mut dxa = Matrix3::zeros();
    dxa[(0, 0)] = e;
    dxa[(1, 1)] = e;
    dxa.set_column(2, &(e * Vector3::new(y0.x, y0.y, 1.0)));
    world_from_anchor_body
        .rotation
        .to_rotation_matrix()
        .into_inner()
        * r_bc.to_rotation_matrix().into_inner()
        * dxa
}

/// First-estimate Jacobians (Huang, Mourikis and Roumeliotis's FEJ) of a
/// point's projection: `(∂h/∂δθ, ∂h/∂(y0, ρ))` with the point taken at
/// the parameters `(y0_first, ρ_first)` it had when they were frozen, the
/// body and the mounting where they are now. `by_position` is the current
/// `∂h/∂p` ([`PointPrediction::by_position`]).
///
/// Why: the gauge (a rigid motion of the whole world) moves a point's
/// parameters by an amount that depends on them, because the anchor is a
/// fixed pose. The covariance learnt that dependence where the point was
/// when it entered; once its depth has moved, Jacobians at the current
/// estimate no longer see the gauge direction the covariance holds, and
/// every update then reads absolute position and orientation out of
/// points that carry none. With these two blocks `H·N = 0` exactly, `N`
/// the gauge directions at the frozen point, whatever the estimate: a
/// translation `t` (`δp = t`, `δ(y0, ρ) = (∂X/∂(y0, ρ))⁻¹·t`) and a
/// rotation `δφ` (`δθ = Rᵀδφ`, `δp = δφ × p`, the point moved by
/// `δφ × X_first`).
#[allow(clippy::too_many_arguments)]
pub fn first_estimate_blocks(
    r: &UnitQuaternion<f64>,
    p: &Vector3<f64>,
    by_position: &Matrix2x3<f64>,
    world_from_anchor_body: &Isometry3<f64>,
    r_bc: &UnitQuaternion<f64>,
    p_bc: &Vector3<f64>,
    y0_first: &Vector2<f64>,
    rho_first: f64,
) -> (Matrix2x3<f64>, Matrix2x3<f64>) {
    let x_first = point_world(world_from_anchor_body, r_bc, p_bc, y0_first, rho_first);
    let by_params = point_world_by_params(world_from_anchor_body, r_bc, y0_first, rho_first);
    let rm = r.to_rotation_matrix().into_inner();
    (
        by_position * skew(&(p - x_first)) * rm,
        -(by_position * by_params),
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::so3::exp;
    use nalgebra::{SMatrix, Translation3};

    fn num_jac<const M: usize>(
        f: impl Fn(&Vector3<f64>) -> SMatrix<f64, M, 1>,
    ) -> SMatrix<f64, M, 3> {
        let h = 1e-6;
        let mut j = SMatrix::<f64, M, 3>::zeros();
        for i in 0..3 {
            let mut d = Vector3::zeros();
            d[i] = h;
            let mut m = Vector3::zeros();
            m[i] = -h;
            j.set_column(i, &((f(&d) - f(&m)) / (2.0 * h)));
        }
        j
    }

    fn assert_close<const R: usize>(a: &SMatrix<f64, R, 3>, b: &SMatrix<f64, R, 3>, what: &str) {
        let err = (a - b).abs().max();
        let scale = b.abs().max().max(1.0);
        assert!(err < 1e-6 * scale, "{what}: analytic {a} numeric {b}");
    }

    #[test]
    fn imu_jacobians_match_finite_differences() {
        let r = exp(&Vector3::new(0.4, -2.0, 1.1));
        let w = Vector3::new(0.1, 0.2, -0.3);
        let a = Vector3::new(0.5, -1.0, 0.2);
        let g = Vector3::new(0.3, 0.1, -9.8);
        let bg = Vector3::new(0.01, 0.0, -0.02);
        let ba = Vector3::new(0.1, -0.1, 0.05);
        let p = predict_imu(&r, &w, &a, &g, &bg, &ba);
        let acc = |pr: ImuPrediction| -> Vector3<f64> { pr.h.fixed_rows::<3>(3).into() };
        let n = num_jac(|d| acc(predict_imu(&(r * exp(d)), &w, &a, &g, &bg, &ba)));
        assert_close(&p.accel_by_theta, &n, "accel by theta");
        let n = num_jac(|d| acc(predict_imu(&r, &w, &(a + d), &g, &bg, &ba)));
        assert_close(&p.r_transpose, &n, "accel by alpha");
        let n = num_jac(|d| acc(predict_imu(&r, &w, &a, &(g + d), &bg, &ba)));
        assert_close(&(-p.r_transpose), &n, "accel by gravity");
        let n = num_jac(|d| acc(predict_imu(&r, &w, &a, &g, &bg, &(ba + d))));
        assert_close(&Matrix3::identity(), &n, "accel by bias");
        let gyro = |pr: ImuPrediction| -> Vector3<f64> { pr.h.fixed_rows::<3>(0).into() };
        let n = num_jac(|d| gyro(predict_imu(&r, &(w + d), &a, &g, &bg, &ba)));
        assert_close(&Matrix3::identity(), &n, "gyro by omega");
        let n = num_jac(|d| gyro(predict_imu(&r, &w, &a, &g, &(bg + d), &ba)));
        assert_close(&Matrix3::identity(), &n, "gyro by bias");
    }

    /// A body, mounting, anchor and point in general position.
    #[allow(clippy::type_complexity)]
    fn point_fixture() -> (
        UnitQuaternion<f64>,
        Vector3<f64>,
        UnitQuaternion<f64>,
        Vector3<f64>,
        Isometry3<f64>,
        Vector2<f64>,
        f64,
    ) {
        let r = exp(&Vector3::new(0.3, 2.5, -0.4));
        let p = Vector3::new(1.0, -2.0, 0.5);
        let r_bc = exp(&Vector3::new(-1.2, 0.3, 0.9));
        let p_bc = Vector3::new(0.05, -0.1, 0.3);
        let anchor = Isometry3::from_parts(
            Translation3::new(0.5, -1.5, 0.2),
            exp(&Vector3::new(0.2, 2.4, -0.5)),
        );
        let y0 = Vector2::new(0.1, -0.2);
        let rho = 1.3_f64;
        (r, p, r_bc, p_bc, anchor, y0, rho)
    }

    #[test]
    fn point_jacobians_match_finite_differences() {
        let (r, p, r_bc, p_bc, anchor, y0, rho) = point_fixture();
        let f = |r: UnitQuaternion<f64>,
                 p: Vector3<f64>,
                 r_bc: UnitQuaternion<f64>,
                 p_bc: Vector3<f64>,
                 y0: Vector2<f64>,
                 rho: f64| {
            predict_point(&r, &p, &r_bc, &p_bc, &anchor, &y0, rho).expect("in front")
        };
        let base = f(r, p, r_bc, p_bc, y0, rho);
        assert!(base.camera_m.z > 0.5);
        let n = num_jac(|d| f(r * exp(d), p, r_bc, p_bc, y0, rho).h);
        assert_close(&base.by_theta, &n, "by theta");
        let n = num_jac(|d| f(r, p + d, r_bc, p_bc, y0, rho).h);
        assert_close(&base.by_position, &n, "by position");
        let n = num_jac(|d| f(r, p, r_bc * exp(d), p_bc, y0, rho).h);
        assert_close(&base.by_mount_rotation, &n, "by mount rotation");
        let n = num_jac(|d| f(r, p, r_bc, p_bc + d, y0, rho).h);
        assert_close(&base.by_mount_translation, &n, "by mount translation");
        let n = num_jac(|d| f(r, p, r_bc, p_bc, y0 + Vector2::new(d.x, d.y), rho + d.z).h);
        assert_close(&base.by_point, &n, "by point");
        let moved_anchor = |th: &Vector3<f64>, dp: &Vector3<f64>| {
            let a = Isometry3::from_parts(
                Translation3::from(anchor.translation.vector + dp),
                anchor.rotation * exp(th),
            );
            predict_point(&r, &p, &r_bc, &p_bc, &a, &y0, rho)
                .expect("in front")
                .h
        };
        let n = num_jac(|d| moved_anchor(d, &Vector3::zeros()));
        assert_close(&base.by_anchor_theta, &n, "by anchor rotation");
        let n = num_jac(|d| moved_anchor(&Vector3::zeros(), d));
        assert_close(&base.by_anchor_position, &n, "by anchor position");
    }

    #[test]
    fn first_estimate_blocks_match_finite_differences_at_the_estimate() {
        let (r, p, r_bc, p_bc, anchor, y0, rho) = point_fixture();
        let n = num_jac(|d| {
            point_world(
                &anchor,
                &r_bc,
                &p_bc,
                &(y0 + Vector2::new(d.x, d.y)),
                rho + d.z,
            )
        });
        assert_close(
            &point_world_by_params(&anchor, &r_bc, &y0, rho),
            &n,
            "X by (y0, rho)",
        );
        // Frozen where the point is, the blocks are the Jacobians.
        let pred = predict_point(&r, &p, &r_bc, &p_bc, &anchor, &y0, rho).expect("in front");
        let (by_theta, by_point) =
            first_estimate_blocks(&r, &p, &pred.by_position, &anchor, &r_bc, &p_bc, &y0, rho);
        let n = num_jac(|d| {
            predict_point(&(r * exp(d)), &p, &r_bc, &p_bc, &anchor, &y0, rho)
                .expect("in front")
                .h
        });
        assert_close(&by_theta, &n, "frozen by theta");
        let n = num_jac(|d| {
            predict_point(
                &r,
                &p,
                &r_bc,
                &p_bc,
                &anchor,
                &(y0 + Vector2::new(d.x, d.y)),
                rho + d.z,
            )
            .expect("in front")
            .h
        });
        assert_close(&by_point, &n, "frozen by point");
    }

    #[test]
    fn mounting_is_unobservable_from_the_anchor_pose() {
        // Seen again from the body pose where it was anchored, a point's
        // projection does not depend on the mounting at all, whatever the
        // estimate: the Jacobians are zero, not just small.
        let r = exp(&Vector3::new(0.3, 2.5, -0.4));
        let p = Vector3::new(1.0, -2.0, 0.5);
        let anchor = Isometry3::from_parts(Translation3::from(p), r);
        let r_bc = exp(&Vector3::new(-1.2, 0.3, 0.9));
        let p_bc = Vector3::new(0.05, -0.1, 0.3);
        let y0 = Vector2::new(0.1, -0.2);
        let pred = predict_point(&r, &p, &r_bc, &p_bc, &anchor, &y0, 1.3).expect("in front");
        assert!((pred.h - y0).norm() < 1e-12);
        assert!(pred.by_mount_rotation.abs().max() < 1e-12);
        assert!(pred.by_mount_translation.abs().max() < 1e-12);
    }

    #[test]
    fn point_behind_the_camera_is_not_predicted() {
        let anchor = Isometry3::identity();
        let y0 = Vector2::new(0.0, 0.0);
        let r = UnitQuaternion::identity();
        // The body moved 10 m forward, past the point at 5 m.
        let p = Vector3::new(0.0, 0.0, 10.0);
        let out = predict_point(&r, &p, &r, &Vector3::zeros(), &anchor, &y0, 5.0_f64.ln());
        assert!(out.is_none());
    }
}
