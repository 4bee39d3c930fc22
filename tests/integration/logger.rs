//! `isfm logger` as a separate process.

use crate::util::{count, health_until, start_logger, test_session, vehicle, within, T};
use isfm_bus::{Pacer, Pacing, Shutdown, TypedPublisher};
use isfm_proto::{topics, ImuSample, MessageKind};
use std::future::IntoFuture;

fn imu(i: u64) -> ImuSample {
    ImuSample {
        stamp_ns: 1_000_000_000 + i as i64 * 5_000_000,
        gyro_rad_s: [0.01, -0.02, 0.03],
        accel_m_s2: [0.1, 0.2, 9.81],
    }
}

/// issue 6: kill -9 the logger; the recording so far is readable and lacks
/// at most the last second.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn logger_killed_with_sigkill_leaves_a_readable_recording_and_a_restart_keeps_it() {
    let _machine = crate::util::sharing_the_machine().await;
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("killed.mcap");
    let (session, ep) = test_session().await;
    let v = vehicle("kill9");
    let (mut logger, mut health) = start_logger(&session, &ep, &v, &file).await;

    let mut imu_pub = within("publisher", TypedPublisher::new(&session, topics::imu(&v)))
        .await
        .unwrap();
    assert!(within("logger subscribed", imu_pub.wait_for_subscriber(T))
        .await
        .unwrap());
    // 3 s of 200 Hz IMU in real time, so that the file holds several
    // flushes' worth and the loss bound means something.
    const N: u64 = 600;
    let (_never, mut shutdown) = Shutdown::new();
    let mut pacer = Pacer::new(Pacing::Rate(1.0));
    for i in 0..N {
        let s = imu(i);
        assert!(pacer.wait(s.stamp_ns, &mut shutdown).await);
        within("put", imu_pub.put(&s)).await.unwrap();
    }
    // Once the logger says it has written them all, kill it without
    // warning. The health message before that one is a second older, and
    // the logger flushes every second: whatever it had written by then is
    // on disk, whatever the machine's load.
    let mut before_last = 0;
    within("the logger to write every sample", async {
        loop {
            let h = health.recv().await.expect("session open").payload;
            if h.published >= N {
                break;
            }
            before_last = h.published;
        }
    })
    .await;
    logger.signal("-KILL");
    let status = logger.wait().await;
    assert!(!status.success(), "a SIGKILLed logger exited with {status}");

    let recording = isfm_logger::read(&file).expect("the killed logger's file opens");
    assert!(
        recording.damage.is_some(),
        "a killed logger cannot have written the footer"
    );
    let imus: Vec<_> = recording
        .messages
        .iter()
        .filter(|m| m.schema == MessageKind::Imu.schema_name())
        .map(|m| isfm_proto::decode::<ImuSample>(&m.data).expect("recorded bytes decode"))
        .collect();
    // What is there is a prefix of what was sent, byte for byte.
    for (i, e) in imus.iter().enumerate() {
        assert_eq!(e.header.seq, i as u64);
        assert_eq!(e.payload, imu(i as u64));
    }
    assert!(
        recording.messages.len() as u64 >= before_last,
        "{} messages survived the kill, but {before_last} were written a second before it",
        recording.messages.len()
    );
    eprintln!(
        "kill -9: {} of {N} IMU samples readable ({} messages in all)",
        imus.len(),
        recording.messages.len()
    );

    // Restarted on the same --output, as a supervisor would: the killed
    // run's file is kept as it was, and the new run records beside it.
    let before = std::fs::read(&file).unwrap();
    let (mut logger, mut health) = start_logger(&session, &ep, &v, &file).await;
    assert!(
        within("logger subscribed again", imu_pub.wait_for_subscriber(T))
            .await
            .unwrap()
    );
    for i in N..N + 10 {
        within("put", imu_pub.put(&imu(i))).await.unwrap();
    }
    health_until(&mut health, "the restarted logger to write", |h| {
        h.published >= 10
    })
    .await;
    logger.signal("-TERM");
    assert!(logger.wait().await.success());
    assert_eq!(
        std::fs::read(&file).unwrap(),
        before,
        "the restart touched the old file"
    );
    let next = isfm_logger::read(&dir.path().join("killed.1.mcap")).expect("the restart's file");
    assert!(next.damage.is_none(), "{:?}", next.damage);
    let seqs: Vec<u64> = next
        .messages
        .iter()
        .filter(|m| m.schema == MessageKind::Imu.schema_name())
        .map(|m| isfm_proto::decode_header(&m.data).expect("header").0.seq)
        .collect();
    assert_eq!(seqs, (N..N + 10).collect::<Vec<_>>());
}

