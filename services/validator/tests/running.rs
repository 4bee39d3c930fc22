//! `RunningMetrics` against the batch metrics on a simulated run whose
//! errors are drawn from the covariance the states report.

mod common;

use approx::assert_relative_eq;
use isfm_dataset::tum::StampedPose;
use isfm_proto::state::cov_index;
use isfm_proto::{CameraExtrinsics, Covariance, GroundTruth, Pose, StateEstimate};
use isfm_validator::{ate, Alignment, RunningConfig, RunningMetrics};
use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

const GRAVITY_W: [f64; 3] = [0.0, 0.0, -9.81];
const DIM: usize = cov_index::CAMERAS + 6;

/// The true body pose in the ground truth's world at `t` seconds: a loop
/// with turning, climbing and some roll, starting away from the origin.
fn world_from_body(t: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(
            5.0 + 3.0 * (0.5 * t).cos(),
            -2.0 + 3.0 * (0.5 * t).sin(),
            1.0 + 0.2 * t,
        ),
        UnitQuaternion::from_euler_angles(0.1 * (0.9 * t).sin(), 0.05 * t.cos(), 0.5 * t + 0.7),
    )
}

fn ground_truth(stamp_ns: i64) -> GroundTruth {
    common::ground_truth(
        stamp_ns,
        &world_from_body(stamp_ns as f64 * 1e-9),
        GRAVITY_W,
    )
}

fn true_body_from_camera() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.05, -0.02, 0.01),
        UnitQuaternion::from_euler_angles(-1.5, 0.0, -1.5),
    )
}

/// Position and rotation covariance factors (P = A Aᵀ), correlated.
fn factors() -> (Matrix3<f64>, Matrix3<f64>) {
    let a_pos = Matrix3::new(0.02, 0.0, 0.0, 0.005, 0.01, 0.0, -0.004, 0.002, 0.03);
    let a_rot = Matrix3::new(0.003, 0.0, 0.0, 0.001, 0.002, 0.0, 0.0, -0.001, 0.004);
    (a_pos, a_rot)
}

/// A state at `stamp_ns` in the estimator's world (the body frame at t = 0)
/// whose errors are drawn from the covariance it carries; the state at 0 is
/// exact, with a zero covariance, as the filter's start is.
fn state(stamp_ns: i64, rng: &mut ChaCha8Rng) -> StateEstimate {
    let e_from_w = world_from_body(0.0).inverse();
    let truth = e_from_w * world_from_body(stamp_ns as f64 * 1e-9);
    let (a_pos, a_rot) = factors();
    let mut cov = vec![0.0; DIM * DIM];
    let mut est = truth;
    if stamp_ns != 0 {
        let z =
            |rng: &mut ChaCha8Rng| Vector3::from_fn(|_, _| rng.sample::<f64, _>(StandardNormal));
        let dp = a_pos * z(rng);
        let dtheta = a_rot * z(rng);
        // δp = p_true − p_est and R_true = R_est · Exp(δθ).
        est = Isometry3::from_parts(
            Translation3::from(truth.translation.vector - dp),
            truth.rotation * UnitQuaternion::from_scaled_axis(-dtheta),
        );
        for (start, a) in [(cov_index::POSITION, a_pos), (cov_index::ROTATION, a_rot)] {
            let p = a * a.transpose();
            for r in 0..3 {
                for c in 0..3 {
                    cov[(start + r) * DIM + start + c] = p[(r, c)];
                }
            }
        }
        for i in 6..DIM {
            cov[i * DIM + i] = 1e-4;
        }
    }
    let g_e = e_from_w.rotation * Vector3::from(GRAVITY_W);
    // Tilted by 0.5° about an axis perpendicular to it.
    let tilt_axis = nalgebra::Unit::new_normalize(g_e.cross(&Vector3::x()));
    let g_est = UnitQuaternion::from_axis_angle(&tilt_axis, 0.5_f64.to_radians()) * g_e;
    let cam = true_body_from_camera()
        * Isometry3::from_parts(
            Translation3::new(0.003, 0.0, -0.004),
            UnitQuaternion::from_euler_angles(0.0, 0.2_f64.to_radians(), 0.0),
        );
    common::state(
        stamp_ns,
        &est,
        &g_est,
        vec![CameraExtrinsics {
            camera: 0,
            body_from_camera: Pose::from_nalgebra(&cam),
        }],
        Covariance {
            dim: DIM as u32,
            data: cov,
        },
    )
}

