//! `export_tum` on a recording written with [`RecordingWriter`].

use isfm_logger::RecordingWriter;
use isfm_proto::{Covariance, GroundTruth, MessageKind, Pose, Quat, StateEstimate, StatusFlags};
use std::time::Duration;

fn state(i: i64) -> StateEstimate {
    StateEstimate {
        stamp_ns: 1_403_715_273_262_142_976 + i * 5_000_000,
        world_from_body: Pose {
            translation: [i as f64 * 0.1, 0.0, 1.0],
            rotation: Quat::IDENTITY,
        },
        velocity_world_m_s: [0.0; 3],
        angular_velocity_body_rad_s: [0.0; 3],
        acceleration_world_m_s2: [0.0; 3],
        gravity_world_m_s2: [0.0, 0.0, -9.81],
        gyro_bias_rad_s: [0.0; 3],
        accel_bias_m_s2: [0.0; 3],
        cameras: vec![],
        time_offset_s: 0.0,
        time_offset_sigma_s: 0.0,
        covariance: Covariance::default(),
        num_points: 0,
        flags: StatusFlags::empty(),
    }
}

#[test]
fn states_become_a_tum_trajectory() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("r.mcap");
    let mut w = RecordingWriter::create(&rec, Duration::from_secs(1)).unwrap();
    for i in 0..5 {
        let bytes = isfm_proto::encode(i as u64, &state(i)).unwrap();
        let (h, _) = isfm_proto::decode_header(&bytes).unwrap();
        w.write("isfm/v/state", MessageKind::State, &h, 1, &bytes)
            .unwrap();
        // Other topics are ignored by the export.
        let health = isfm_bus::HealthCounters::new("x").snapshot();
        let bytes = isfm_proto::encode(i as u64, &health).unwrap();
        let (h, _) = isfm_proto::decode_header(&bytes).unwrap();
        w.write("isfm/v/health/x", MessageKind::Health, &h, 1, &bytes)
            .unwrap();
    }
    w.finish().unwrap();

    let tum = dir.path().join("out.tum");
    assert_eq!(
        isfm_logger::export_tum(&rec, &tum, isfm_logger::ExportStream::State).unwrap(),
        5
    );
    let poses = isfm_dataset::tum::read(&tum).unwrap();
    assert_eq!(poses.rows.len(), 5);
    assert_eq!(poses.rows[3].stamp_ns, state(3).stamp_ns);
    assert!((poses.rows[3].world_from_body.translation.x - 0.3).abs() < 1e-9);

    // No ground truth in this recording: asking for it says so.
    let err = isfm_logger::export_tum(&rec, &tum, isfm_logger::ExportStream::GroundTruth)
        .unwrap_err()
        .to_string();
    assert!(err.contains("no ground-truth messages"), "{err}");

    // A recording without states is an error that says so.
    let empty = dir.path().join("empty.mcap");
    RecordingWriter::create(&empty, Duration::from_secs(1))
        .unwrap()
        .finish()
        .unwrap();
    let err = isfm_logger::export_tum(&empty, &tum, isfm_logger::ExportStream::State)
        .unwrap_err()
        .to_string();
    assert!(err.contains("no state messages"), "{err}");
}

#[test]
fn ground_truth_becomes_its_own_tum_trajectory() {
    let dir = tempfile::tempdir().unwrap();
    let rec = dir.path().join("r.mcap");
    let mut w = RecordingWriter::create(&rec, Duration::from_secs(1)).unwrap();
    for i in 0..4 {
        let s = state(i);
        let gt = GroundTruth {
            stamp_ns: s.stamp_ns,
            world_from_body: Pose {
                translation: [0.0, i as f64 * 0.2, 1.0],
                rotation: Quat::IDENTITY,
            },
            velocity_world_m_s: [0.0; 3],
            angular_velocity_body_rad_s: [0.0; 3],
            gyro_bias_rad_s: [0.0; 3],
            accel_bias_m_s2: [0.0; 3],
            gravity_world_m_s2: [0.0, 0.0, -9.81],
        };
        for (key, kind, bytes) in [
            (
                "isfm/v/groundtruth",
                MessageKind::GroundTruth,
                isfm_proto::encode(i as u64, &gt).unwrap(),
            ),
            (
                "isfm/v/state",
                MessageKind::State,
                isfm_proto::encode(i as u64, &s).unwrap(),
            ),
        ] {
            let (h, _) = isfm_proto::decode_header(&bytes).unwrap();
            w.write(key, kind, &h, 1, &bytes).unwrap();
        }
    }
    w.finish().unwrap();

    let tum = dir.path().join("gt.tum");
    let n = isfm_logger::export_tum(&rec, &tum, isfm_logger::ExportStream::GroundTruth).unwrap();
    assert_eq!(n, 4);
    let poses = isfm_dataset::tum::read(&tum).unwrap();
    assert_eq!(poses.rows[2].stamp_ns, state(2).stamp_ns);
    // The ground truth's poses, not the estimate's.
    assert!((poses.rows[2].world_from_body.translation.y - 0.4).abs() < 1e-9);
    assert!(poses.rows[2].world_from_body.translation.x.abs() < 1e-9);
}
