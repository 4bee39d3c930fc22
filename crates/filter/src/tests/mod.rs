//! Tests across the filter's parts: the directions no measurement can
//! observe, and the gauge. They need the filter's internals (its nominal
//! state, its Jacobians, its covariance) that no public API exposes, so
//! they live inside the crate; [`fixtures`] are the states they and the
//! modules' own tests build.

mod gauge;
mod null_space;

pub(crate) use fixtures::*;

/// Filters in hand-made states, and what the tests measure of them.
#[allow(dead_code)]
pub(crate) mod fixtures {
    pub(crate) use crate::config::{CameraPrior, FilterConfig};
    pub(crate) use crate::features::track::Track;
    pub(crate) use crate::filter::Filter;
    pub(crate) use crate::model::{point_world, predict_imu};
    pub(crate) use crate::so3::exp;
    pub(crate) use crate::state::layout::*;
    pub(crate) use isfm_proto::camera::CameraIntrinsics;
    pub(crate) use isfm_proto::ImuSample;
    pub(crate) use nalgebra::{
        DMatrix, DVector, Isometry3, Matrix3, SMatrix, Translation3, UnitQuaternion, Vector2,
        Vector3,
    };
    pub(crate) use std::collections::HashMap;

    /// The defaults, the filter started at its first sample (no gravity
    /// window): these tests set the state by hand right after it.
    pub(crate) fn started_at_once() -> FilterConfig {
        let mut c = FilterConfig::default();
        c.gravity.initial_window_s = 0.0;
        c
    }

    /// The first camera of [`moving_filter`].
    pub(crate) fn first_camera() -> CameraPrior {
        CameraPrior {
            camera: 0,
            body_from_camera: Isometry3::from_parts(
                Translation3::new(0.1, -0.05, 0.02),
                exp(&Vector3::new(1.2, -0.3, 0.4)),
            ),
            rotation_sigma_rad: 0.01,
            translation_sigma_m: 0.01,
            intrinsics: CameraIntrinsics::euroc_cam0(),
        }
    }

    /// A second camera 11 cm along the first's x axis, turned a little.
    pub(crate) fn second_camera() -> CameraPrior {
        let first = first_camera();
        CameraPrior {
            camera: 1,
            body_from_camera: first.body_from_camera
                * Isometry3::from_parts(
                    Translation3::new(0.11, 0.0, 0.0),
                    exp(&Vector3::new(0.01, -0.02, 0.005)),
                ),
            ..first
        }
    }

    /// A filter in motion with the [`first_camera`].
    pub(crate) fn moving_filter() -> Filter {
        moving_filter_with(vec![first_camera()])
    }

    /// A filter in motion with `cameras`, in a hand-set state.
    pub(crate) fn moving_filter_with(cameras: Vec<CameraPrior>) -> Filter {
        let mut f = Filter::new(started_at_once(), cameras);
        f.process_imu(&ImuSample {
            stamp_ns: 0,
            gyro_rad_s: [0.0; 3],
            accel_m_s2: [0.0, 0.0, 9.81],
        });
        f.state.r = exp(&Vector3::new(0.3, -2.0, 1.0));
        f.state.p = Vector3::new(1.0, 2.0, 3.0);
        f.state.v = Vector3::new(0.5, -0.2, 0.1);
        f.state.omega = Vector3::new(0.8, -0.4, 1.5);
        f.state.ang_acc = Vector3::new(2.0, 1.0, -3.0);
        f.state.acc = Vector3::new(1.0, -2.0, 0.5);
        f.state.jerk = Vector3::new(-3.0, 2.0, 1.0);
        f
    }

    /// The error between two filters' nominal states, in the error-state
    /// coordinates (core only).
    pub(crate) fn core_error(a: &Filter, b: &Filter) -> [f64; CORE] {
        let mut e = [0.0; CORE];
        let mut put = |i: usize, v: Vector3<f64>| e[i..i + 3].copy_from_slice(v.as_slice());
        put(TH, (a.state.r.inverse() * b.state.r).scaled_axis());
        put(POS, b.state.p - a.state.p);
        put(VEL, b.state.v - a.state.v);
        put(OMEGA, b.state.omega - a.state.omega);
        put(ANG_ACC, b.state.ang_acc - a.state.ang_acc);
        put(ACC, b.state.acc - a.state.acc);
        put(JERK, b.state.jerk - a.state.jerk);
        put(GRAV, b.state.gravity - a.state.gravity);
        put(BG, b.state.bg - a.state.bg);
        put(BA, b.state.ba - a.state.ba);
        e
    }

    /// The analytic F of one step from `base`, by applying the row
    /// operations to the identity.
    pub(crate) fn analytic_transition(base: &Filter, dt: f64) -> SMatrix<f64, CORE, CORE> {
        let t = base.state.motion().advance(dt);
        let mut f = SMatrix::<f64, CORE, CORE>::identity();
        t.apply_rows(&mut f);
        f
    }

