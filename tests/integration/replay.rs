//! A recording replayed into a fresh estimator reproduces the recorded
//! state stream: `isfm sim --publish` → `isfm estimator` with `isfm logger`
//! recording, then `isfm replay --only imu,features` into a second
//! estimator on another vehicle's topics.

use crate::util::{
    health_of, health_until, start_estimator_with, start_logger, test_session, vehicle, within,
    write_dataset, Service,
};
use isfm_bus::{HealthCounters, TypedSubscriber};
use isfm_proto::{topics, MapPoints, Message, StateEstimate, Validate, VehicleId};

/// `state/fast` depends on when the inputs arrived, so a replay cannot
/// reproduce it: the recording here holds only the filter's own stream.
const NO_FAST: &[&str] = &["--no-fast-state"];

/// 6 s at 200 Hz, both ends included.
const SAMPLES: usize = 6 * 200 + 1;
/// 6 s of one 20 Hz camera, both ends included.
const FRAMES: u64 = 6 * 20 + 1;

/// The fewest points messages of a run: one per 0.1 s of frames after the
/// warm-up's 0.25 s, less a margin.
const MIN_POINTS: u64 = (FRAMES - 10) / 2;

/// The states of a run: one per IMU sample after the warm-up.
const STATES: usize = SAMPLES - crate::util::WARM_UP;

/// Collects `STATES` states of `v`, failing when one does not come within
/// the longest wait, saying which: the whole stream of a debug-built
/// estimator under the rest of the suite's load can take longer than one
/// such wait (a CI run failed so, and passed alone).
async fn all_states(states: &mut TypedSubscriber<StateEstimate>, what: &str) -> Vec<StateEstimate> {
    let mut out = Vec::with_capacity(STATES);
    while out.len() < STATES {
        let next = format!("{what} (state {} of {STATES})", out.len() + 1);
        out.push(
            within(&next, states.recv())
                .await
                .expect("session open")
                .payload,
        );
    }
    out
}

/// The recording's messages of type `T`, decoded.
fn of_type<T: Message>(recording: &isfm_logger::Recording) -> Vec<T> {
    recording
        .messages
        .iter()
        .filter(|m| m.schema == T::KIND.schema_name())
        .map(|m| {
            isfm_proto::decode::<T>(&m.data)
                .expect("recorded bytes decode")
                .payload
        })
        .collect()
}

/// Waits until the estimator of `v` says it has used everything, and checks
/// that it dropped nothing: a late input would make the filter's input
/// depend on arrival timing.
async fn assert_nothing_dropped(session: &zenoh::Session, v: &VehicleId) {
    let mut health = health_of(session, v, "estimator").await;
    let h = health_until(&mut health, "the estimator's health", |_| true).await;
    assert!(
        h.dropped.iter().all(|c| c.count == 0) && h.invalid.iter().all(|c| c.count == 0),
        "the estimator refused inputs: dropped {:?}, invalid {:?}",
        h.dropped,
        h.invalid
    );
}

/// issue 6: replaying a recording into a fresh estimator gives the same
/// state stream as the recorded one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replaying_a_recording_into_a_fresh_estimator_reproduces_its_states() {
    let _machine = crate::util::sharing_the_machine().await;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("sim");
    write_dataset(&data, "6", "5").await;
    let file = dir.path().join("run.mcap");
    let (session, ep) = test_session().await;
    let counters = HealthCounters::new("test");

    // The original run, recorded.
    let v1 = vehicle("replay-original");
    let (mut logger, mut logger_health) = start_logger(&session, &ep, &v1, &file).await;
    let mut states1 =
        TypedSubscriber::<StateEstimate>::new(&session, topics::state(&v1), &counters)
            .await
            .unwrap();
    let _est1 = start_estimator_with(&session, &ep, &v1, &data, NO_FAST).await;
    let mut sim = Service::start(
        "sim",
        &[
            "sim",
            "--quiet",
            "--duration",
            "6",
            "--seed",
            "5",
            "--publish",
            "--flat-out",
            "--wait-for-subscriber",
            "20",
        ],
        &ep,
        &v1,
    );
    let live = all_states(&mut states1, "the original run's states").await;
    assert!(sim.wait().await.success());
    assert_nothing_dropped(&session, &v1).await;
    // IMU and ground truth at every sample, the states, the frames, and
    // the points after every other frame the filter used (none in the
    // warm-up): once the logger has written that many, the states are all
    // on disk.
    let expected = 2 * SAMPLES as u64 + STATES as u64 + FRAMES + MIN_POINTS;
    health_until(&mut logger_health, "the logger to write the run", |h| {
        h.published >= expected
    })
    .await;
    logger.signal("-TERM");
    assert!(logger.wait().await.success());

    let recording = isfm_logger::read(&file).expect("the recording opens");
    assert!(recording.damage.is_none(), "{:?}", recording.damage);
    let recorded: Vec<StateEstimate> = of_type(&recording);
    assert_eq!(recorded.len(), STATES, "the recording lacks states");
    assert_eq!(recorded, live, "the recording is not what was published");
    let points: Vec<MapPoints> = of_type(&recording);
    assert!(
        points.len() as u64 >= MIN_POINTS,
        "{} points messages",
        points.len()
    );
    assert!(points.iter().all(|m| m.validate().is_ok()));
    assert!(
        points
            .windows(2)
            .all(|w| w[1].stamp_ns - w[0].stamp_ns >= 100_000_000),
        "points faster than their period"
    );
    assert!(
        points.iter().any(|m| m.points.len() >= 10),
        "no points in the state"
    );

    // The replay, into a fresh estimator listening as another vehicle.
    let v2 = vehicle("replay-again");
    let mut states2 =
        TypedSubscriber::<StateEstimate>::new(&session, topics::state(&v2), &counters)
            .await
            .unwrap();
    let _est2 = start_estimator_with(&session, &ep, &v2, &data, NO_FAST).await;
    let rec = file.to_str().expect("utf-8 temp path");
    let mut replay = Service::start(
        "replay",
        &[
            "replay",
            rec,
            "--only",
            "imu,features",
            "--as-vehicle",
            v2.as_str(),
            "--flat-out",
            "--wait-for-subscriber",
            "20",
        ],
        &ep,
        &v2,
    );
    let again = all_states(&mut states2, "the replayed run's states").await;
    assert!(replay.wait().await.success());
    assert_nothing_dropped(&session, &v2).await;

    // The same inputs in the same order through a deterministic filter:
    // the same numbers, not merely close ones.
    for (i, (a, b)) in recorded.iter().zip(&again).enumerate() {
        assert_eq!(a.stamp_ns, b.stamp_ns, "state {i}: stamps differ");
        assert!(a == b, "state {i} differs:\nrecorded {a:?}\nreplayed {b:?}");
    }
}

