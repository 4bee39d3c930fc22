//! `isfm router` as a separate process: clients that only know the router
//! reach each other through it.

use crate::util::{health_of, health_until, vehicle, within, Service, T};
use isfm_bus::testing::free_endpoint;
use isfm_bus::{Mode, TypedPublisher, ZenohArgs};
use isfm_proto::{topics, ImuSample, MessageKind};

/// A client of the router at `ep`. A client's session opens only once its
/// router answers; with a connect timeout Zenoh retries until the router
/// process is up, so opening is the readiness check.
fn client_of(ep: &str) -> ZenohArgs {
    ZenohArgs {
        mode: Some(Mode::Client),
        connect: vec![ep.to_owned()],
        no_multicast_scouting: true,
        cfg: vec!["connect/timeout_ms:20000".to_owned()],
        ..ZenohArgs::default()
    }
}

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
    let client = client_of(&router_ep);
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

/// issue 26: the router killed with SIGKILL and started again while a
/// paced source and the estimator talk through it. The clients reconnect
/// by themselves; the estimator counts what was lost as `gap`, starts its
/// motion over after the gap (`input_gap`) and does not diverge.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_router_restart_is_a_gap_the_estimator_rides_out() {
    // Real time: alone, so that the pace is the pace.
    let _machine = crate::util::alone_on_the_machine().await;
    let router_ep = free_endpoint().unwrap();
    let router_args = [
        "router",
        "--listen",
        router_ep.as_str(),
        "--no-multicast-scouting",
    ];
    let mut router = Service::spawn("router", &router_args);
    let client = client_of(&router_ep);
    let session = within("a client session", isfm_bus::open(&client))
        .await
        .expect("client session");
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("sim");
    crate::util::write_dataset(&data, "14", "11").await;
    let v = vehicle("router-restart");
    let counters = isfm_bus::HealthCounters::new("test");
    let mut states = isfm_bus::TypedSubscriber::<isfm_proto::StateEstimate>::new(
        &session,
        topics::state(&v),
        &counters,
    )
    .await
    .unwrap();
    let mut health = health_of(&session, &v, "estimator").await;
    let est = crate::util::start_estimator_with(
        &session,
        &router_ep,
        &v,
        &data,
        &["--mode", "client", "--no-fast-state"],
    )
    .await;
    let mut sim = crate::util::publish_sim(
        &router_ep,
        &v,
        "14",
        "11",
        &["--mode", "client", "--only", "imu", "--only", "features"],
    );
    // Five seconds of estimates through the router, then the router dies.
    let first = within("the first state", states.recv())
        .await
        .expect("open")
        .payload;
    within("a state 5 s in", async {
        while let Some(s) = states.recv().await {
            if s.payload.stamp_ns >= 5_000_000_000 {
                break;
            }
        }
    })
    .await;
    router.signal("-KILL");
    assert!(!router.wait().await.success());
    // The outage's own length, not a synchronisation.
    tokio::time::sleep(std::time::Duration::from_secs(2)).await;
    let mut router = Service::spawn("router", &router_args);
    assert!(sim.wait().await.success(), "the sim did not finish");
    let last_stamp = 14_000_000_000;
    // The outage as the estimator lived it: the longest stretch without
    // a state.
    let (last, outage_s) = within("the last state", async {
        let mut prev = 5_000_000_000;
        let mut longest = 0i64;
        loop {
            let s = states.recv().await.expect("open").payload;
            longest = longest.max(s.stamp_ns - prev);
            prev = s.stamp_ns;
            if s.stamp_ns >= last_stamp {
                return (s, longest as f64 * 1e-9);
            }
        }
    })
    .await;
    est.signal("-INT");
    let h = health_until(&mut health, "the estimator's last health", |h| {
        h.status.starts_with("stopped")
    })
    .await;
    let count = |cause: &str| {
        h.dropped
            .iter()
            .find(|c| c.cause == cause)
            .map_or(0, |c| c.count)
    };
    assert!(count("gap") > 100, "the outage's loss not counted: {h:?}");
    assert_eq!(count("input_gap"), 1, "{h:?}");
    // Against the simulation's truth, in the estimator's world.
    let sim_out = isfm_sim::simulate(&isfm_sim::SimConfig::new(
        isfm_sim::Scenario::Generic,
        14.0,
        11,
    ))
    .expect("simulate");
    let truth_at = |t: i64| {
        sim_out
            .groundtruth
            .iter()
            .min_by_key(|g| (g.stamp_ns - t).abs())
            .and_then(|g| g.world_from_body.to_nalgebra())
            .expect("ground truth")
    };
    let moved = truth_at(first.stamp_ns).inverse() * truth_at(last.stamp_ns);
    let est_pose = last.world_from_body.to_nalgebra().expect("finite pose");
    let err = (est_pose.translation.vector - moved.translation.vector).norm();
    let speed = nalgebra::Vector3::from(last.velocity_world_m_s).norm();
    eprintln!(
        "router restart: {outage_s:.2} s without a state, final position {err:.2} m off, \
         speed {speed:.2} m/s, {}",
        h.summary()
    );
    // Across the outage the pose is a guess of the distance the body went
    // in it (the generic motion stays under 2 m/s); propagated across,
    // the same gap ends hundreds of metres off.
    assert!(
        err < 1.0 + 2.0 * outage_s && speed < 5.0,
        "diverged: {err} m, {speed} m/s after {outage_s} s"
    );
    router.signal("-TERM");
    let _ = router.wait().await;
}
