//! imu-ingest on real loopback sessions: a csv with every kind of defect,
//! published flat out; the good samples arrive in order and the bad ones
//! are counted on the final health message.

use isfm_bus::testing::free_endpoint;
use isfm_bus::{HealthCounters, Pacing, Shutdown, TypedSubscriber, ZenohArgs};
use isfm_imu_ingest::IngestConfig;
use isfm_proto::{topics, Health, ImuSample, VehicleId};
use std::time::Duration;

const T: Duration = Duration::from_secs(20);

const CSV: &str = "\
#timestamp [ns],w_RS_S_x [rad s^-1],w_RS_S_y [rad s^-1],w_RS_S_z [rad s^-1],a_RS_S_x [m s^-2],a_RS_S_y [m s^-2],a_RS_S_z [m s^-2]
1000000000,0,0,0,0,0,9.81
1005000000,0,0,0,0,0,9.81
1010000000,0,0,nan,0,0,9.81
1015000000,0,0,0,0,0,9.81
1015000000,0,0,0,0,0,9.81
1012000000,0,0,0,0,0,9.81
1020000000,0,0,0,0,0,5000
1025000000,0,0,0,not-a-number,0,9.81
1030000000,0,0,0,0,0,9.81
1500000000,0,0,0,0,0,9.81
";

/// Two peers on loopback: the ingest's, listening, and the test's.
async fn sessions() -> (isfm_bus::Session, isfm_bus::Session) {
    let ep = free_endpoint().unwrap();
    let open = |listen: Vec<String>, connect: Vec<String>| async move {
        tokio::time::timeout(
            T,
            isfm_bus::open(&ZenohArgs::loopback_peer(&listen, &connect)),
        )
        .await
        .expect("open in time")
        .expect("open")
    };
    let ingest = open(vec![ep.clone()], vec![]).await;
    let test = open(vec![], vec![ep]).await;
    (ingest, test)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_samples_are_dropped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("data.csv");
    std::fs::write(&csv, CSV).unwrap();

    let (ingest_session, test_session) = sessions().await;

    let v = VehicleId::new("ingest-test").unwrap();
    let counters = HealthCounters::new("test");
    // Health first: the ingest starts once it sees the IMU subscriber, and
    // declarations on one link arrive in order, so the health one is then
    // known too and the final health message cannot go out before it.
    let mut health =
        TypedSubscriber::<Health>::new(&test_session, topics::health(&v, "imu-ingest"), &counters)
            .await
            .unwrap();
    let mut imu = TypedSubscriber::<ImuSample>::new(&test_session, topics::imu(&v), &counters)
        .await
        .unwrap();

    let config = IngestConfig {
        vehicle: v.clone(),
        source: csv,
        pacing: Pacing::FlatOut,
        max_gap: Duration::from_millis(50),
        wait_for_subscriber: Some(T),
        start_ns: None,
        end_ns: None,
        // No service here publishes health to wait for.
        drain_timeout: None,
        resume: None,
    };
    let report = tokio::time::timeout(
        T,
        isfm_imu_ingest::run(&ingest_session, config, Shutdown::never()),
    )
    .await
    .expect("ingest in time")
    .expect("ingest");
    assert_eq!(report.published, 5);
    assert!(!report.interrupted);

    let mut stamps = Vec::new();
    for _ in 0..5 {
        let m = tokio::time::timeout(T, imu.recv()).await.unwrap().unwrap();
        stamps.push(m.payload.stamp_ns);
    }
    assert_eq!(
        stamps,
        [
            1_000_000_000,
            1_005_000_000,
            1_015_000_000,
            1_030_000_000,
            1_500_000_000
        ]
    );

    // The last health message has the final counts.
    let last = loop {
        let h = tokio::time::timeout(T, health.recv())
            .await
            .unwrap()
            .unwrap();
        if h.payload.status == "finished" {
            break h.payload;
        }
    };
    let count = |list: &[isfm_proto::CauseCount], cause: &str| {
        list.iter().find(|c| c.cause == cause).map(|c| c.count)
    };
    assert_eq!(count(&last.invalid, "non_finite"), Some(1), "{last:?}");
    assert_eq!(count(&last.invalid, "malformed"), Some(1), "{last:?}");
    assert_eq!(count(&last.invalid, "duplicate_time"), Some(1), "{last:?}");
    assert_eq!(count(&last.invalid, "time_backwards"), Some(1), "{last:?}");
    assert_eq!(count(&last.invalid, "implausible"), Some(1), "{last:?}");
    assert_eq!(count(&last.dropped, "time_gap"), Some(1), "{last:?}");
    assert_eq!(last.received, 10);
    assert_eq!(last.published, 5);
}

