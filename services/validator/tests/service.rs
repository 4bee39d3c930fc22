//! The validator service on loopback: ground truth and states published
//! from another session come back as metrics.

mod common;

use isfm_bus::testing::free_endpoint;
use isfm_bus::{Shutdown, TypedPublisher, TypedSubscriber, ZenohArgs};
use isfm_proto::{Covariance, GroundTruth, Metrics, StateEstimate, VehicleId};
use isfm_validator::{RunningConfig, ValidatorConfig};
use nalgebra::{Isometry3, Translation3, UnitQuaternion};
use std::time::Duration;

fn world_from_body(t: f64) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(2.0 * t.cos(), 2.0 * t.sin(), 0.1 * t),
        UnitQuaternion::from_euler_angles(0.0, 0.0, t),
    )
}

fn ground_truth(stamp_ns: i64) -> GroundTruth {
    common::ground_truth(
        stamp_ns,
        &world_from_body(stamp_ns as f64 * 1e-9),
        [0.0, 0.0, -9.81],
    )
}

/// A state whose position is 1 cm off along the world z axis (after t = 0).
fn state(stamp_ns: i64) -> StateEstimate {
    let e_from_w = world_from_body(0.0).inverse();
    let mut est = e_from_w * world_from_body(stamp_ns as f64 * 1e-9);
    if stamp_ns > 0 {
        est.translation.vector.z += 0.01;
    }
    let gravity = e_from_w.rotation * nalgebra::Vector3::new(0.0, 0.0, -9.81);
    common::state(stamp_ns, &est, &gravity, Vec::new(), Covariance::default())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn publishes_metrics_for_state_and_ground_truth_on_the_bus() {
    let endpoint = free_endpoint().unwrap();
    let vehicle = VehicleId::new("test").unwrap();
    let validator_session = isfm_bus::open(&ZenohArgs::loopback_peer(
        std::slice::from_ref(&endpoint),
        &[],
    ))
    .await
    .unwrap();
    let session = isfm_bus::open(&ZenohArgs::loopback_peer(&[], &[endpoint]))
        .await
        .unwrap();
    let config = ValidatorConfig {
        vehicle: vehicle.clone(),
        running: RunningConfig::default(),
        period: Duration::from_millis(50),
    };
    let (stop, shutdown) = Shutdown::new();
    let service = tokio::spawn(async move {
        let report = isfm_validator::run(&validator_session, config, shutdown).await;
        validator_session.close().await.unwrap();
        report
    });

    let counters = isfm_bus::HealthCounters::new("test");
    let mut metrics =
        TypedSubscriber::<Metrics>::new(&session, isfm_proto::topics::metrics(&vehicle), &counters)
            .await
            .unwrap();
    let mut gt_pub =
        TypedPublisher::<GroundTruth>::new(&session, isfm_proto::topics::groundtruth(&vehicle))
            .await
            .unwrap();
    let mut state_pub =
        TypedPublisher::<StateEstimate>::new(&session, isfm_proto::topics::state(&vehicle))
            .await
            .unwrap();
    for p in [
        gt_pub.wait_for_subscriber(Duration::from_secs(10)).await,
        state_pub.wait_for_subscriber(Duration::from_secs(10)).await,
    ] {
        assert!(p.unwrap(), "the validator did not subscribe");
    }
    // 2 s: ground truth at 100 Hz, states at 50 Hz, states first.
    for k in 0..=100_i64 {
        state_pub.put(&state(k * 20_000_000)).await.unwrap();
        gt_pub.put(&ground_truth(k * 20_000_000)).await.unwrap();
        gt_pub
            .put(&ground_truth(k * 20_000_000 + 10_000_000))
            .await
            .unwrap();
    }

    let last = tokio::time::timeout(Duration::from_secs(20), async {
        loop {
            let m = metrics.recv().await.expect("metrics stream ended").payload;
            if m.pairs == 101 {
                return m;
            }
        }
    })
    .await
    .expect("no metrics with every pair within 20 s");
    stop.trigger();
    let report = tokio::time::timeout(Duration::from_secs(10), service)
        .await
        .expect("the validator did not stop")
        .unwrap()
        .unwrap();

    // 100 of the 101 states are 1 cm off, all in one direction: an SE(3)
    // alignment takes most of it out, the unaligned error is 1 cm.
    assert!(
        (last.position_error_m.unwrap() - 0.01).abs() < 1e-9,
        "{last:?}"
    );
    assert!(last.ate_rmse_m.unwrap() < 0.01, "{last:?}");
    assert!(last.gravity_dir_err_deg.unwrap() < 1e-9, "{last:?}");
    assert_eq!((last.nees_pos, last.calib_rot_err_deg), (None, None));
    assert_eq!(report.metrics.pairs, 101);
    assert_eq!(report.counters.unpaired_states, 0);
    assert_eq!(report.health.service, "validator");
    session.close().await.unwrap();
}
