//! `isfm router` as a separate process: clients that only know the router
//! reach each other through it.

use crate::util::{health_of, health_until, vehicle, within, Service, T};
use isfm_bus::testing::free_endpoint;
use isfm_bus::{Mode, TypedPublisher, ZenohArgs};
use isfm_proto::{topics, ImuSample, MessageKind};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn clients_meet_through_our_router() {
    let _machine = crate::util::sharing_the_machine().await;
    let router_ep = free_endpoint().unwrap();
    let mut router = Service::spawn(
        "router",
        &["router", "--listen", &router_ep, "--no-multicast-scouting"],
    );
    // A client's session opens only once its router answers; with a
    // connect timeout Zenoh retries until the router process is up, so
    // opening is the readiness check.
    let client = ZenohArgs {
        mode: Some(Mode::Client),
        connect: vec![router_ep.clone()],
        no_multicast_scouting: true,
        cfg: vec!["connect/timeout_ms:20000".to_owned()],
        ..ZenohArgs::default()
    };
    let session = within(
        "a client session through the router",
        isfm_bus::open(&client),
    )
    .await
    .expect("client session");

    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("via-router.mcap");
    let v = vehicle("router");
    let mut health = health_of(&session, &v, "logger").await;
    let mut logger = Service::start(
        "logger",
        &[
            "logger",
            "--mode",
            "client",
            "--output",
            file.to_str().unwrap(),
        ],
        &router_ep,
        &v,
    );
    health_until(
        &mut health,
        "the logger's health through the router",
        |_| true,
    )
    .await;

    let mut publisher = TypedPublisher::new(&session, topics::imu(&v))
        .await
        .unwrap();
    assert!(
        within("logger subscribed", publisher.wait_for_subscriber(T))
            .await
            .unwrap()
    );
    let sample = ImuSample {
        stamp_ns: 42,
        gyro_rad_s: [0.0; 3],
        accel_m_s2: [0.0, 0.0, 9.81],
    };
    publisher.put(&sample).await.unwrap();
    health_until(&mut health, "the sample written", |h| {
        h.received >= 1 && h.stamp_ns >= 42
    })
    .await;
    logger.signal("-TERM");
    assert!(logger.wait().await.success());
    router.signal("-TERM");
    assert!(router.wait().await.success(), "router exit on SIGTERM");

    let recording = isfm_logger::read(&file).unwrap();
    let imu: Vec<_> = recording
        .messages
        .iter()
        .filter(|m| m.schema == MessageKind::Imu.schema_name())
        .collect();
    assert_eq!(imu.len(), 1);
    assert_eq!(
        isfm_proto::decode::<ImuSample>(&imu[0].data)
            .unwrap()
            .payload,
        sample
    );
}
