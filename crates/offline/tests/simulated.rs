//! The filter against simulated truth: behaviours that must hold on every
//! build. The figures (Monte Carlo over seeds) come from `isfm montecarlo`;
//! these tolerances are loose enough for one seed and tight enough to catch
//! a regression.

mod common;

use common::*;
use isfm_filter::FilterConfig;
use isfm_sim::{simulate, Scenario, SimConfig};

#[test]
fn circle_vision_inertial_beats_inertial_only_tenfold() {
    let s = sim(Scenario::Circle, 30.0, 1);
    let mut cfg = FilterConfig::default();
    known_gravity(&s, &mut cfg);
    let vi = run(&s, cfg.clone(), priors_from_truth(&s), true);
    print("vision-inertial", &vi);
    let io = run(&s, cfg, priors_from_truth(&s), false);
    print("inertial-only", &io);
    assert!(
        vi.final_position_error_m < 0.5,
        "{}",
        vi.final_position_error_m
    );
    assert!(vi.final_position_error_m * 10.0 < io.final_position_error_m);
}

#[test]
fn generic_with_known_calibration_stays_within_centimetres() {
    let s = sim(Scenario::Generic, 20.0, 2);
    let mut cfg = FilterConfig::default();
    known_gravity(&s, &mut cfg);
    let o = run(&s, cfg, priors_from_truth(&s), true);
    print("generic", &o);
    assert!(o.rms_position_error_m < 0.1, "{}", o.rms_position_error_m);
    assert!(o.filter.stats().reference_handovers > 0);
    // Tracks with parallax wait for a clone instead of entering at the
    // depth prior.
    assert!(o.filter.stats().candidates_deferred > 0);
    assert_eq!(o.filter.stats().singular_updates, 0);
}

#[test]
fn without_pose_clones_points_still_enter_and_hold_the_estimate() {
    // `clone_window: 0` turns the clones off: tracks with parallax must
    // then enter at the depth prior instead of waiting for a clone.
    let s = sim(Scenario::Generic, 20.0, 2);
    let mut cfg = FilterConfig {
        clone_window: 0,
        ..FilterConfig::default()
    };
    known_gravity(&s, &mut cfg);
    let o = run(&s, cfg, priors_from_truth(&s), true);
    print("no clones", &o);
    let stats = o.filter.stats();
    assert!(stats.points_added > 200, "{stats:?}");
    assert_eq!(
        stats.candidates_deferred, 0,
        "waiting for clones that never come"
    );
    assert!(o.rms_position_error_m < 0.1, "{}", o.rms_position_error_m);
}

#[test]
fn autocalibration_reduces_a_perturbed_mounting() {
    let s = sim(Scenario::Generic, 30.0, 3);
    let cfg = FilterConfig::default();
    let priors = perturbed_priors(&s, 5.0, 0.1);
    let o = run(&s, cfg, priors, true);
    print("autocalibration", &o);
    assert!(o.calib_rot_err_deg < 1.0, "{}", o.calib_rot_err_deg);
    assert!(o.calib_trans_err_m < 0.05, "{}", o.calib_trans_err_m);
    assert!(o.gravity_dir_err_deg < 0.5, "{}", o.gravity_dir_err_deg);
}

#[test]
fn outlier_tracks_do_not_pull_the_estimate() {
    let mut sc = SimConfig::new(Scenario::Generic, 20.0, 4);
    let clean = simulate(&sc).expect("simulation");
    sc.outlier_fraction = 0.2;
    let dirty = simulate(&sc).expect("simulation");
    let mut cfg = FilterConfig::default();
    known_gravity(&clean, &mut cfg);
    let a = run(&clean, cfg.clone(), priors_from_truth(&clean), true);
    let b = run(&dirty, cfg, priors_from_truth(&dirty), true);
    print("clean", &a);
    print("20 % outliers", &b);
    assert!(b.filter.stats().features_rejected > a.filter.stats().features_rejected);
    // A third of the outliers jump to a neighbouring point; their tracks
    // are started over. A clean run's tracks rarely seem to.
    let (ra, rb) = (
        a.filter.stats().tracks_restarted,
        b.filter.stats().tracks_restarted,
    );
    assert!(
        rb > 20 && rb > 4 * ra,
        "tracks restarted: clean {ra}, with outliers {rb}"
    );
    assert!(b.rms_position_error_m < 2.0 * a.rms_position_error_m + 0.02);
}

