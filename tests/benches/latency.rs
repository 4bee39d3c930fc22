//! Between processes over loopback: how long from publishing an IMU sample
//! to receiving the state the estimator computed from it (p50, p99), and
//! how fast the whole sim → estimator pipeline runs flat out (× real time).
//!
//! The estimator is the real `isfm estimator` process (release build);
//! this process publishes and listens on its own peer session:
//!
//! ```text
//! cargo build --release -p isfm
//! cargo bench -p isfm-tests --bench latency
//! ```
//!
//! Numbers on a shared 2-core machine move with the load: run it when the
//! machine is quiet and read p99 as an upper bound.

#[allow(dead_code)]
#[path = "../integration/util.rs"]
mod util;

use isfm_bus::{HealthCounters, Pacer, Pacing, Shutdown, TypedPublisher, TypedSubscriber};
use isfm_proto::{topics, FeatureFrame, ImuSample, StateEstimate, VehicleId};
use isfm_sim::service::Stream;
use isfm_sim::{Scenario, SimConfig, SimOutput};
use std::collections::btree_map::Entry;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::time::{Duration, Instant};
use util::{health_of, health_until, test_session, vehicle, within, Service};

/// Starts `isfm estimator` (with the dataset's calibration, or none: then
/// inertial only) and waits until it listens.
async fn estimator(
    session: &zenoh::Session,
    ep: &str,
    v: &VehicleId,
    dataset: Option<&Path>,
) -> Service {
    let mut health = health_of(session, v, "estimator").await;
    let mut args = vec!["estimator".to_owned()];
    if let Some(d) = dataset {
        args.extend(["--dataset".to_owned(), d.display().to_string()]);
    }
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let est = Service::start("estimator", &args, ep, v);
    health_until(&mut health, "the estimator's first health", |_| true).await;
    est
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted.get(i).copied().unwrap_or_default()
}

/// Publishes `imu` (and `frames`) at real time and returns the latency of
/// every state.
async fn latency(
    session: &zenoh::Session,
    v: &VehicleId,
    imu: &[ImuSample],
    frames: &[FeatureFrame],
) -> Vec<Duration> {
    let counters = HealthCounters::new("bench");
    let mut states = TypedSubscriber::<StateEstimate>::new(session, topics::state(v), &counters)
        .await
        .expect("state subscriber");
    let mut imu_pub = TypedPublisher::<ImuSample>::new(session, topics::imu(v))
        .await
        .expect("imu publisher");
    let mut frame_pubs: BTreeMap<u8, TypedPublisher<FeatureFrame>> = BTreeMap::new();
    for f in frames {
        if let Entry::Vacant(slot) = frame_pubs.entry(f.camera) {
            let p = TypedPublisher::new(session, topics::features(v, f.camera))
                .await
                .expect("features publisher");
            slot.insert(p);
        }
    }
    assert!(
        within("estimator subscribed", imu_pub.wait_for_subscriber(util::T))
            .await
            .expect("matching")
    );
    let last = imu.last().map_or(0, |m| m.stamp_ns);
    // Ends with the state of the last sample (or the session).
    let receiver = tokio::spawn(async move {
        let mut got: HashMap<i64, Instant> = HashMap::new();
        while let Some(s) = states.recv().await {
            got.insert(s.payload.stamp_ns, Instant::now());
            if s.payload.stamp_ns >= last {
                break;
            }
        }
        got
    });
    let (_never, mut shutdown) = Shutdown::new();
    let mut pacer = Pacer::new(Pacing::Rate(1.0));
    let mut sent: HashMap<i64, Instant> = HashMap::new();
    let (mut i, mut j) = (0, 0);
    while i < imu.len() || j < frames.len() {
        let take_imu = match (imu.get(i), frames.get(j)) {
            (Some(a), Some(b)) => a.stamp_ns <= b.stamp_ns,
            (Some(_), None) => true,
            _ => false,
        };
        if take_imu {
            pacer.wait(imu[i].stamp_ns, &mut shutdown).await;
            sent.insert(imu[i].stamp_ns, Instant::now());
            imu_pub.put(&imu[i]).await.expect("put");
            i += 1;
        } else {
            pacer.wait(frames[j].stamp_ns, &mut shutdown).await;
            let p = frame_pubs.get_mut(&frames[j].camera).expect("publisher");
            p.put(&frames[j]).await.expect("put");
            j += 1;
        }
    }
    let got = within("the last state", receiver)
        .await
        .expect("receiver task");
    let mut lat: Vec<Duration> = sent
        .iter()
        .filter_map(|(t, s)| got.get(t).map(|r| r.duration_since(*s)))
        .collect();
    lat.sort();
    lat
}