fn config() -> RunningConfig {
    RunningConfig {
        reference_body_from_camera: vec![true_body_from_camera()],
        ..RunningConfig::default()
    }
}

#[test]
fn interleaved_streams_at_different_rates_give_consistent_nees_and_errors() {
    // Ground truth at 200 Hz, states at 100 Hz but 2.5 ms off the ground
    // truth's grid (interpolated), arriving in bursts ahead of and behind
    // the ground truth.
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut m = RunningMetrics::new(config());
    let n_states = 3000;
    let state_stamp = |k: i64| {
        if k == 0 {
            0
        } else {
            k * 10_000_000 + 2_500_000
        }
    };
    let mut next_gt = 0_i64;
    for chunk in 0..n_states / 25 {
        for k in chunk * 25..(chunk + 1) * 25 {
            m.push_state(&state(state_stamp(k), &mut rng));
        }
        // This chunk's ground truth, newest first.
        let end = state_stamp((chunk + 1) * 25 - 1) / 5_000_000 + 1;
        for g in (next_gt..=end).rev() {
            m.push_ground_truth(&ground_truth(g * 5_000_000));
        }
        next_gt = end + 1;
    }
    let c = m.counters();
    assert_eq!(c.pairs, n_states as u64);
    assert_eq!((c.unpaired_states, c.invalid), (0, 0));
    // Only the exact first state has no covariance.
    assert_eq!((c.nees_pos_skipped, c.nees_rot_skipped), (1, 1));
    assert_eq!(m.pending_states(), 0);

    let out = m.metrics();
    assert_eq!(out.pairs, n_states as u64);
    assert_eq!(out.stamp_ns, state_stamp(n_states - 1));
    // χ²(3): the mean of 3000 has σ ≈ 0.045.
    let (nees_pos, nees_rot) = (out.nees_pos.unwrap(), out.nees_rot.unwrap());
    assert!((nees_pos - 3.0).abs() < 0.2, "NEES position {nees_pos}");
    assert!((nees_rot - 3.0).abs() < 0.2, "NEES rotation {nees_rot}");
    // The world relation from the first pair is the true one.
    let w = m.world_from_estimator_world().unwrap();
    assert!((w.translation.vector - world_from_body(0.0).translation.vector).norm() < 1e-12);
    assert_relative_eq!(out.calib_rot_err_deg.unwrap(), 0.2, max_relative = 1e-9);
    assert_relative_eq!(out.calib_trans_err_m.unwrap(), 0.005, max_relative = 1e-9);
    assert_relative_eq!(out.gravity_dir_err_deg.unwrap(), 0.5, max_relative = 1e-9);
    // Position σ is about 3.9 cm in all; the ATE cannot be far from it.
    let ate_m = out.ate_rmse_m.unwrap();
    assert!(ate_m > 0.02 && ate_m < 0.05, "ATE {ate_m}");
    assert!(m.unaligned_rmse_m().unwrap() >= ate_m);
}

#[test]
fn running_ate_equals_the_batch_ate() {
    // States exactly on the ground truth's stamps, so the batch and the
    // running figure compare the same pairs.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let mut m = RunningMetrics::new(RunningConfig {
        rotation_sample_ns: 0,
        ..config()
    });
    let (mut reference, mut estimate) = (Vec::new(), Vec::new());
    for k in 0..2000_i64 {
        let s = state(k * 20_000_000, &mut rng);
        let g = ground_truth(s.stamp_ns);
        // Alternate which stream is first.
        if k % 2 == 0 {
            m.push_ground_truth(&g);
            m.push_state(&s);
        } else {
            m.push_state(&s);
            m.push_ground_truth(&g);
        }
        let stamped = |p: &Pose| StampedPose {
            stamp_ns: s.stamp_ns,
            world_from_body: p.to_nalgebra().unwrap(),
        };
        reference.push(stamped(&g.world_from_body));
        estimate.push(stamped(&s.world_from_body));
    }
    let batch = ate(&reference, &estimate, Alignment::Se3).unwrap();
    let out = m.metrics();
    assert_relative_eq!(
        out.ate_rmse_m.unwrap(),
        batch.translation_m.rmse,
        max_relative = 1e-9
    );
    assert_relative_eq!(
        out.ate_rot_deg.unwrap(),
        batch.rotation_deg.rmse,
        max_relative = 1e-9
    );
}

