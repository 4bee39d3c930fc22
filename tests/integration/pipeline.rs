//! imu-ingest → logger → replay, each a separate `isfm` process: what the
//! logger records is exactly what imu-ingest published (bad rows dropped
//! and counted), and replaying the recording republishes it unchanged.

use crate::util::{count, health_of, health_until, test_session, vehicle, within, Service};
use isfm_bus::{HealthCounters, TypedSubscriber};
use isfm_proto::{topics, ImuSample, MessageKind};
use std::fmt::Write;

const GOOD: u64 = 400;

/// `GOOD` good rows at 200 Hz plus three bad ones.
fn csv() -> String {
    let mut s = String::from(HEADER);
    s.push('\n');
    for i in 0..GOOD {
        let t = 1_000_000_000u64 + i * 5_000_000;
        writeln!(s, "{t},0.01,0.02,0.03,0.1,0.2,9.81").unwrap();
        if i == 100 {
            writeln!(s, "{t},0.01,0.02,0.03,0.1,0.2,9.81").unwrap(); // repeated time
            writeln!(s, "{},nan,0,0,0,0,9.81", t + 1).unwrap();
            writeln!(s, "{},0,0,0,0,0,9000", t + 2).unwrap(); // implausible
        }
    }
    s
}

const HEADER: &str = "#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]";

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ingest_record_replay_round_trip() {
    let _machine = crate::util::sharing_the_machine().await;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("imu.csv");
    std::fs::write(&data, csv()).unwrap();
    let rec = dir.path().join("rec.mcap");
    let (session, ep) = test_session().await;
    let v = vehicle("pipeline");

    let mut logger_health = health_of(&session, &v, "logger").await;
    let mut ingest_health = health_of(&session, &v, "imu-ingest").await;
    let mut logger = Service::start(
        "logger",
        &["logger", "--output", rec.to_str().unwrap()],
        &ep,
        &v,
    );
    health_until(&mut logger_health, "the logger's first health", |_| true).await;

    let mut ingest = Service::start(
        "imu-ingest",
        &[
            "imu-ingest",
            data.to_str().unwrap(),
            "--flat-out",
            "--wait-for-subscriber",
            "20",
        ],
        &ep,
        &v,
    );
    let last = health_until(&mut ingest_health, "imu-ingest to finish", |h| {
        h.status == "finished"
    })
    .await;
    assert!(ingest.wait().await.success());
    assert_eq!(last.published, GOOD, "{last:?}");
    assert_eq!(count(&last.invalid, "duplicate_time"), 1, "{last:?}");
    assert_eq!(count(&last.invalid, "non_finite"), 1, "{last:?}");
    assert_eq!(count(&last.invalid, "implausible"), 1, "{last:?}");

    // The logger's health counts every message written; the IMU samples
    // are among them.
    health_until(&mut logger_health, "the logger to write the IMU", |h| {
        h.published >= GOOD
    })
    .await;
    logger.signal("-TERM");
    assert!(logger.wait().await.success());

    let recording = isfm_logger::read(&rec).unwrap();
    assert!(recording.damage.is_none(), "{:?}", recording.damage);
    let recorded: Vec<_> = recording
        .messages
        .iter()
        .filter(|m| m.schema == MessageKind::Imu.schema_name())
        .collect();
    assert_eq!(recorded.len() as u64, GOOD);
    for (i, m) in recorded.iter().enumerate() {
        assert_eq!(m.key, topics::imu(&v));
        let e = isfm_proto::decode::<ImuSample>(&m.data).unwrap();
        assert_eq!(e.header.seq, i as u64);
        assert_eq!(e.payload.stamp_ns, 1_000_000_000 + i as i64 * 5_000_000);
    }

    // Replay only the IMU, onto another vehicle, flat out.
    let v2 = vehicle("replayed");
    let counters = HealthCounters::new("test");
    let mut sub = TypedSubscriber::<ImuSample>::new(&session, topics::imu(&v2), &counters)
        .await
        .unwrap();
    let mut replay = Service::start(
        "replay",
        &[
            "replay",
            rec.to_str().unwrap(),
            "--flat-out",
            "--only",
            "imu",
            "--as-vehicle",
            v2.as_str(),
            "--wait-for-subscriber",
            "20",
        ],
        &ep,
        &v,
    );
    for m in &recorded {
        let got = within("a replayed sample", sub.recv()).await.unwrap();
        let want = isfm_proto::decode::<ImuSample>(&m.data).unwrap();
        assert_eq!(got, want, "replay changed a message");
    }
    assert!(replay.wait().await.success());
    assert_eq!(counters.snapshot().invalid, vec![]);
}