/// The data rows of a EuRoC csv, split at commas.
fn csv_rows(path: &std::path::Path) -> Vec<Vec<String>> {
    std::fs::read_to_string(path)
        .expect("read csv")
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| l.split(',').map(|c| c.trim().to_owned()).collect())
        .collect()
}

/// issue 24: a ROS 2 bag written by `rosbags` replays as isfm messages:
/// every IMU row and every image of the micro set, on the vehicle's keys,
/// with the bag's header stamps and the dataset's values and pixels (it
/// once published nothing and exited 0).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ros2_bag_replays_every_imu_sample_and_image_of_the_micro_set() {
    use isfm_proto::{CameraImage, ImuSample};
    let _machine = crate::util::sharing_the_machine().await;
    let root = std::env::var_os("ISFM_DATA")
        .map(std::path::PathBuf::from)
        .unwrap_or_else(|| {
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data")
        });
    let data = root.join("euroc-v101-micro");
    if !data.join("mav0/cam0/data.csv").is_file() {
        eprintln!(
            "SKIPPED: no euroc-v101-micro at {} (set ISFM_DATA)",
            data.display()
        );
        return;
    }
    let Some(python) = crate::util::python_with("rosbags, PIL") else {
        eprintln!(
            "SKIPPED: no Python with `rosbags` (run .ci/install-deps, or set ISFM_PYTHON to a \
             python that has `pip install rosbags pillow`)"
        );
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("bag");
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scripts/euroc_to_ros2bag.py");
    let o = std::process::Command::new(&python)
        .arg(script)
        .arg("--dataset")
        .arg(&data)
        .arg("--out")
        .arg(&bag)
        .output()
        .expect("python runs");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));

    let imu_rows = csv_rows(&data.join("mav0/imu0/data.csv"));
    let image_rows = csv_rows(&data.join("mav0/cam0/data.csv"));
    let (session, ep) = test_session().await;
    let counters = HealthCounters::new("test");
    let v = vehicle("replay-ros2");
    let mut imu = TypedSubscriber::<ImuSample>::new(&session, topics::imu(&v), &counters)
        .await
        .unwrap();
    let mut images = TypedSubscriber::<CameraImage>::new(&session, topics::image(&v, 0), &counters)
        .await
        .unwrap();
    let b = bag.to_str().expect("utf-8 temp path");
    let mut replay = Service::start(
        "replay",
        &[
            "replay",
            b,
            "--as-vehicle",
            v.as_str(),
            "--flat-out",
            "--wait-for-subscriber",
            "20",
        ],
        &ep,
        &v,
    );
    let mut got_imu = Vec::with_capacity(imu_rows.len());
    let mut got_images = Vec::with_capacity(image_rows.len());
    within("every IMU sample and image of the bag", async {
        while got_imu.len() < imu_rows.len() || got_images.len() < image_rows.len() {
            tokio::select! {
                m = imu.recv() => got_imu.push(m.expect("session open").payload),
                m = images.recv() => got_images.push(m.expect("session open").payload),
            }
        }
    })
    .await;
    assert!(replay.wait().await.success());

    for (i, (s, row)) in got_imu.iter().zip(&imu_rows).enumerate() {
        let want: Vec<f64> = row[1..7]
            .iter()
            .map(|c| c.parse().expect("number"))
            .collect();
        assert_eq!(s.stamp_ns.to_string(), row[0], "IMU sample {i}: stamp");
        assert_eq!(s.gyro_rad_s.as_slice(), &want[..3], "IMU sample {i}: gyro");
        assert_eq!(s.accel_m_s2.as_slice(), &want[3..], "IMU sample {i}: accel");
    }
    for (i, (image, row)) in got_images.iter().zip(&image_rows).enumerate() {
        assert_eq!(image.stamp_ns.to_string(), row[0], "image {i}: stamp");
        if i == 0 || i + 1 == image_rows.len() {
            let png = std::fs::read(data.join("mav0/cam0/data").join(&row[1])).expect("the PNG");
            let (w, h, pixels) = isfm_dataset::gray::decode_gray_bytes(&png).expect("decodes");
            assert_eq!((image.width, image.height), (w, h), "image {i}: size");
            assert!(
                image.data == pixels,
                "image {i}: pixels differ from the PNG's"
            );
        }
    }
}