#[test]
fn a_vision_dropout_is_survived_and_flagged() {
    let mut sc = SimConfig::new(Scenario::Generic, 20.0, 5);
    sc.dropouts = vec![(8.0, 2.0)];
    let s = simulate(&sc).expect("simulation");
    let mut cfg = FilterConfig::default();
    known_gravity(&s, &mut cfg);
    let mut lost_seen = false;
    let o = run_observing(&s, cfg, priors_from_truth(&s), |t, flags| {
        if (9.0..10.0).contains(&t) && flags.contains(isfm_proto::StatusFlags::VISION_LOST) {
            lost_seen = true;
        }
    });
    print("dropout", &o);
    assert!(lost_seen, "VISION_LOST not raised during the dropout");
    assert!(!o
        .filter
        .flags()
        .contains(isfm_proto::StatusFlags::VISION_LOST));
    assert!(
        o.final_position_error_m < 0.3,
        "{}",
        o.final_position_error_m
    );
}

/// Constant velocity: the accelerometer sees nothing of the motion, so the
/// metric scale is not observable; the filter must say so rather than
/// trust its σ. A run with acceleration must not say so.
#[test]
fn constant_velocity_flags_the_scale_unobserved() {
    use isfm_proto::StatusFlags;
    for (scenario, flagged) in [(Scenario::Cruise, true), (Scenario::Generic, false)] {
        let s = sim(scenario.clone(), 20.0, 6);
        let mut cfg = FilterConfig::default();
        known_gravity(&s, &mut cfg);
        let mut seen_after_5s = false;
        let o = run_observing(&s, cfg, priors_from_truth(&s), |t, f| {
            if t > 5.0 && f.contains(StatusFlags::SCALE_UNOBSERVED) {
                seen_after_5s = true;
            }
        });
        print(&format!("{scenario:?}"), &o);
        let end = o.filter.flags().contains(StatusFlags::SCALE_UNOBSERVED);
        assert_eq!(end, flagged, "{scenario:?}: {:?}", o.filter.flags().names());
        assert_eq!(seen_after_5s, flagged, "{scenario:?}");
    }
}

/// Zero-velocity updates are made while the rig stands still, and only
/// then: from half a second into `generic`'s 1 s standstill until the
/// motion starts (smoothly, from rest), all through `still`, and never at
/// `cruise`'s constant velocity, which the IMU alone cannot tell from rest.
#[test]
fn zero_velocity_updates_only_while_standing_still() {
    for (scenario, lo, hi) in [
        (Scenario::Generic, 8, 13),
        (Scenario::Still, 70, 91),
        (Scenario::Cruise, 0, 0),
    ] {
        let s = sim(scenario.clone(), 5.0, 7);
        let mut cfg = FilterConfig::default();
        known_gravity(&s, &mut cfg);
        let o = run(&s, cfg, priors_from_truth(&s), true);
        print(&format!("{scenario:?}"), &o);
        let n = o.filter.stats().zero_velocity_updates;
        assert!(
            (lo..=hi).contains(&n),
            "{scenario:?}: {n} zero-velocity updates"
        );
    }
}

/// The shared recorded trajectories, or `None` (and a note) without them.
fn recorded_trajectory(name: &str) -> Option<std::path::PathBuf> {
    let data = std::env::var("ISFM_DATA").unwrap_or_else(|_| "../../../shared/data".into());
    let path = std::path::Path::new(&data).join("trajectories").join(name);
    if path.is_file() {
        Some(path)
    } else {
        eprintln!("SKIPPED: {} not found (set ISFM_DATA)", path.display());
        None
    }
}

/// Recorded hand-held motion jerks far harder than the analytic
/// scenarios, and the motion model must let the acceleration follow the
/// accelerometer (see `isfm_filter::roughness`): a model too stiff for
/// it explains the readings by turning the body instead. Without vision
/// nothing else observes the attitude, and a fixed jerk density of 40
/// m/s⁴/√Hz left it 8° off with a σ of 0.35° after 5 s (rotation NEES
/// about 3000 over these 10 s; 15 as measured now).
#[test]
fn the_accelerometer_on_recorded_motion_does_not_turn_the_attitude() {
    let Some(path) = recorded_trajectory("tum_corridor1_512_16_okvis.txt") else {
        return;
    };
    let s = sim(Scenario::Trajectory(path), 10.0, 6);
    let cfg = FilterConfig::default();
    let io = run(&s, cfg.clone(), priors_from_truth(&s), false);
    print("inertial-only", &io);
    assert!(io.mean_nees_rot < 30.0, "{}", io.mean_nees_rot);
    let vi = run(&s, cfg, priors_from_truth(&s), true);
    print("vision-inertial", &vi);
    assert!(vi.mean_nees_rot < 6.0, "{}", vi.mean_nees_rot);
    assert!(vi.mean_nees_pos < 10.0, "{}", vi.mean_nees_pos);
}
