//! The four directions no camera and IMU can observe — a translation of
//! the whole world and a turn of it about gravity — stay unobserved: no
//! measurement the filter uses moves along them, the transition carries
//! them along, and a new point follows the world it was seen in.

use super::*;

#[test]
fn the_null_space_moves_no_prediction() {
    // Along each of the four directions, every measurement the filter
    // uses predicts the same value: the IMU, the norm of gravity and
    // every point's projection.
    let mut f = moving_filter();
    f.state.gravity = Vector3::new(1.5, -2.0, -9.5).normalize() * 9.81;
    f.state.bg = Vector3::new(0.01, -0.02, 0.005);
    f.state.ba = Vector3::new(0.1, 0.05, -0.2);
    add_three_points(&mut f);
    f.state.flush();
    f.maybe_clone().expect("a first clone");
    // Move the body so that the points are not seen from their anchor.
    f.state.r *= exp(&Vector3::new(0.05, -0.02, 0.03));
    f.state.p += Vector3::new(0.2, -0.1, 0.05);
    let predictions = |f: &Filter| -> Vec<f64> {
        let imu = predict_imu(
            &f.state.r,
            &f.state.omega,
            &f.state.acc,
            &f.state.gravity,
            &f.state.bg,
            &f.state.ba,
        );
        let mut out: Vec<f64> = imu.h.iter().copied().collect();
        out.push(f.state.gravity.norm());
        for pt in &f.state.points {
            let o = f.state.predict_obs(pt, 0).expect("in front");
            out.extend([o.h.x, o.h.y]);
        }
        out
    };
    let at = predictions(&f);
    let n = null_space(&f);
    let eps = 1e-6;
    for col in 0..4 {
        let mut moved = f.clone();
        moved.state.inject(&(n.column(col) * eps));
        let now = predictions(&moved);
        for (a, b) in at.iter().zip(&now) {
            // First order only: the change is O(ε²) along the null space.
            assert!(
                (a - b).abs() < 1e-9,
                "direction {col} moves a prediction: {a} → {b}"
            );
        }
        // And the direction is not nothing: it moves the state.
        assert!(n.column(col).norm() > 0.5);
    }
}

#[test]
fn the_transition_carries_the_null_space_along() {
    // Φ·N(x̂) = N(x̂ predicted): between updates the linearised model
    // keeps the unobservable directions of the real one by itself.
    let mut base = moving_filter();
    base.state.gravity = Vector3::new(1.5, -2.0, -9.5).normalize() * 9.81;
    let before = null_space_core(&base);
    let dt_ns = 5_000_000;
    let dt = dt_ns as f64 * 1e-9;
    let f = analytic_transition(&base, dt);
    base.predict_to(dt_ns);
    let carried = f * before;
    let after = null_space_core(&base);
    assert!(
        (carried - after).amax() < 1e-9,
        "{}",
        (carried - after).amax()
    );
}

#[test]
fn a_triangulated_point_follows_the_world_it_was_seen_in() {
    // A world moved along an unobservable direction (shifted, turned
    // about gravity) gives the same point in the moved world, with the
    // same parameters and covariance: the initialisation tells the
    // filter nothing about where the world is.
    let (f, _) = filter_with_a_triangulated_point(Isometry3::identity());
    let g = Vector3::new(1.5, -2.0, -9.5).normalize();
    let n = f.dim();
    for world in [
        Isometry3::from_parts(
            Translation3::new(3.0, -1.0, 2.0),
            UnitQuaternion::identity(),
        ),
        Isometry3::from_parts(Translation3::identity(), exp(&(g * 2.5))),
    ] {
        let (moved, xw) = filter_with_a_triangulated_point(world);
        let p = &moved.state.points[0];
        let est = moved.state.point_world_of(p).expect("a camera");
        assert!((est - xw).norm() < 1e-9);
        assert!((p.y0 - f.state.points[0].y0).norm() < 1e-9);
        assert!((p.rho - f.state.points[0].rho).abs() < 1e-9);
        if world.rotation.angle() == 0.0 {
            let a = f.state.cov.full().view((n - 3, 0), (3, n));
            let b = moved.state.cov.full().view((n - 3, 0), (3, n));
            let d = (a - b).abs().max() / a.abs().max();
            // Central differences at a shifted position: rounding only.
            assert!(d < 1e-6, "{d}");
        }
    }
}