/// `start_ns` / `end_ns` keep only the samples inside the window (both ends
/// included); what lies outside is neither published nor counted, while
/// bad samples inside are still dropped and counted.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_time_window_keeps_only_the_samples_inside() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("data.csv");
    std::fs::write(&csv, CSV).unwrap();

    let (ingest_session, test_session) = sessions().await;

    let v = VehicleId::new("ingest-window-test").unwrap();
    let counters = HealthCounters::new("test");
    let mut imu = TypedSubscriber::<ImuSample>::new(&test_session, topics::imu(&v), &counters)
        .await
        .unwrap();
    let config = IngestConfig {
        vehicle: v.clone(),
        source: csv,
        pacing: Pacing::FlatOut,
        max_gap: Duration::from_millis(50),
        wait_for_subscriber: Some(T),
        start_ns: Some(1_005_000_000),
        end_ns: Some(1_030_000_000),
        drain_timeout: None,
        resume: None,
    };
    let report = tokio::time::timeout(
        T,
        isfm_imu_ingest::run(&ingest_session, config, Shutdown::never()),
    )
    .await
    .expect("ingest in time")
    .expect("ingest");
    assert_eq!(report.published, 3, "{report:?}");
    let mut stamps = Vec::new();
    for _ in 0..3 {
        let m = tokio::time::timeout(T, imu.recv()).await.unwrap().unwrap();
        stamps.push(m.payload.stamp_ns);
    }
    assert_eq!(stamps, [1_005_000_000, 1_015_000_000, 1_030_000_000]);
    let h = &report.health;
    let count = |list: &[isfm_proto::CauseCount], cause: &str| {
        list.iter().find(|c| c.cause == cause).map(|c| c.count)
    };
    // Inside the window: the NaN, the repeat, the step back and the
    // implausible reading; the malformed row is counted when the file is
    // read, before any window applies.
    assert_eq!(count(&h.invalid, "non_finite"), Some(1), "{h:?}");
    assert_eq!(count(&h.invalid, "duplicate_time"), Some(1), "{h:?}");
    assert_eq!(count(&h.invalid, "implausible"), Some(1), "{h:?}");
    // 1.5 s is outside: no gap is counted.
    assert_eq!(count(&h.dropped, "time_gap"), None, "{h:?}");
}

/// `--resume FILE`: a run started on a resume file publishes only what
/// comes after its stamp, and one that reached the source's end leaves the
/// last stamp in it, so that a third start publishes nothing.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_resume_file_skips_what_was_published() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("data.csv");
    // 200 Hz for a second: the file is written as the run goes.
    let mut text = String::from(CSV.lines().next().unwrap());
    text.push('\n');
    for i in 0..200i64 {
        text.push_str(&format!(
            "{},0,0,0,0,0,9.81\n",
            1_000_000_000 + i * 5_000_000
        ));
    }
    std::fs::write(&csv, text).unwrap();
    let resume = dir.path().join("ingest.resume");
    std::fs::write(&resume, "1500000000\n").unwrap();

    let (ingest_session, test_session) = sessions().await;
    let v = VehicleId::new("ingest-resume-test").unwrap();
    let counters = HealthCounters::new("test");
    let mut imu = TypedSubscriber::<ImuSample>::new(&test_session, topics::imu(&v), &counters)
        .await
        .unwrap();
    let config = IngestConfig {
        vehicle: v.clone(),
        source: csv,
        pacing: Pacing::FlatOut,
        max_gap: Duration::from_millis(50),
        wait_for_subscriber: Some(T),
        start_ns: None,
        end_ns: None,
        drain_timeout: None,
        resume: Some(resume.clone()),
    };
    let run = |config: IngestConfig| {
        let session = &ingest_session;
        async move {
            tokio::time::timeout(T, isfm_imu_ingest::run(session, config, Shutdown::never()))
                .await
                .expect("ingest in time")
                .expect("ingest")
        }
    };
    let report = run(config.clone()).await;
    // 1.505 s to 1.995 s.
    assert_eq!(report.published, 99, "{report:?}");
    let first = tokio::time::timeout(T, imu.recv()).await.unwrap().unwrap();
    assert_eq!(first.payload.stamp_ns, 1_505_000_000);
    assert_eq!(
        isfm_imu_ingest::resume::read(&resume),
        Ok(Some(1_995_000_000))
    );
    let again = run(config.clone()).await;
    assert_eq!(again.published, 0, "{again:?}");
    assert!(!again.interrupted);

    // Not a stamp: refused, the file left as it was.
    std::fs::write(&resume, "garbage\n").unwrap();
    let err = tokio::time::timeout(
        T,
        isfm_imu_ingest::run(&ingest_session, config, Shutdown::never()),
    )
    .await
    .expect("in time")
    .unwrap_err();
    assert!(err.to_string().contains("holds no stamp"), "{err}");
    assert_eq!(std::fs::read_to_string(&resume).unwrap(), "garbage\n");
}
