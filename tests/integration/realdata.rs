//! Real EuRoC data through separate processes (issue 6, item 3):
//! `isfm tracker` (KLT on the images of cam0) and `isfm imu-ingest` (the
//! IMU cut to the images' span) feed `isfm estimator`, and the test checks
//! the static initialisation on `euroc-v101-micro`, where the MAV stands
//! still for all 4.7 s of images: the estimated position must stay close
//! to the ground truth's (which moves 1.7 cm in all).
//!
//! Order of events, so that nothing depends on timing: the estimator
//! listens; the tracker runs flat out (all 95 frames are on the bus, held
//! by the estimator's reorder window); only then does the IMU come, flat
//! out, and the estimator releases every frame once the IMU has reached
//! its stamp. A window longer than the run (10 s of sensor time) keeps
//! the frames waiting instead of letting them go ahead of the IMU.

use crate::util::{count, health_of, health_until, test_session, vehicle, within, Service};
use isfm_bus::{HealthCounters, TypedSubscriber};
use isfm_proto::{topics, Pose, Quat, StateEstimate, StatusFlags};
use std::path::{Path, PathBuf};

/// The dataset, or `None` (the test then skips, saying so).
fn micro() -> Option<PathBuf> {
    let root = match std::env::var_os("ISFM_DATA") {
        Some(d) => PathBuf::from(d),
        // tests/ → the repository root → ../shared/data
        None => Path::new(env!("CARGO_MANIFEST_DIR")).join("../../shared/data"),
    };
    let dir = root.join("euroc-v101-micro");
    dir.join("mav0/cam0/data.csv").is_file().then_some(dir)
}

/// First and last stamp of a EuRoC csv whose first column is the stamp.
fn stamp_span(csv: &Path) -> (i64, i64) {
    let text = std::fs::read_to_string(csv).expect("read csv");
    let stamps: Vec<i64> = text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| l.split(',').next().unwrap().trim().parse().expect("stamp"))
        .collect();
    (stamps[0], *stamps.last().unwrap())
}

