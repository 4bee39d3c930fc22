//! `isfm ros2-bridge` as a process on loopback, checked by a reference that
//! knows nothing of isfm: the test publishes known states on the bus,
//! captures the raw payloads the bridge puts on `odom`, `tf`,
//! `tf_static` and `points` with its own Zenoh subscribers, and
//! `tests/scripts/check_ros2_odometry.py` decodes them with `rosbags`' CDR
//! deserialiser (ROS 2 Humble) and compares every position, quaternion,
//! covariance, point and frame with the messages sent, converted to ROS
//! conventions by numpy. Skips, saying so, without a Python that has
//! `rosbags` and numpy (`.ci/install-deps`).

mod common;

use isfm_bus::testing::free_endpoint;
use isfm_bus::{HealthCounters, TypedPublisher, TypedSubscriber, ZenohArgs};
use isfm_proto::{
    topics, CameraExtrinsics, Covariance, Health, MapPoint, MapPoints, Pose, Quat, StateEstimate,
    StatusFlags, VehicleId,
};
use nalgebra::{DMatrix, UnitQuaternion};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::Duration;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;

/// The longest any one wait may take.
const T: Duration = Duration::from_secs(30);

/// States sent; one more is a NaN and one more does not decode.
const STATES: usize = 40;

/// Point sets sent, at the stamps of every eighth state.
const POINT_SETS: usize = 5;

async fn within<F: std::future::Future>(what: &str, f: F) -> F::Output {
    match tokio::time::timeout(T, f).await {
        Ok(v) => v,
        Err(_) => panic!("timed out after {T:?} waiting for {what}"),
    }
}

/// The bridge process, killed if still running when dropped.
struct Bridge(Option<Child>);

impl Drop for Bridge {
    fn drop(&mut self) {
        if let Some(c) = &mut self.0 {
            if let Ok(None) = c.try_wait() {
                let _ = c.kill();
                let _ = c.wait();
            }
        }
    }
}

/// A symmetric positive definite `n × n` matrix, row-major, from a fixed
/// sequence: σ of a few cm and a few hundredths of a radian, with cross
/// terms everywhere, so that a block taken from the wrong rows shows.
fn covariance(n: usize, seed: u64) -> Covariance {
    let mut x = seed;
    let mut next = || {
        // A 64-bit LCG (Knuth's MMIX constants), enough for test numbers.
        x = x
            .wrapping_mul(6_364_136_223_846_793_005)
            .wrapping_add(1_442_695_040_888_963_407);
        ((x >> 11) as f64 / (1u64 << 53) as f64) - 0.5
    };
    let a = DMatrix::from_fn(n, n, |_, _| 0.04 * next());
    let spd = &a * a.transpose() + DMatrix::identity(n, n) * 1e-4;
    Covariance {
        dim: n as u32,
        data: (0..n * n).map(|i| spd[(i / n, i % n)]).collect(),
    }
}

/// State `i`: turning about every axis, moving, one camera whose mounting
/// drifts a little, a full covariance.
fn state(i: usize) -> StateEstimate {
    let t = i as f64 * 0.05;
    let q = UnitQuaternion::from_euler_angles(0.4 * t.sin(), -0.3 + 0.1 * t, 2.0 * t);
    let cam = UnitQuaternion::from_euler_angles(-1.57, 0.01 * t, -1.57);
    StateEstimate {
        // EuRoC-like stamps, 5 ms apart.
        stamp_ns: 1_403_715_273_262_142_976 + i as i64 * 5_000_000,
        world_from_body: Pose {
            translation: [2.0 * t.cos(), 2.0 * t.sin(), 0.3 * t],
            rotation: Quat::from_nalgebra(&q),
        },
        velocity_world_m_s: [-2.0 * t.sin(), 2.0 * t.cos(), 0.3],
        angular_velocity_body_rad_s: [0.05, -0.1, 2.0],
        acceleration_world_m_s2: [0.0; 3],
        gravity_world_m_s2: [0.1, -0.2, -9.8],
        gyro_bias_rad_s: [0.0; 3],
        accel_bias_m_s2: [0.0; 3],
        cameras: vec![CameraExtrinsics {
            camera: 0,
            body_from_camera: Pose {
                translation: [0.02, -0.06, 0.01 + 0.001 * t],
                rotation: Quat::from_nalgebra(&cam),
            },
        }],
        time_offset_s: 0.0,
        time_offset_sigma_s: 0.0,
        covariance: covariance(27, i as u64 + 1),
        num_points: 0,
        flags: StatusFlags::empty(),
    }
}

