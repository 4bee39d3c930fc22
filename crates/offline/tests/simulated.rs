//! The filter against simulated truth, through the same harness as
//! `isfm run` and `isfm montecarlo`: behaviours that must hold on every
//! build. The figures (Monte Carlo over seeds) come from `isfm
//! montecarlo`; these tolerances are loose enough for one seed and tight
//! enough to catch a regression.

mod common;

use common::*;
use isfm_dataset::CalibPrior;
use isfm_filter::FilterConfig;
use isfm_proto::StatusFlags;
use isfm_sim::{Scenario, SimConfig};

#[test]
fn circle_vision_inertial_beats_inertial_only_tenfold() {
    let s = sim(Scenario::Circle, 30.0, 1);
    let mut opts = known(&s, FilterConfig::default());
    let vi = go("vision-inertial", &s, &opts);
    opts.no_vision = true;
    let io = go("inertial-only", &s, &opts);
    let vi_end = fig(vi.summary.final_position_error_m, "final error");
    let io_end = fig(io.summary.final_position_error_m, "final error");
    assert!(vi_end < 0.5, "{vi_end}");
    assert!(vi_end * 10.0 < io_end, "{vi_end} against {io_end}");
}

#[test]
fn generic_with_known_calibration_stays_within_centimetres() {
    let s = sim(Scenario::Generic, 20.0, 2);
    let o = go("generic", &s, &known(&s, FilterConfig::default()));
    let ate = fig(o.summary.ate_rmse_m, "ATE");
    assert!(ate < 0.1, "{ate}");
    assert!(o.stats.reference_handovers > 0);
    // Tracks with parallax wait for a clone instead of entering at the
    // depth prior.
    assert!(o.stats.candidates_deferred > 0);
    assert_eq!(o.stats.singular_updates, 0);
}

#[test]
fn without_pose_clones_points_still_enter_and_hold_the_estimate() {
    // `clones.window: 0` turns the clones off: tracks with parallax must
    // then enter at the depth prior instead of waiting for a clone.
    let s = sim(Scenario::Generic, 20.0, 2);
    let mut cfg = FilterConfig::default();
    cfg.clones.window = 0;
    let o = go("no clones", &s, &known(&s, cfg));
    assert!(o.stats.points_added > 200, "{:?}", o.stats);
    assert_eq!(
        o.stats.candidates_deferred, 0,
        "waiting for clones that never come"
    );
    let ate = fig(o.summary.ate_rmse_m, "ATE");
    assert!(ate < 0.1, "{ate}");
}

#[test]
fn autocalibration_reduces_a_perturbed_mounting() {
    let s = sim(Scenario::Generic, 30.0, 3);
    let mut opts = known(&s, FilterConfig::default());
    opts.calib_prior = CalibPrior::Perturbed { deg: 5.0, m: 0.1 };
    opts.gravity = isfm_offline::run::GravityStart::Accel;
    let o = go("autocalibration", &s, &opts);
    let rot = fig(o.summary.calib_rot_err_deg, "calibration error");
    let trans = fig(o.summary.calib_trans_err_m, "calibration error");
    let grav = fig(o.summary.gravity_dir_err_deg, "gravity error");
    assert!(rot < 1.0, "{rot}");
    assert!(trans < 0.05, "{trans}");
    assert!(grav < 0.5, "{grav}");
}

#[test]
fn outlier_tracks_do_not_pull_the_estimate() {
    let mut sc = SimConfig::new(Scenario::Generic, 20.0, 4);
    let clean = simulated(&sc);
    sc.outlier_fraction = 0.2;
    let dirty = simulated(&sc);
    let opts = known(&clean, FilterConfig::default());
    let a = go("clean", &clean, &opts);
    let b = go("20 % outliers", &dirty, &opts);
    assert!(b.stats.features_rejected > a.stats.features_rejected);
    // A third of the outliers jump to a neighbouring point; their tracks
    // are started over. A clean run's tracks rarely seem to.
    let (ra, rb) = (a.stats.tracks_restarted, b.stats.tracks_restarted);
    assert!(
        rb > 20 && rb > 4 * ra,
        "tracks restarted: clean {ra}, with outliers {rb}"
    );
    let (ea, eb) = (
        fig(a.summary.ate_rmse_m, "ATE"),
        fig(b.summary.ate_rmse_m, "ATE"),
    );
    assert!(eb < 2.0 * ea + 0.02, "{eb} against {ea} clean");
}