fn report(what: &str, lat: &[Duration], expected: usize) {
    println!(
        "{what}: {} of {expected} states, latency p50 {:.3} ms, p99 {:.3} ms, max {:.3} ms",
        lat.len(),
        percentile(lat, 0.5).as_secs_f64() * 1e3,
        percentile(lat, 0.99).as_secs_f64() * 1e3,
        lat.last().copied().unwrap_or_default().as_secs_f64() * 1e3,
    );
}

fn sim(duration_s: f64) -> SimOutput {
    isfm_sim::simulate(&SimConfig::new(Scenario::Generic, duration_s, 1)).expect("simulate")
}

fn main() {
    // `cargo bench` passes `--bench`; a filter argument selects nothing here.
    let rt = isfm_bus::runtime().expect("runtime");
    rt.block_on(async {
        let dir = tempfile::tempdir().expect("temp dir");

        // 1. IMU only: the estimator without cameras.
        let (session, ep) = test_session().await;
        let v = vehicle("bench-imu");
        let _est = estimator(&session, &ep, &v, None).await;
        let s = sim(10.0);
        let lat = latency(&session, &v, &s.imu, &[]).await;
        report("IMU only, 200 Hz, real time", &lat, s.imu.len());
        drop(_est);

        // 2. IMU and features (generic scenario, 20 Hz), real time.
        let data = dir.path().join("generic");
        isfm_sim::write_dataset(&data, &s).expect("write dataset");
        let v = vehicle("bench-vi");
        let _est = estimator(&session, &ep, &v, Some(&data)).await;
        let lat = latency(&session, &v, &s.imu, &s.frames).await;
        report("IMU + features, real time", &lat, s.imu.len());
        drop(_est);

        // 3. Throughput: 60 s of the generic scenario, flat out.
        let s = sim(60.0);
        let data = dir.path().join("generic60");
        isfm_sim::write_dataset(&data, &s).expect("write dataset");
        let v = vehicle("bench-flat");
        let _est = estimator(&session, &ep, &v, Some(&data)).await;
        let counters = HealthCounters::new("bench");
        let mut states =
            TypedSubscriber::<StateEstimate>::new(&session, topics::state(&v), &counters)
                .await
                .expect("subscriber");
        let last = s.imu.last().map_or(0, |m| m.stamp_ns);
        let started = Instant::now();
        let publisher = {
            let (session, s, v) = (session.clone(), s.clone(), v.clone());
            tokio::spawn(async move {
                let mut cfg = isfm_sim::service::PublishConfig::flat_out(v);
                // Nobody here listens to ground truth: waiting for a
                // subscriber to it would only add its timeout to the run.
                cfg.streams = vec![Stream::Imu, Stream::Features];
                isfm_sim::service::publish(&session, &s, cfg, Shutdown::never()).await
            })
        };
        let mut n = 0usize;
        let wait = Duration::from_secs(600);
        let done = tokio::time::timeout(wait, async {
            while let Some(st) = states.recv().await {
                n += 1;
                if st.payload.stamp_ns >= last {
                    break;
                }
            }
        })
        .await;
        let wall = started.elapsed();
        assert!(done.is_ok(), "flat-out run did not finish in {wait:?}");
        let published = publisher.await.expect("join").expect("publish");
        println!(
            "throughput: 60 s generic (IMU 200 Hz + features 20 Hz) flat out: \
             {n} states of {} IMU samples in {:.2} s wall = {:.1}× real time",
            published.imu,
            wall.as_secs_f64(),
            60.0 / wall.as_secs_f64()
        );
    });
}