/// Point set `i`: `3 + i` points at the stamp of state `8·i`, track ids
/// past 2³² in the second, a point with a NaN in the third, an empty set
/// last.
fn point_set(i: usize) -> MapPoints {
    let n = if i + 1 == POINT_SETS { 0 } else { 3 + i };
    MapPoints {
        stamp_ns: state(8 * i).stamp_ns,
        points: (0..n)
            .map(|k| {
                let x = (i * 10 + k) as f64;
                MapPoint {
                    camera: (k % 2) as u8,
                    track_id: if i == 1 {
                        (1 << 32) + k as u64
                    } else {
                        100 * i as u64 + k as u64
                    },
                    position_world_m: if i == 2 && k == 1 {
                        [f64::NAN, 0.0, 1.0]
                    } else {
                        [0.1 * x, -2.5 + 0.01 * x, 3.0 + 1e-3 * x]
                    },
                    log_depth_sigma: 0.05 * (k + 1) as f64,
                }
            })
            .collect(),
    }
}

async fn raw_subscriber(
    session: &zenoh::Session,
    key: &str,
) -> Subscriber<FifoChannelHandler<Sample>> {
    session
        .declare_subscriber(key.to_owned())
        .await
        .unwrap_or_else(|e| panic!("subscribing to {key}: {e}"))
}

/// Receives `n` payloads from `sub` and writes them as `{dir}/{kind}-NNN.cdr`.
async fn capture(sub: &Subscriber<FifoChannelHandler<Sample>>, n: usize, dir: &Path, kind: &str) {
    within(&format!("{n} {kind} messages"), async {
        for i in 0..n {
            let s = sub.recv_async().await.expect("session open");
            let file = dir.join(format!("{kind}-{i:03}.cdr"));
            std::fs::write(&file, s.payload().to_bytes()).expect("write a payload");
        }
    })
    .await;
}

fn count(h: &Health, cause: &str) -> u64 {
    h.invalid
        .iter()
        .find(|c| c.cause == cause)
        .map_or(0, |c| c.count)
}

/// A Python with rosbags and numpy, or `None`, saying that `test` is
/// skipped.
fn python(test: &str) -> Option<PathBuf> {
    let found = common::python_with("rosbags, numpy");
    if found.is_none() {
        eprintln!(
            "SKIPPED {test}: no Python with `rosbags` and numpy (run .ci/install-deps, or set \
             ISFM_PYTHON to a python that has `pip install rosbags numpy`)"
        );
    }
    found
}