#[test]
fn a_vision_dropout_is_survived_and_flagged() {
    let mut sc = SimConfig::new(Scenario::Generic, 20.0, 5);
    sc.dropouts = vec![(8.0, 2.0)];
    let s = simulated(&sc);
    let o = go("dropout", &s, &known(&s, FilterConfig::default()));
    let lost_seen = flags_over_time(&o)
        .iter()
        .any(|(t, f)| (9.0..10.0).contains(t) && f.contains(StatusFlags::VISION_LOST));
    assert!(lost_seen, "VISION_LOST not raised during the dropout");
    assert!(!o.last.flags.contains(StatusFlags::VISION_LOST));
    let end = fig(o.summary.final_position_error_m, "final error");
    assert!(end < 0.3, "{end}");
}

/// The circle's readings are constant (a turn at a constant rate and
/// speed), which the IMU's stillness test alone cannot tell from rest:
/// through a dropout it used to stop the body with zero-velocity updates,
/// and the frames after it were taken for updates refused and the visual
/// part started over, tens of metres off. The state's velocity vetoes the
/// one, the wait for the other starts when tracks come back.
#[test]
fn a_vision_dropout_on_the_circle_does_not_stop_the_body() {
    let mut sc = SimConfig::new(Scenario::Circle, 20.0, 5);
    sc.dropouts = vec![(8.0, 3.0)];
    let s = simulated(&sc);
    let o = go("circle dropout", &s, &known(&s, FilterConfig::default()));
    assert_eq!(o.stats.visual_restarts, 0, "{:?}", o.stats);
    let slowest = o
        .states
        .iter()
        .filter(|e| {
            let t = (e.stamp_ns - o.states[0].stamp_ns) as f64 * 1e-9;
            (8.5..11.0).contains(&t)
        })
        .map(|e| nalgebra::Vector3::from(e.velocity_world_m_s).norm())
        .fold(f64::INFINITY, f64::min);
    assert!(
        slowest > 1.0,
        "the body stopped in the dropout ({slowest} m/s)"
    );
    let end = fig(o.summary.final_position_error_m, "final error");
    assert!(end < 1.0, "{end}");
}

/// Constant velocity: the accelerometer sees nothing of the motion, so the
/// metric scale is not observable; the filter must say so rather than
/// trust its σ. A run with acceleration must not say so.
#[test]
fn constant_velocity_flags_the_scale_unobserved() {
    for (scenario, flagged) in [(Scenario::Cruise, true), (Scenario::Generic, false)] {
        let s = sim(scenario.clone(), 20.0, 6);
        let o = go(
            &format!("{scenario:?}"),
            &s,
            &known(&s, FilterConfig::default()),
        );
        let seen_after_5s = flags_over_time(&o)
            .iter()
            .any(|(t, f)| *t > 5.0 && f.contains(StatusFlags::SCALE_UNOBSERVED));
        let end = o.last.flags.contains(StatusFlags::SCALE_UNOBSERVED);
        assert_eq!(end, flagged, "{scenario:?}: {:?}", o.last.flags.names());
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
        let o = go(
            &format!("{scenario:?}"),
            &s,
            &known(&s, FilterConfig::default()),
        );
        let n = o.stats.zero_velocity_updates;
        assert!(
            (lo..=hi).contains(&n),
            "{scenario:?}: {n} zero-velocity updates"
        );
    }
}