/// issue 6: malformed payloads on the imu topic are dropped, counted on
/// health by cause, and do not crash the logger; a SIGTERM then closes the
/// file properly with only the good messages in it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_imu_payloads_are_dropped_and_counted_on_health() {
    let _machine = crate::util::sharing_the_machine().await;
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("malformed.mcap");
    let (session, ep) = test_session().await;
    let v = vehicle("malformed");
    let (mut logger, mut health) = start_logger(&session, &ep, &v, &file).await;

    let mut imu_pub = within("publisher", TypedPublisher::new(&session, topics::imu(&v)))
        .await
        .unwrap();
    assert!(within("logger subscribed", imu_pub.wait_for_subscriber(T))
        .await
        .unwrap());
    let good = isfm_proto::encode(0, &imu(0)).unwrap();
    let mut trailing = good.clone();
    trailing.push(0);
    let mut truncated = good.clone();
    truncated.truncate(good.len() - 3);
    let mut future_version = good.clone();
    future_version[0] = 0x7f; // schema version 127 (a one-byte varint)
    let wrong_kind = isfm_proto::encode(0, &isfm_bus::HealthCounters::new("x").snapshot()).unwrap();
    let bad = [
        vec![],
        vec![0xff; 64],
        trailing,
        truncated,
        future_version,
        wrong_kind,
    ];
    for b in &bad {
        within("put", imu_pub.put_encoded(b.clone())).await.unwrap();
    }
    within("put", imu_pub.put(&imu(1))).await.unwrap();

    let h = health_until(&mut health, "every bad payload counted", |h| {
        h.invalid.iter().map(|c| c.count).sum::<u64>() >= bad.len() as u64
    })
    .await;
    assert_eq!(count(&h.invalid, "malformed_header"), 2, "{h:?}");
    assert_eq!(count(&h.invalid, "trailing_bytes"), 1, "{h:?}");
    assert_eq!(count(&h.invalid, "malformed_payload"), 1, "{h:?}");
    assert_eq!(count(&h.invalid, "schema_version"), 1, "{h:?}");
    assert_eq!(count(&h.invalid, "wrong_kind"), 1, "{h:?}");

    logger.signal("-TERM");
    let status = logger.wait().await;
    assert!(status.success(), "logger exited with {status} on SIGTERM");
    let recording = isfm_logger::read(&file).unwrap();
    assert!(recording.damage.is_none(), "{:?}", recording.damage);
    let imus: Vec<_> = recording
        .messages
        .iter()
        .filter(|m| m.key == topics::imu(&v))
        .collect();
    assert_eq!(imus.len(), 1, "only the good sample is recorded");
    assert_eq!(
        isfm_proto::decode::<ImuSample>(&imus[0].data)
            .unwrap()
            .payload,
        imu(1)
    );
}

/// issue 6: garbage on every topic of the vehicle is dropped and counted;
/// the logger stays up and stops cleanly.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_on_every_topic_is_counted_and_nothing_crashes() {
    let _machine = crate::util::sharing_the_machine().await;
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("garbage.mcap");
    let (session, ep) = test_session().await;
    let v = vehicle("garbage");
    let (mut logger, mut health) = start_logger(&session, &ep, &v, &file).await;
    let keys = [
        topics::imu(&v),
        topics::image(&v, 0),
        topics::features(&v, 1),
        topics::state(&v),
        topics::calibration(&v),
        topics::points(&v),
        topics::groundtruth(&v),
        topics::health(&v, "estimator"),
        topics::metrics(&v),
    ];
    for key in &keys {
        let p = within("publisher", isfm_bus::declare_publisher(&session, key))
            .await
            .unwrap();
        assert!(within("match", isfm_bus::wait_for_subscriber(&p, T))
            .await
            .unwrap());
        // A valid header of the wrong kind, then bytes that are no header.
        let wrong = isfm_proto::encode(0, &imu(0)).unwrap();
        let wrong = if key == &topics::imu(&v) {
            isfm_proto::encode(0, &isfm_bus::HealthCounters::new("x").snapshot()).unwrap()
        } else {
            wrong
        };
        within("put", p.put(wrong).into_future()).await.unwrap();
        within("put", p.put(vec![0xff; 16]).into_future())
            .await
            .unwrap();
    }
    let n = keys.len() as u64;
    let h = health_until(&mut health, "garbage on every topic counted", |h| {
        count(&h.invalid, "malformed_header") >= n && count(&h.invalid, "wrong_kind") >= n
    })
    .await;
    assert_eq!(count(&h.invalid, "malformed_header"), n, "{h:?}");
    assert_eq!(count(&h.invalid, "wrong_kind"), n, "{h:?}");
    logger.signal("-TERM");
    assert!(logger.wait().await.success());
    let recording = isfm_logger::read(&file).unwrap();
    assert!(recording.damage.is_none());
    assert!(
        recording
            .messages
            .iter()
            .all(|m| m.schema == MessageKind::Health.schema_name()),
        "only the logger's own health is recorded"
    );
}
