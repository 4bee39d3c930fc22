//! The gauge the covariance holds and the Jacobians the updates use must
//! agree: frozen (first-estimate) Jacobians annihilate the unobservable
//! directions at the estimate where the points entered.

use super::*;

#[test]
fn frozen_jacobians_keep_the_gauge_the_covariance_learnt() {
    // Points enter, then their depths move (as they do in the first
    // updates after entering at the depth prior) and the body moves.
    // The covariance still holds the gauge directions at the entry
    // estimate: the Jacobians must annihilate those, not the ones at
    // the estimate of now.
    let mut f = moving_filter();
    f.state.gravity = Vector3::new(1.5, -2.0, -9.5).normalize() * 9.81;
    add_three_points(&mut f);
    f.state.flush();
    for pt in &mut f.state.points {
        assert!(
            pt.first.is_none(),
            "a depth known to 1.0 in log is not frozen"
        );
        pt.first = Some((pt.y0, pt.rho));
    }
    let entry = f.state.points.clone();
    for (i, pt) in f.state.points.iter_mut().enumerate() {
        pt.rho += [0.7, -0.4, 0.5][i];
        pt.y0 += Vector2::new(0.02, -0.01);
    }
    f.state.r *= exp(&Vector3::new(0.05, -0.02, 0.03));
    f.state.p += Vector3::new(0.2, -0.1, 0.05);
    // The gauge as the covariance holds it: the body's rows where the
    // body is (the transition carries them along), the points' where
    // they entered.
    let mut held = f.clone();
    held.state.points = entry;
    let at_entry = null_space(&held);
    let frozen = max_h_times_null(&f, &at_entry);
    assert!(frozen < 1e-9, "frozen: H·N = {frozen}");
    // The same observations linearised at the estimate see the entry
    // gauge: this is the information a plain EKF invents.
    let mut plain = f.clone();
    for pt in &mut plain.state.points {
        pt.first = None;
    }
    let leak = max_h_times_null(&plain, &at_entry);
    assert!(leak > 1e-2, "at the estimate: H·N = {leak}");
    // At the estimate of now, the current gauge is annihilated either
    // way; with the point frozen where it is, the blocks are the
    // plain (finite-difference checked) ones.
    let now = null_space(&plain);
    assert!(max_h_times_null(&plain, &now) < 1e-9);
    for pt in &mut f.state.points {
        pt.first = Some((pt.y0, pt.rho));
    }
    for i in 0..f.state.points.len() {
        let a = f.observe(0, i, Vector2::zeros(), None).expect("in front");
        let b = plain
            .observe(0, i, Vector2::zeros(), None)
            .expect("in front");
        for row in 0..2 {
            for c in 0..15 {
                assert!((a.h[row][c] - b.h[row][c]).abs() < 1e-12);
            }
        }
    }
}