    /// A filter with a clone, moved on from it, and a point seen from both;
    /// the world is first moved by `world` (a rigid motion).
    /// Three points at depths 2–9 m, entered at the depth prior.
    pub(crate) fn add_three_points(f: &mut Filter) {
        for (id, z, d) in [
            (1, [0.1, -0.05], 4.0),
            (2, [-0.3, 0.2], 2.0),
            (3, [0.0, 0.4], 9.0),
        ] {
            f.add_point(0, id, Vector2::new(z[0], z[1]), d, 1.0);
        }
    }

    /// A filter with one clone, moved on since, and a point at 3 m in
    /// front of the clone's camera: what it sees now and at the clone.
    pub(crate) fn filter_seeing_a_point_from_a_clone(
        world: Isometry3<f64>,
    ) -> (Filter, Vector2<f64>, Vector2<f64>, Vector3<f64>) {
        let mut f = moving_filter();
        f.state.gravity = Vector3::new(1.5, -2.0, -9.5).normalize() * 9.81;
        // Some pose uncertainty for the clone to copy.
        f.predict_to(200_000_000);
        f.state.flush();
        f.state.r = world.rotation * f.state.r;
        f.state.p = (world * nalgebra::Point3::from(f.state.p)).coords;
        f.state.v = world.rotation * f.state.v;
        f.state.acc = world.rotation * f.state.acc;
        f.state.jerk = world.rotation * f.state.jerk;
        f.maybe_clone().expect("a first clone");
        let xw = f.state.world_from_camera(0, &[0.0; POSE_MOUNT])
            * nalgebra::Point3::new(0.4, -0.3, 3.0);
        let then = f.state.world_from_camera(0, &[0.0; POSE_MOUNT]).inverse() * xw;
        f.predict_to(400_000_000);
        f.state.flush();
        f.state.r *= exp(&Vector3::new(0.05, -0.02, 0.03));
        f.state.p += world.rotation * Vector3::new(0.6, -0.3, 0.1);
        let now = f.state.world_from_camera(0, &[0.0; POSE_MOUNT]).inverse() * xw;
        let z = Vector2::new(now.x / now.z, now.y / now.z);
        let zc = Vector2::new(then.x / then.z, then.y / then.z);
        (f, z, zc, xw.coords)
    }

    pub(crate) fn filter_with_a_triangulated_point(
        world: Isometry3<f64>,
    ) -> (Filter, Vector3<f64>) {
        let (mut f, z, zc, xw) = filter_seeing_a_point_from_a_clone(world);
        let t = f.triangulated_point(0, z, (0, 0, zc), 1.0).expect("finite");
        f.add_triangulated_point(0, 9, z, t);
        (f, xw)
    }

    /// The point's world position and its covariance with the world
    /// position and with the body pose (numerical Jacobian of
    /// `point_world_of` over the whole error state).
    pub(crate) fn point_world_moments(
        f: &Filter,
        i: usize,
    ) -> (Vector3<f64>, Matrix3<f64>, SMatrix<f64, 3, 6>) {
        let n = f.dim();
        let x = f
            .state
            .point_world_of(&f.state.points[i])
            .expect("a camera");
        let mut j = DMatrix::zeros(3, n);
        let h = 1e-6;
        for c in 0..n {
            let mut dx = DVector::zeros(n);
            dx[c] = h;
            let mut a = f.clone();
            a.state.inject(&dx);
            let mut b = f.clone();
            b.state.inject(&(-dx));
            let d = (a
                .state
                .point_world_of(&a.state.points[i])
                .expect("a camera")
                - b.state
                    .point_world_of(&b.state.points[i])
                    .expect("a camera"))
                / (2.0 * h);
            j.set_column(c, &d);
        }
        let cov = f.covariance();
        let sxx = &j * &cov * j.transpose();
        let mut pose = SMatrix::<f64, 3, 6>::zeros();
        let jp = &j * &cov;
        for d in 0..3 {
            for c in 0..3 {
                pose[(d, c)] = jp[(d, TH + c)];
                pose[(d, 3 + c)] = jp[(d, POS + c)];
            }
        }
        (x, Matrix3::from_fn(|r, c| sxx[(r, c)]), pose)
    }

    /// The same world position, and to 10⁻⁵ the same covariance and
    /// covariance with the body pose.
    pub(crate) fn assert_same_moments(
        (x0, sxx0, pose0): (Vector3<f64>, Matrix3<f64>, SMatrix<f64, 3, 6>),
        (x1, sxx1, pose1): (Vector3<f64>, Matrix3<f64>, SMatrix<f64, 3, 6>),
    ) {
        assert_same_point((x0, sxx0), (x1, sxx1));
        for r in 0..3 {
            for c in 0..6 {
                assert!(
                    (pose1[(r, c)] - pose0[(r, c)]).abs() < 1e-5 * pose0.abs().max(),
                    "Σ_X,pose {pose0} → {pose1}"
                );
            }
        }
    }

