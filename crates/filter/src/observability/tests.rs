use super::*;
use isfm_proto::camera::CameraIntrinsics;
use isfm_sim::{euroc_cam0_body_from_camera, motion::attitude_looking_along_x};

/// The table as `docs/experiments.md` prints it: the simulator's
/// EuRoC mounting, its rest attitude, IMU 100 Hz, camera 10 Hz.
fn rows() -> Vec<Row> {
    let mount = euroc_cam0_body_from_camera();
    let rest = attitude_looking_along_x(&mount.rotation);
    let focal = CameraIntrinsics::euroc_cam0().fx;
    let sensors = Sensors::from_config(&FilterConfig::default(), 100.0, 10.0, focal);
    table(mount, rest, sensors).expect("every point stays in front")
}

/// A class, its number of states and rank, its named null
/// directions with their count, and whether it agrees with the paper.
type Pinned = (
    MotionClass,
    usize,
    usize,
    &'static [(&'static str, usize)],
    bool,
);

#[test]
fn the_rank_of_each_motion_class_is_pinned() {
    use MotionClass::*;
    // (class, states, rank, named null directions with their count,
    // agrees with the paper)
    let expected: [Pinned; 8] = [
        (
            InertialOnly,
            30,
            19,
            &[
                ("world translation", 3),
                ("turn of the world about gravity", 1),
                (
                    "turn of the world about a horizontal axis, gravity with it",
                    2,
                ),
                ("velocity offset", 3),
                ("acceleration and gravity shifted together", 2),
            ],
            false,
        ),
        (
            InertialOnlyKnownGravity,
            27,
            18,
            &[
                ("world translation", 3),
                ("turn of the world about gravity", 1),
                ("velocity offset", 3),
                (
                    "tilt of the world, the acceleration taking up gravity's turn",
                    2,
                ),
            ],
            false,
        ),
        (
            GenericNoGauge,
            55,
            49,
            &[
                ("world translation", 3),
                ("turn of the world about gravity", 1),
                (
                    "turn of the world about a horizontal axis, gravity with it",
                    2,
                ),
            ],
            true,
        ),
        (Generic, 49, 49, &[], true),
        (
            Planar,
            49,
            48,
            &[("camera translation along the rotation axis", 1)],
            true,
        ),
        (
            Cruise,
            49,
            39,
            &[
                ("camera translation", 3),
                ("camera rotation", 1),
                ("camera rotation, the velocity turning with it", 2),
                ("scale", 1),
                ("time offset against position along the velocity", 1),
                ("gravity direction against accelerometer bias", 2),
            ],
            true,
        ),
        (Rotation, 49, 48, &[("scale", 1)], true),
        (
            Still,
            49,
            34,
            &[
                ("camera translation", 3),
                ("camera rotation", 3),
                ("point depth", 6),
                ("time offset", 1),
                ("gravity direction against accelerometer bias", 2),
            ],
            true,
        ),
    ];
    let rows = rows();
    for (row, (class, dim, rank, null, agrees)) in rows.iter().zip(expected) {
        let r = &row.report;
        let what = class.name();
        assert_eq!(row.class, class);
        assert_eq!((r.dim(), r.rank), (dim, rank), "{what}");
        let found: Vec<(&str, usize)> = r.null.iter().map(|n| (n.name, n.count)).collect();
        assert_eq!(found, null, "{what}");
        assert_eq!(r.unexplained, 0, "{what}: {:?}", r.unexplained_states);
        assert_eq!(row.agrees(), agrees, "{what}");
        // A clear cut: what is in the rank is far above the
        // threshold, what is out far below it.
        let top = r.singular_values[0];
        if r.rank > 0 {
            let inside = r.singular_values[r.rank - 1];
            assert!(inside > 1e4 * RANK_TOLERANCE * top, "{what}: {inside:e}");
        }
        if let Some(&outside) = r.singular_values.get(r.rank) {
            assert!(outside < 1e-3 * RANK_TOLERANCE * top, "{what}: {outside:e}");
        }
        assert!(r.min_depth_m > 1.0, "{what}: {}", r.min_depth_m);
    }
}

#[test]
fn the_candidates_of_the_gauge_are_null_without_it() {
    // Every measurement of the generic trajectory leaves a rigid
    // motion of the whole world alone, at rounding level: the
    // Jacobians and the transition carry the gauge exactly.
    let r = &rows()[2].report;
    assert_eq!(r.nullity(), 6);
    assert!(r.singular_values[r.rank] < 1e-14 * r.singular_values[0]);
}

#[test]
fn along_a_trajectory_the_model_does_not_follow_the_gauge_looks_observed() {
    // The simulator's generic motion (after its fade-in), sampled at
    // the IMU rate: not a solution of the constant-jerk model, so Φ
    // along it does not carry the turns of the world, and the rank
    // test finds information in them. Why the classes use the model's
    // own trajectories.
    use isfm_sim::{motion, Scenario, SimConfig};
    let cfg = SimConfig::new(Scenario::Generic, 10.0, 1);
    let m = motion(&cfg).expect("an analytic scenario");
    let mount = cfg.cameras[0].body_from_camera;
    let focal = cfg.cameras[0].intrinsics.fx;
    let sensors = Sensors::from_config(&FilterConfig::default(), 100.0, 10.0, focal);
    let rest = m.eval(3.0).rotation;
    let mut s = MotionClass::GenericNoGauge.setup(mount, rest, sensors);
    let h = 1e-5;
    let states = (0..=500)
        .map(|k| {
            let t = 3.0 + k as f64 * 0.01;
            let e = m.eval(t);
            let dw = (m.eval(t + h).angular_velocity_body - m.eval(t - h).angular_velocity_body)
                / (2.0 * h);
            MotionStates {
                r: e.rotation,
                p: e.position - m.eval(3.0).position,
                v: e.velocity,
                omega: e.angular_velocity_body,
                ang_acc: dw,
                acc: e.acceleration,
                jerk: e.jerk,
            }
        })
        .collect();
    s.trajectory = Trajectory::Sampled(states);
    let r = analyse(&s).expect("the points stay in front");
    eprintln!(
        "sampled generic, no gauge: {} states, rank {}, null: {}\n{}",
        r.dim(),
        r.rank,
        r.null_names(),
        r.singular_values
            .iter()
            .rev()
            .take(8)
            .map(|x| format!("{x:.1e}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    assert!(r.nullity() < 6, "{}", r.null_names());
    assert!(r.in_null.contains(&"world translation"));
    assert!(!r.in_null.contains(&"turn of the world about gravity"));
}

#[test]
fn a_camera_rate_that_does_not_divide_the_imu_rate_is_refused() {
    let mut s = MotionClass::Generic.setup(
        euroc_cam0_body_from_camera(),
        UnitQuaternion::identity(),
        Sensors::from_config(&FilterConfig::default(), 100.0, 30.0, 450.0),
    );
    assert_eq!(analyse(&s), Err(Error::Rates));
    s.sensors.camera_rate_hz = 10.0;
    s.points.truncate(2);
    assert_eq!(analyse(&s), Err(Error::TooFewPoints));
}