#[test]
fn states_without_ground_truth_around_them_are_counted_not_paired() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut m = RunningMetrics::new(RunningConfig {
        max_pending_states: 3,
        ..config()
    });
    assert_eq!(m.metrics().ate_rmse_m, None);
    m.push_ground_truth(&ground_truth(1_000_000_000));
    m.push_ground_truth(&ground_truth(2_000_000_000));
    // Before the ground truth starts: given up at once, since the ground
    // truth is already more than the latency bound (0.5 s) past it.
    m.push_state(&state(500_000_000, &mut rng));
    assert_eq!(m.counters().unpaired_states, 1);
    // Inside a 1 s gap, only 0.5 s behind: it waits (and is pushed out of
    // the queue below).
    m.push_state(&state(1_500_000_000, &mut rng));
    assert_eq!((m.pending_states(), m.counters().unpaired_states), (1, 1));
    // Ahead of the ground truth: waits, and the queue is bounded.
    for k in 1..=5 {
        m.push_state(&state(2_000_000_000 + k * 1_000_000, &mut rng));
    }
    assert_eq!((m.pending_states(), m.counters().unpaired_states), (3, 4));
    // A corrupt pose is refused.
    let mut bad = state(2_100_000_000, &mut rng);
    bad.world_from_body.translation[0] = f64::NAN;
    m.push_state(&bad);
    assert_eq!(m.counters().invalid, 1);
    // Ground truth catches up: the three waiting states pair.
    m.push_ground_truth(&ground_truth(2_010_000_000));
    assert_eq!((m.pending_states(), m.counters().pairs), (0, 3));
    let out = m.metrics();
    assert!(out.ate_rmse_m.is_some() && out.position_error_m.is_some());
}

/// A checkpoint taken half way and resumed (through its JSON, as the
/// service keeps it) gives the metrics of a run that was never stopped:
/// the same relation of the worlds, the same sums. Only the orientation
/// RMSE, over the pairs stored since the resume, may differ.
#[test]
fn a_resumed_checkpoint_goes_on_as_if_never_stopped() {
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let states: Vec<StateEstimate> = (0..400).map(|k| state(k * 10_000_000, &mut rng)).collect();
    let feed = |m: &mut RunningMetrics, from: usize, to: usize| {
        for (k, s) in states.iter().enumerate().take(to).skip(from) {
            m.push_ground_truth(&ground_truth(s.stamp_ns));
            if k + 1 < states.len() {
                m.push_ground_truth(&ground_truth(s.stamp_ns + 5_000_000));
            }
            m.push_state(s);
        }
    };
    let mut whole = RunningMetrics::new(config());
    feed(&mut whole, 0, 400);

    let mut killed = RunningMetrics::new(config());
    assert!(
        killed.checkpoint().is_none(),
        "a checkpoint before any pair"
    );
    feed(&mut killed, 0, 200);
    let c = killed.checkpoint().unwrap();
    assert!(c.is_plausible());
    assert_eq!(c.pairs(), 200);
    let json = serde_json::to_string(&c).unwrap();
    let read: isfm_validator::Checkpoint = serde_json::from_str(&json).unwrap();
    let mut resumed = RunningMetrics::resume(config(), &read);
    feed(&mut resumed, 200, 400);

    let (a, b) = (whole.metrics(), resumed.metrics());
    assert_eq!(a.pairs, b.pairs);
    assert_eq!(a.stamp_ns, b.stamp_ns);
    let close = |x: Option<f64>, y: Option<f64>| {
        let (x, y) = (x.unwrap(), y.unwrap());
        assert!((x - y).abs() <= 1e-9 * x.abs().max(1.0), "{x} vs {y}");
    };
    close(a.ate_rmse_m, b.ate_rmse_m);
    close(a.position_error_m, b.position_error_m);
    close(a.nees_pos, b.nees_pos);
    close(a.nees_rot, b.nees_rot);
    close(a.gravity_dir_err_deg, b.gravity_dir_err_deg);
    close(a.calib_rot_err_deg, b.calib_rot_err_deg);
    assert!(b.ate_rot_deg.is_some_and(f64::is_finite));
    assert_eq!(whole.counters(), resumed.counters());

    // A file whose figures no run gives is refused.
    let mut bad: serde_json::Value = serde_json::from_str(&json).unwrap();
    bad["unaligned_sse"] = serde_json::json!(-1.0);
    let bad: isfm_validator::Checkpoint = serde_json::from_value(bad).unwrap();
    assert!(!bad.is_plausible());
}