/// At rest nothing shows a point's depth or a track's baseline: learnt
/// from the noise of the pose estimate instead, they made the filter sure
/// of a position it did not have (before the depths waited for a baseline
/// and the window for parallax, this seed was well above the bound).
#[test]
fn standing_still_vision_does_not_make_the_position_over_confident() {
    let s = sim(Scenario::Still, 10.0, 7);
    let mut opts = known(&s, FilterConfig::default());
    // Gravity from the accelerometer, as a user's run starts: the tilt's
    // uncertainty is part of what the camera must not read away.
    opts.gravity = isfm_offline::run::GravityStart::Accel;
    let o = go("still", &s, &opts);
    let nees = fig(o.summary.nees_pos, "NEES");
    assert!(nees < 2.5, "position NEES {nees}");
    let end = fig(o.summary.final_position_error_m, "final error");
    assert!(end < 0.01, "{end}");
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
/// nothing else observes the attitude; with a fixed jerk density at the
/// floor, the rotation NEES over these 10 s was in the thousands.
#[test]
fn the_accelerometer_on_recorded_motion_does_not_turn_the_attitude() {
    let Some(path) = recorded_trajectory("tum_corridor1_512_16_okvis.txt") else {
        return;
    };
    let s = sim(Scenario::Trajectory(path), 10.0, 6);
    let mut opts = known(&s, FilterConfig::default());
    opts.gravity = isfm_offline::run::GravityStart::Accel;
    opts.no_vision = true;
    let io = go("inertial-only", &s, &opts);
    let nees = fig(io.summary.nees_rot, "NEES");
    assert!(nees < 30.0, "{nees}");
    opts.no_vision = false;
    let vi = go("vision-inertial", &s, &opts);
    let (pos, rot) = (
        fig(vi.summary.nees_pos, "NEES"),
        fig(vi.summary.nees_rot, "NEES"),
    );
    // On this seed the window update makes the attitude over-confident
    // (docs/experiments.md, "The attitude bound of the recorded-motion
    // test"): the bound catches a regression beyond that, it does not
    // claim consistency.
    assert!(rot < 12.0, "{rot}");
    assert!(pos < 10.0, "{pos}");
}

#[test]
fn a_matched_stereo_pair_is_one_point_in_the_window_update() {
    // The second camera sees what the first tracks, under its ids, as a
    // stereo tracker gives: with `window.stereo` its views join the first
    // camera's tracks.
    let mut c = SimConfig::new(Scenario::Generic, 20.0, 2).with_stereo();
    c.matched_cameras = true;
    let s = simulated(&c);
    let mut cfg = FilterConfig::default();
    cfg.window.stereo = true;
    let stereo = go("stereo", &s, &known(&s, cfg));
    let mut first = known(&s, FilterConfig::default());
    first.cams = vec![0];
    let mono = go("first camera", &s, &first);
    // The views between clones are not used; those at a clone join.
    assert!(stereo.stats.stereo_views > 5000, "{:?}", stereo.stats);
    assert!(stereo.stats.window_tracks_used > mono.stats.window_tracks_used / 2);
    // Points the motion gave no depth yet take it from the second camera.
    assert!(stereo.stats.stereo_points > 0, "{:?}", stereo.stats);
    assert!(stereo.stats.stereo_points <= stereo.stats.points_added);
    assert_eq!(stereo.stats.singular_updates, 0);
    let (ate_s, ate_m) = (
        fig(stereo.summary.ate_rmse_m, "ATE"),
        fig(mono.summary.ate_rmse_m, "ATE"),
    );
    assert!(ate_s < 0.1, "{ate_s}");
    assert!(
        ate_s < 1.5 * ate_m,
        "stereo {ate_s} against one camera {ate_m}"
    );
}

#[test]
fn an_imu_gap_restarts_the_motion_and_does_not_diverge() {
    // Three seconds of neither IMU nor frames, as a lost link leaves.
    let mut s = sim(Scenario::Generic, 30.0, 7);
    let t0 = s.imu[0].stamp_ns;
    let in_gap = |t: i64| (12_000_000_000..15_000_000_000).contains(&(t - t0));
    s.imu.retain(|m| !in_gap(m.stamp_ns));
    s.frames.retain(|f| !in_gap(f.stamp_ns));
    let opts = known(&s, FilterConfig::default());
    let o = go("gap", &s, &opts);
    assert_eq!(o.stats.motion_restarts, 1, "{:?}", o.stats);
    assert!((o.stats.longest_input_gap_s - 3.0).abs() < 0.01);
    // The pose carried across the gap is a guess of metres; it must not
    // grow from there.
    let end = fig(o.summary.final_position_error_m, "final error");
    assert!(end < 5.0, "{end}");
    let flagged: Vec<f64> = flags_over_time(&o)
        .into_iter()
        .filter(|(_, f)| f.contains(StatusFlags::MOTION_RESTARTED))
        .map(|(t, _)| t)
        .collect();
    // No state while the tilt's window after the gap fills (moving: 3 s),
    // then flagged until vision has brought the velocity back.
    let states_in = |a: f64, b: f64| {
        flags_over_time(&o)
            .iter()
            .filter(|(t, _)| (a..b).contains(t))
            .count()
    };
    assert_eq!(states_in(12.0, 17.99), 0);
    assert!(!flagged.is_empty());
    assert!(
        flagged.iter().all(|t| (17.99..20.0).contains(t)),
        "{flagged:?}"
    );

    // Propagated across in one step, the same gap is the divergence of
    // issue 26 (hundreds of metres).
    let mut across = opts.clone();
    across.filter.health.input_gap_restart_s = 0.0;
    let a = go("propagated across", &s, &across);
    assert_eq!(a.stats.motion_restarts, 0);
    let a_end = fig(a.summary.final_position_error_m, "final error");
    assert!(a_end > 10.0 * end, "{a_end} against {end}");
}

/// issue 26: readings that lie about the motion for a second (forged on
/// the bus: 0.3 rad/s and 2 m/s² off, plausible each) are not believed
/// once the images contradict them: the states say `IMU_CONTRADICTED`
/// while they do, and the map pulls the pose back. Believed, the same
/// readings diverge the filter for good; the untouched run never says it.
#[test]
fn an_imu_the_images_contradict_is_flagged_and_not_believed() {
    let mut s = sim(Scenario::Generic, 20.0, 1);
    let t0 = s.imu[0].stamp_ns;
    let opts = known(&s, FilterConfig::default());
    let clean = go("untouched", &s, &opts);
    assert_eq!(clean.stats.imu_contradictions, 0, "{:?}", clean.stats);
    let lying = |t: i64| (10_000_000_000..11_000_000_000).contains(&(t - t0));
    for m in s.imu.iter_mut().filter(|m| lying(m.stamp_ns)) {
        m.gyro_rad_s[2] += 0.3;
        m.accel_m_s2[0] += 2.0;
    }
    let o = go("lied to", &s, &opts);
    assert!(o.stats.imu_contradictions >= 1, "{:?}", o.stats);
    let flagged: Vec<f64> = flags_over_time(&o)
        .into_iter()
        .filter(|(_, f)| f.contains(StatusFlags::IMU_CONTRADICTED))
        .map(|(t, _)| t)
        .collect();
    assert!(!flagged.is_empty());
    assert!(
        flagged.iter().all(|t| (10.0..12.0).contains(t)),
        "{flagged:?}"
    );
    let end = fig(o.summary.final_position_error_m, "final error");
    assert!(end < 0.1, "{end}");

    let mut believing = opts.clone();
    believing.filter.health.imu_contradicted_share = 1.0;
    let b = go("believed", &s, &believing);
    assert_eq!(b.stats.imu_contradictions, 0);
    let b_end = fig(b.summary.final_position_error_m, "final error");
    assert!(b_end > 1.0 && b_end > 10.0 * end, "{b_end} against {end}");
}

/// The gyro's x bias the run ends with.
fn final_gyro_bias_x(r: &isfm_offline::run::RunResult) -> f64 {
    r.states.last().expect("states").gyro_bias_rad_s[0]
}

/// issue 26: a gyro bias that jumps by 0.02 rad/s and stays is learnt
/// again in seconds: the images' corrections of the bias keep one sign
/// (`crate::drift` in the filter), its covariance is widened by what it
/// moved, and the run ends where the untouched one does. Without the
/// test, the bias creeps at its random walk's pace and the pose with it.
#[test]
fn a_gyro_bias_that_jumps_is_learnt_again() {
    let mut s = sim(Scenario::Generic, 20.0, 1);
    let t0 = s.imu[0].stamp_ns;
    let opts = known(&s, FilterConfig::default());
    let clean = go("untouched", &s, &opts);
    assert_eq!(clean.stats.bias_drifts, 0, "{:?}", clean.stats);
    for m in s
        .imu
        .iter_mut()
        .filter(|m| m.stamp_ns - t0 >= 8_000_000_000)
    {
        m.gyro_rad_s[0] += 0.02;
    }
    let o = go("bias jumped", &s, &opts);
    assert!(o.stats.bias_drifts >= 1, "{:?}", o.stats);
    let learnt = final_gyro_bias_x(&o) - final_gyro_bias_x(&clean);
    assert!((learnt - 0.02).abs() < 0.002, "{learnt}");
    let end = fig(o.summary.final_position_error_m, "final error");
    assert!(end < 0.1, "{end}");

    let mut slow = opts.clone();
    slow.filter.adapt.bias_drift_window_s = 0.0;
    let b = go("at the random walk's pace", &s, &slow);
    assert_eq!(b.stats.bias_drifts, 0);
    let b_learnt = final_gyro_bias_x(&b) - final_gyro_bias_x(&clean);
    assert!(b_learnt < 0.5 * 0.02, "{b_learnt}");
    let b_end = fig(b.summary.final_position_error_m, "final error");
    assert!(b_end > 3.0 * end, "{b_end} against {end}");
}

/// issue 26: biases that jump by more than a frame's worth of the map's
/// patience (0.1 rad/s on the gyro, 1 m/s² on the accelerometer)
/// contradict the images at once: the contradicted frame widens the
/// biases with the pose, so that the update puts the error in the bias
/// and not in a velocity that explains the same flow.
#[test]
fn a_large_bias_jump_contradicts_the_images_and_is_learnt() {
    let clean = sim(Scenario::Generic, 20.0, 1);
    let t0 = clean.imu[0].stamp_ns;
    let opts = known(&clean, FilterConfig::default());
    for (what, gyro, accel) in [("gyro", 0.1, 0.0), ("accelerometer", 0.0, 1.0)] {
        let mut s = clean.clone();
        for m in s
            .imu
            .iter_mut()
            .filter(|m| m.stamp_ns - t0 >= 8_000_000_000)
        {
            m.gyro_rad_s[0] += gyro;
            m.accel_m_s2[1] += accel;
        }
        let o = go(what, &s, &opts);
        assert!(o.stats.imu_contradictions >= 1, "{what}: {:?}", o.stats);
        let end = fig(o.summary.final_position_error_m, "final error");
        assert!(end < 0.1, "{what}: {end}");
    }
}

/// issue 26: a stream frozen at a reading taken in motion (a driver
/// repeating its last sample for 2 s) is refused as a gap: vision carries
/// the state across it. Believed, the same readings are a turn and an
/// acceleration that do not end, which the images undo only in part.
#[test]
fn a_frozen_imu_stream_is_refused_and_counted() {
    let mut s = sim(Scenario::Generic, 20.0, 1);
    let t0 = s.imu[0].stamp_ns;
    let frozen = |t: i64| (10_000_000_000..12_000_000_000).contains(&(t - t0));
    let held = *s
        .imu
        .iter()
        .find(|m| frozen(m.stamp_ns))
        .expect("a sample at 10 s");
    let mut n = 0;
    for m in s.imu.iter_mut().filter(|m| frozen(m.stamp_ns)) {
        m.gyro_rad_s = held.gyro_rad_s;
        m.accel_m_s2 = held.accel_m_s2;
        n += 1;
    }
    let opts = known(&s, FilterConfig::default());
    let o = go("frozen", &s, &opts);
    let limit = u64::from(opts.filter.health.frozen_imu_repeats);
    assert_eq!(o.stats.frozen_inputs, n - 1 - limit, "{:?}", o.stats);
    let ate = fig(o.summary.ate_rmse_m, "ATE");
    assert!(ate < 0.02, "{ate}");

    let mut believing = opts.clone();
    believing.filter.health.frozen_imu_repeats = 0;
    let b = go("frozen, believed", &s, &believing);
    assert_eq!(b.stats.frozen_inputs, 0);
    let b_ate = fig(b.summary.ate_rmse_m, "ATE");
    assert!(b_ate > 10.0 * ate, "{b_ate} against {ate}");
}

/// From an identity prior the hand-eye start-up finds the rotation; held
/// to a bound no estimate can meet, it refuses each, says how close the
/// best came, and the filter starts from the prior.
#[test]
fn a_hand_eye_estimate_that_fits_worse_than_the_bound_is_refused_and_counted() {
    let s = sim(Scenario::Generic, 30.0, 8);
    let mut opts = known(&s, FilterConfig::default());
    opts.calib_prior = CalibPrior::Identity;
    opts.gravity = isfm_offline::run::GravityStart::Accel;
    let found = isfm_offline::run::prepare(&s, &opts).expect("prepared");
    assert_eq!(found.handeye_refused, (0, None));
    assert!(
        found.handeye_err_deg.is_some_and(|e| e < 2.0),
        "{:?}",
        found.handeye_err_deg
    );

    opts.startup.max_residual_rad = 1e-9;
    opts.startup.give_up_s = 25.0;
    let refused = isfm_offline::run::prepare(&s, &opts).expect("prepared");
    let (n, best) = refused.handeye_refused;
    assert!(n >= 2, "{n} refused");
    assert!(
        best.is_some_and(|b| b > 0.0 && b < 5.0),
        "best refused residual {best:?}°"
    );
    assert_eq!(refused.handeye_err_deg, None);
}