/// Runs `tests/scripts/check_ros2_odometry.py` on `source` (`--payloads
/// DIR` or `--bag FILE`) against `sent` (written to `dir`), failing the
/// test with the script's reason on a mismatch; its JSON report.
fn rosbags_check(
    python: &Path,
    sent: &[StateEstimate],
    points: &[MapPoints],
    dir: &Path,
    flag: &str,
    source: &Path,
) -> serde_json::Value {
    let states = dir.join("states.json");
    std::fs::write(&states, serde_json::to_vec(sent).expect("states as JSON"))
        .expect("write states.json");
    let points_file = dir.join("points.json");
    std::fs::write(
        &points_file,
        serde_json::to_vec(points).expect("points as JSON"),
    )
    .expect("write points.json");
    let script =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../tests/scripts/check_ros2_odometry.py");
    let o = Command::new(python)
        .arg(script)
        .arg("--states")
        .arg(&states)
        .arg("--points")
        .arg(&points_file)
        .arg(flag)
        .arg(source)
        .output()
        .expect("python runs");
    let stdout = common::text(&o.stdout);
    assert!(
        o.status.success(),
        "rosbags disagrees with the states sent: {}{stdout}",
        common::text(&o.stderr)
    );
    serde_json::from_str(stdout.trim()).expect("a JSON report")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bridge_s_odometry_and_tf_decode_with_rosbags_to_the_states_sent() {
    let test = "the_bridge_s_odometry_and_tf_decode_with_rosbags_to_the_states_sent";
    let Some(python) = python(test) else {
        return;
    };
    let dir = tempfile::tempdir().expect("a temporary folder");
    let ep = free_endpoint().expect("a free port");
    let session = within(
        "the test session",
        isfm_bus::open(&ZenohArgs::loopback_peer(std::slice::from_ref(&ep), &[])),
    )
    .await
    .expect("the test session opens");
    let pid = std::process::id();
    let vehicle = VehicleId::new(&format!("ros2-{pid}")).expect("a vehicle name");
    // A namespace of its own, so that no other test's bridge is heard.
    let ns = format!("t{pid}");
    let odom = raw_subscriber(&session, &format!("{ns}/odom")).await;
    let tf = raw_subscriber(&session, &format!("{ns}/tf")).await;
    let tf_static = raw_subscriber(&session, &format!("{ns}/tf_static")).await;
    let clouds = raw_subscriber(&session, &format!("{ns}/points")).await;
    let mut health = TypedSubscriber::<Health>::new(
        &session,
        topics::health(&vehicle, "ros2-bridge"),
        &HealthCounters::new("test"),
    )
    .await
    .expect("a health subscriber");

    let child = Command::new(env!("CARGO_BIN_EXE_isfm"))
        .args(["ros2-bridge", "--namespace", &ns, "--static-period", "0.2"])
        .args(["--no-multicast-scouting", "--connect", &ep])
        .args(["--vehicle", vehicle.as_str()])
        .env(
            "RUST_LOG",
            std::env::var("ISFM_TEST_LOG").unwrap_or_else(|_| "warn,zenoh=error".to_owned()),
        )
        .stdin(Stdio::null())
        .spawn()
        .expect("isfm ros2-bridge starts");
    let pid_bridge = child.id();
    let mut bridge = Bridge(Some(child));

    let mut states = TypedPublisher::<StateEstimate>::new(&session, topics::state(&vehicle))
        .await
        .expect("a state publisher");
    assert!(
        states
            .wait_for_subscriber(T)
            .await
            .expect("matching status"),
        "the bridge never subscribed to the state"
    );
    let mut points = TypedPublisher::<MapPoints>::new(&session, topics::points(&vehicle))
        .await
        .expect("a points publisher");
    assert!(
        points
            .wait_for_subscriber(T)
            .await
            .expect("matching status"),
        "the bridge never subscribed to the points"
    );
    let sent: Vec<StateEstimate> = (0..STATES).map(state).collect();
    let sent_points: Vec<MapPoints> = (0..POINT_SETS).map(point_set).collect();
    for (i, s) in sent.iter().enumerate() {
        if i % 8 == 0 {
            points.put(&sent_points[i / 8]).await.expect("put");
        }
        if i == 10 {
            // A state with a NaN: counted and skipped.
            let mut bad = state(1000);
            bad.velocity_world_m_s[2] = f64::NAN;
            states.put(&bad).await.expect("put");
        }
        if i == 20 {
            // Bytes that are no isfm message at all.
            states.put_encoded(vec![1, 2, 3]).await.expect("put");
        }
        states.put(s).await.expect("put");
    }
    capture(&odom, STATES, dir.path(), "odom").await;
    capture(&tf, STATES, dir.path(), "tf").await;
    // The first state's mounting at once, then the newest every period.
    capture(&tf_static, 2, dir.path(), "tf_static").await;
    capture(&clouds, POINT_SETS, dir.path(), "points").await;

    let h = within("the bridge's health to count the bad states", async {
        loop {
            let h = health.recv().await.expect("session open").payload;
            let invalid: u64 = h.invalid.iter().map(|c| c.count).sum();
            if count(&h, "non_finite") == 1 && count(&h, "non_finite_points") == 1 && invalid >= 3 {
                return h;
            }
        }
    })
    .await;
    assert!(
        h.published >= 2 * STATES as u64 + 2 + POINT_SETS as u64,
        "published {}",
        h.published
    );

    // The bridge ends cleanly on SIGTERM, as a service under systemd or
    // docker stop must.
    let killed = Command::new("kill")
        .args(["-TERM", &pid_bridge.to_string()])
        .status()
        .expect("kill runs");
    assert!(killed.success());
    let mut child = bridge.0.take().expect("running");
    let status = within(
        "the bridge to exit",
        tokio::task::spawn_blocking(move || child.wait()),
    )
    .await
    .expect("join")
    .expect("wait");
    assert!(status.success(), "the bridge exited with {status}");

    let report = rosbags_check(
        &python,
        &sent,
        &sent_points,
        dir.path(),
        "--payloads",
        dir.path(),
    );
    assert_eq!(report["odom"], STATES, "{report}");
    assert_eq!(report["points"], POINT_SETS, "{report}");
    assert_eq!(report["points_matched"], POINT_SETS, "{report}");
    assert_eq!(report["points_left_out"], 1, "{report}");
    assert_eq!(report["tf"], STATES, "{report}");
    assert_eq!(report["states_matched"], STATES, "{report}");
    assert_eq!(report["tf_static"], 2, "{report}");
    assert_eq!(report["sampled"], 1, "{report}");
    session.close().await.expect("close");
}

/// `isfm export --ros2-bag` of a recording: rosbags opens the bag, its
/// schemas are the ROS 2 Humble definitions rosbags itself generates, and
/// the messages are the states recorded on the filter's own stream (not
/// `state/fast`, not the NaN) and every point set recorded.
#[test]
fn a_recording_exported_as_a_ros2_bag_reads_with_rosbags() {
    let test = "a_recording_exported_as_a_ros2_bag_reads_with_rosbags";
    let Some(python) = python(test) else {
        return;
    };
    let dir = tempfile::tempdir().expect("a temporary folder");
    let rec = dir.path().join("rec.mcap");
    let vehicle = VehicleId::default();
    let sent: Vec<StateEstimate> = (0..STATES).map(state).collect();
    let mut nan = state(STATES);
    nan.world_from_body.translation[0] = f64::NAN;
    let fast = state(STATES + 1);
    let mut w =
        isfm_logger::RecordingWriter::create(&rec, Duration::from_secs(1)).expect("a recording");
    let messages = sent.iter().map(|s| (topics::state(&vehicle), s)).chain([
        (topics::state(&vehicle), &nan),
        (topics::state_fast(&vehicle), &fast),
    ]);
    for (seq, (key, s)) in messages.enumerate() {
        let data = isfm_proto::encode(seq as u64, s).expect("encodes");
        let header = isfm_proto::decode::<StateEstimate>(&data)
            .expect("decodes")
            .header;
        w.write(
            &key,
            isfm_proto::MessageKind::State,
            &header,
            s.stamp_ns as u64,
            &data,
        )
        .expect("written");
    }
    let sent_points: Vec<MapPoints> = (0..POINT_SETS).map(point_set).collect();
    for (seq, p) in sent_points.iter().enumerate() {
        let data = isfm_proto::encode(seq as u64, p).expect("encodes");
        let header = isfm_proto::decode::<MapPoints>(&data)
            .expect("decodes")
            .header;
        w.write(
            &topics::points(&vehicle),
            isfm_proto::MessageKind::Points,
            &header,
            p.stamp_ns as u64,
            &data,
        )
        .expect("written");
    }
    w.finish().expect("closed");

    let bag = dir.path().join("out.mcap");
    let o = common::isfm(&[
        "export",
        rec.to_str().expect("utf-8"),
        "--ros2-bag",
        bag.to_str().expect("utf-8"),
    ]);
    assert!(o.status.success(), "{}", common::text(&o.stderr));
    assert!(
        common::text(&o.stderr).contains("left out"),
        "the NaN state is not reported: {}",
        common::text(&o.stderr)
    );
    let report = rosbags_check(&python, &sent, &sent_points, dir.path(), "--bag", &bag);
    assert_eq!(report["odom"], STATES, "{report}");
    assert_eq!(report["points"], POINT_SETS, "{report}");
    assert_eq!(report["points_matched"], POINT_SETS, "{report}");
    assert_eq!(report["points_left_out"], 1, "{report}");
    assert_eq!(report["tf"], STATES, "{report}");
    assert_eq!(report["states_matched"], STATES, "{report}");
    // 0.2 s of states: the mountings once.
    assert_eq!(report["tf_static"], 1, "{report}");
    assert_eq!(report["msgdef_matches_rosbags"], true, "{report}");
}