    /// The same world position, and to 10⁻⁵ the same covariance.
    pub(crate) fn assert_same_point(
        (x0, sxx0): (Vector3<f64>, Matrix3<f64>),
        (x1, sxx1): (Vector3<f64>, Matrix3<f64>),
    ) {
        assert!((x1 - x0).norm() < 1e-12, "{x0} → {x1}");
        let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-12);
        for r in 0..3 {
            for c in 0..3 {
                assert!(
                    rel(sxx1[(r, c)], sxx0[(r, c)]) < 1e-5,
                    "Σ_X {sxx0} → {sxx1}"
                );
            }
        }
    }

    /// The directions no measurement can see, at the filter's current
    /// estimate: a translation of the whole world (columns 0–2) and a
    /// rotation of it about gravity (column 3), as error-state changes of
    /// the core (rows 0–29). The mountings, in the body, do not move.
    pub(crate) fn null_space_core(f: &Filter) -> SMatrix<f64, CORE, 4> {
        let mut n = SMatrix::<f64, CORE, 4>::zeros();
        for d in 0..3 {
            n[(POS + d, d)] = 1.0;
        }
        let g = f.state.gravity / f.state.gravity.norm().max(1e-9);
        let mut put = |i: usize, v: Vector3<f64>| n.fixed_view_mut::<3, 1>(i, 3).copy_from(&v);
        // R ← Exp(εg)·R is R·Exp(ε Rᵀg) on the right.
        put(TH, f.state.r.inverse() * g);
        put(POS, g.cross(&f.state.p));
        put(VEL, g.cross(&f.state.v));
        put(ACC, g.cross(&f.state.acc));
        put(JERK, g.cross(&f.state.jerk));
        // γ turns about itself; ω, its rate and the biases are in the body.
        n
    }

    /// [`null_space_core`] with the rows of every passive state: each
    /// clone moves as the body does, each point's `(y0, ρ)` so that its
    /// world position follows the world (`J⁻¹·δX` with
    /// `J = ∂X/∂(y0, ρ)`).
    pub(crate) fn null_space(f: &Filter) -> DMatrix<f64> {
        let n = f.dim();
        let mut out = DMatrix::zeros(n, 4);
        out.view_mut((0, 0), (CORE, 4))
            .copy_from(&null_space_core(f));
        let g = f.state.gravity / f.state.gravity.norm().max(1e-9);
        for (i, c) in f.state.clones.iter().enumerate() {
            let j = f.state.clone_base() + 6 * i;
            for d in 0..3 {
                out[(j + 3 + d, d)] = 1.0;
            }
            out.view_mut((j, 3), (3, 1)).copy_from(&(c.r.inverse() * g));
            out.view_mut((j + 3, 3), (3, 1)).copy_from(&g.cross(&c.p));
        }
        let base = f.state.point_base();
        for (i, pt) in f.state.points.iter().enumerate() {
            // Relative to a clone, a point does not move with the world.
            if pt.anchor_clone.is_some() {
                continue;
            }
            let Some(k) = f.state.mounts.iter().position(|m| m.camera == pt.camera) else {
                continue;
            };
            let m = &f.state.mounts[k];
            let xw = point_world(&pt.world_from_anchor_body, &m.r_bc, &m.p_bc, &pt.y0, pt.rho);
            // J = R_A·R_bc·D with D = ∂x_a/∂(y0, ρ); D⁻¹ in closed form.
            let to_anchor_camera = (pt.world_from_anchor_body.rotation * m.r_bc).inverse();
            let e = (-pt.rho).exp();
            #[rustfmt::skip]
            let d_inv = Matrix3::new(
                e, 0.0, -e * pt.y0.x,
                0.0, e, -e * pt.y0.y,
                0.0, 0.0, e,
            );
            let j_inv = d_inv * to_anchor_camera.to_rotation_matrix().into_inner();
            let j = base + 3 * i;
            for d in 0..3 {
                out.view_mut((j, d), (3, 1)).copy_from(&j_inv.column(d));
            }
            out.view_mut((j, 3), (3, 1))
                .copy_from(&(j_inv * g.cross(&xw)));
        }
        out
    }

    /// `max |H·N|` over the filter's point observations, for the
    /// measurements `z = h(x)` (the Jacobian does not depend on `z`).
    pub(crate) fn max_h_times_null(f: &Filter, n: &DMatrix<f64>) -> f64 {
        let mut worst: f64 = 0.0;
        for i in 0..f.state.points.len() {
            let h = f
                .state
                .predict_obs(&f.state.points[i], 0)
                .expect("in front")
                .h;
            let o = f.observe(0, i, h, None).expect("in front");
            for row in 0..2 {
                for col in 0..n.ncols() {
                    worst = worst.max(Filter::h_dot(&o, row, |c| n[(c, col)]).abs());
                }
            }
        }
        worst
    }
}