/// Ground truth rows `(stamp, world_from_body)` of the dataset.
fn groundtruth(dir: &Path) -> Vec<(i64, Pose)> {
    let path = dir.join("mav0/state_groundtruth_estimate0/data.csv");
    let text = std::fs::read_to_string(path).expect("read ground truth");
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .map(|l| {
            let f: Vec<f64> = l
                .split(',')
                .skip(1)
                .take(7)
                .map(|v| v.trim().parse().expect("number"))
                .collect();
            let t: i64 = l.split(',').next().unwrap().parse().expect("stamp");
            let pose = Pose {
                translation: [f[0], f[1], f[2]],
                rotation: Quat {
                    w: f[3],
                    x: f[4],
                    y: f[5],
                    z: f[6],
                },
            };
            (t, pose)
        })
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn real_data_static_initialisation_through_separate_processes() {
    let _machine = crate::util::sharing_the_machine().await;
    let Some(data) = micro() else {
        eprintln!(
            "SKIPPED: euroc-v101-micro not found (set ISFM_DATA to the folder holding it; \
             default ../shared/data from the repository root)"
        );
        return;
    };
    let ds = data.to_str().expect("utf-8 path");
    let (first_ns, last_ns) = stamp_span(&data.join("mav0/cam0/data.csv"));
    // The IMU file is the whole 145 s flight: only the images' span, with
    // 2 ms either side so that the samples at the first and last image are
    // in even where the files' stamps differ by their 256 ns rounding.
    let start = (first_ns - 2_000_000).to_string();
    let end = (last_ns + 2_000_000).to_string();

    let (session, ep) = test_session().await;
    let v = vehicle("realdata");
    let counters = HealthCounters::new("test");
    let mut states = TypedSubscriber::<StateEstimate>::new(&session, topics::state(&v), &counters)
        .await
        .unwrap();
    let mut est_health = health_of(&session, &v, "estimator").await;
    let mut trk_health = health_of(&session, &v, "tracker").await;
    let mut imu_health = health_of(&session, &v, "imu-ingest").await;

    let mut estimator = Service::start(
        "estimator",
        &["estimator", "--dataset", ds, "--reorder-window-ms", "10000"],
        &ep,
        &v,
    );
    health_until(&mut est_health, "the estimator's first health", |_| true).await;

    let mut tracker = Service::start(
        "tracker",
        &[
            "tracker",
            "--dataset",
            ds,
            "--cam",
            "0",
            "--flat-out",
            "--wait-for-subscriber",
            "20",
        ],
        &ep,
        &v,
    );
    let trk = health_until(&mut trk_health, "the tracker to finish", |h| {
        h.status == "finished"
    })
    .await;
    assert!(tracker.wait().await.success());
    assert_eq!(trk.published, 95, "{trk:?}");
    assert!(trk.invalid.is_empty() && trk.dropped.is_empty(), "{trk:?}");

    let mut ingest = Service::start(
        "imu-ingest",
        &[
            "imu-ingest",
            ds,
            "--flat-out",
            "--start-ns",
            &start,
            "--end-ns",
            &end,
            "--wait-for-subscriber",
            "20",
        ],
        &ep,
        &v,
    );
    let imu = health_until(&mut imu_health, "imu-ingest to finish", |h| {
        h.status == "finished"
    })
    .await;
    assert!(ingest.wait().await.success());
    // 4.7 s at 200 Hz, both ends included.
    assert_eq!(imu.published, 941, "{imu:?}");
    assert!(imu.invalid.is_empty(), "{imu:?}");

    // Every IMU sample gives a state; the last one is at the last sample.
    let mut est: Vec<StateEstimate> = Vec::new();
    within("the state at the last IMU sample", async {
        while est.last().is_none_or(|s| s.stamp_ns < imu.stamp_ns) {
            est.push(states.recv().await.expect("session open").payload);
        }
    })
    .await;
    estimator.signal("-TERM");
    assert!(estimator.wait().await.success());
    let h = health_until(&mut est_health, "the estimator's last health", |h| {
        h.status == "stopped"
    })
    .await;
    assert_eq!(
        count(&h.dropped, "late"),
        0,
        "frames or samples late: {h:?}"
    );

    // The estimator's world is the IMU frame at its first sample; the
    // ground truth's is the Vicon room: compare displacements from the
    // first pose, matching each state to the ground truth at the nearest
    // camera stamp (20 Hz; the MAV moves millimetres in 25 ms).
    let gt = groundtruth(&data);
    let nearest = |t: i64| {
        let p = gt
            .iter()
            .min_by_key(|(s, _)| (s - t).abs())
            .expect("ground truth rows");
        p.1.to_nalgebra().expect("finite ground truth")
    };
    let first = est.first().unwrap();
    let est_from_gt = nearest(first.stamp_ns).inverse();
    let mut worst: f64 = 0.0;
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    let mut err_last = 0.0;
    for s in &est {
        let p = s.world_from_body.to_nalgebra().expect("finite state");
        let g = est_from_gt * nearest(s.stamp_ns);
        let e = (p.translation.vector - g.translation.vector).norm();
        worst = worst.max(e);
        err_last = e;
        for k in 0..3 {
            lo[k] = lo[k].min(p.translation.vector[k]);
            hi[k] = hi[k].max(p.translation.vector[k]);
        }
    }
    let spread: Vec<f64> = (0..3).map(|k| hi[k] - lo[k]).collect();
    let last = est.last().unwrap();
    eprintln!(
        "real data, {} states over {:.2} s: final position error {:.4} m, worst {:.4} m, \
         spread of the estimate (x, y, z) {:.4} {:.4} {:.4} m; {} points, flags {:?}",
        est.len(),
        (last.stamp_ns - first.stamp_ns) as f64 * 1e-9,
        err_last,
        worst,
        spread[0],
        spread[1],
        spread[2],
        last.num_points,
        last.flags.names()
    );
    assert!(worst < TOLERANCE_M, "worst position error {worst} m");
    assert!(
        !last.flags.contains(StatusFlags::VISION_LOST),
        "vision lost at the end: {:?}",
        last.flags.names()
    );
    assert!(last.num_points > 0);
}

/// How far the estimated position may stray from the ground truth's while
/// the MAV stands still. Measured (2026-12): worst 2.3 cm, final 2.0 cm,
/// the estimate spanning 3.8 × 2.9 × 0.5 cm — the same figures as
/// `isfm run` on the dataset, cut to the images' span (the same filter on
/// the same inputs). 10 cm leaves room for a different filter tuning or
/// tracker, yet is 200 times tighter than the IMU alone over the same
/// 4.7 s (`isfm run --no-vision`: 20.7 m, mostly gravity misattributed),
/// so it fails whenever vision does not hold the estimate.
const TOLERANCE_M: f64 = 0.10;
