//! Between processes over loopback: how long from publishing an IMU sample
//! to receiving the state the estimator computed from it (p50, p99), on
//! both state streams — `state/fast`, published as each sample arrives,
//! and the filter's in-order `state`, whose samples after a frame's
//! instant wait for that frame and its camera update — and how fast the
//! whole sim → estimator pipeline runs flat out (× real time).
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
use isfm_proto::{topics, Envelope, FeatureFrame, ImuSample, StateEstimate, VehicleId};
use isfm_sim::service::Stream;
use isfm_sim::{Scenario, SimConfig, SimOutput};
use std::collections::btree_map::Entry;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;
use std::sync::{Arc, Mutex};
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

/// The latencies of one run, sorted, per stream.
struct Latencies {
    fast: Vec<Duration>,
    /// Of the fast stream, the samples at a frame's instant.
    fast_at_frames: Vec<Duration>,
    filtered: Vec<Duration>,
    /// Of the filtered stream, the samples at a frame's instant.
    filtered_at_frames: Vec<Duration>,
}

/// Publishes `imu` (and `frames`) at real time and returns the latency of
/// every state.
async fn latency(
    session: &zenoh::Session,
    v: &VehicleId,
    imu: &[ImuSample],
    frames: &[FeatureFrame],
    filtered: bool,
) -> Latencies {
    // As a live source publishes: at a clock's pace, dropping for a
    // reader that stalls rather than waiting for it.
    let congestion = Pacing::Rate(1.0).congestion();
    let mut imu_pub =
        TypedPublisher::<ImuSample>::with_congestion(session, topics::imu(v), congestion)
            .await
            .expect("imu publisher");
    let mut frame_pubs: BTreeMap<u8, TypedPublisher<FeatureFrame>> = BTreeMap::new();
    for f in frames {
        if let Entry::Vacant(slot) = frame_pubs.entry(f.camera) {
            let p =
                TypedPublisher::with_congestion(session, topics::features(v, f.camera), congestion)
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
    // States are stamped on arrival in Zenoh's receive callback, so that
    // this process's own wake-ups are not part of the figure. Done with
    // the filtered state of the last sample (the fast one came before it)
    // or, without a filtered stream (the echo), with the last fast one.
    type Arrivals = Arc<Mutex<HashMap<i64, Instant>>>;
    let done = Arc::new(tokio::sync::Notify::new());
    let listen = |key: String, ends: bool| {
        let got: Arrivals = Arc::default();
        let (g, d) = (got.clone(), done.clone());
        let sub = isfm_bus::subscribe_callback(session, key, move |e: Envelope<StateEstimate>| {
            let now = Instant::now();
            let t = e.payload.stamp_ns;
            g.lock().expect("arrivals").entry(t).or_insert(now);
            if ends && t >= last {
                d.notify_one();
            }
        });
        (got, sub)
    };
    let (got, sub) = listen(topics::state(v), filtered);
    let _state_sub = sub.await.expect("state subscriber");
    let (got_fast, sub) = listen(topics::state_fast(v), !filtered);
    let _fast_sub = sub.await.expect("fast state subscriber");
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
    within("the last state", done.notified()).await;
    let got = got.lock().expect("arrivals").clone();
    let got_fast = got_fast.lock().expect("arrivals").clone();
    let of = |got: &HashMap<i64, Instant>, only: &dyn Fn(i64) -> bool| {
        let mut lat: Vec<Duration> = sent
            .iter()
            .filter(|(t, _)| only(**t))
            .filter_map(|(t, s)| got.get(t).map(|r| r.duration_since(*s)))
            .collect();
        lat.sort();
        lat
    };
    let frame_stamps: std::collections::HashSet<i64> = frames.iter().map(|f| f.stamp_ns).collect();
    Latencies {
        fast: of(&got_fast, &|_| true),
        fast_at_frames: of(&got_fast, &|t| frame_stamps.contains(&t)),
        filtered: of(&got, &|_| true),
        filtered_at_frames: of(&got, &|t| frame_stamps.contains(&t)),
    }
}

impl Latencies {
    fn report(&self, what: &str, samples: usize, frames: usize) {
        let at_frames = "  of which the samples at a frame's instant";
        report(&format!("{what}: state/fast"), &self.fast, samples);
        if frames > 0 {
            report(at_frames, &self.fast_at_frames, frames);
        }
        report(&format!("{what}: state"), &self.filtered, samples);
        if frames > 0 {
            report(at_frames, &self.filtered_at_frames, frames);
        }
    }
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

/// A state the size of the estimator's with one camera.
fn echo_state() -> StateEstimate {
    let dim = isfm_proto::state::cov_index::CAMERAS + 6;
    StateEstimate {
        stamp_ns: 0,
        world_from_body: isfm_proto::Pose::IDENTITY,
        velocity_world_m_s: [0.0; 3],
        angular_velocity_body_rad_s: [0.0; 3],
        acceleration_world_m_s2: [0.0; 3],
        gravity_world_m_s2: [0.0, 0.0, -9.81],
        gyro_bias_rad_s: [0.0; 3],
        accel_bias_m_s2: [0.0; 3],
        cameras: vec![isfm_proto::CameraExtrinsics {
            camera: 0,
            body_from_camera: isfm_proto::Pose::IDENTITY,
        }],
        time_offset_s: 0.0,
        time_offset_sigma_s: 0.0,
        covariance: isfm_proto::Covariance {
            dim: dim as u32,
            data: (0..dim * dim).map(|i| 1e-3 + i as f64 * 1e-9).collect(),
        },
        num_points: 40,
        flags: isfm_proto::StatusFlags::empty(),
    }
}

fn sim(duration_s: f64) -> SimOutput {
    isfm_sim::simulate(&SimConfig::new(Scenario::Generic, duration_s, 1)).expect("simulate")
}

fn main() {
    // `cargo bench` passes `--bench`; a filter argument selects nothing here.
    let rt = isfm_bus::runtime().expect("runtime");
    rt.block_on(async {
        let dir = tempfile::tempdir().expect("temp dir");

        let (session, ep) = test_session().await;

        // 0. The floor: a second session echoes each IMU sample at once as
        // a state of the estimator's size, from its receive callback.
        let s = sim(10.0);
        {
            let v = vehicle("bench-echo");
            let echo = isfm_bus::open(&isfm_bus::ZenohArgs::loopback_peer(
                &[],
                std::slice::from_ref(&ep),
            ))
            .await
            .expect("echo session");
            let publisher =
                isfm_bus::LatestPublisher::<StateEstimate>::new(&echo, topics::state_fast(&v))
                    .await
                    .expect("echo publisher");
            let reply = echo_state();
            let _sub = isfm_bus::subscribe_callback(
                &echo,
                topics::imu(&v),
                move |env: isfm_proto::Envelope<ImuSample>| {
                    let reply = StateEstimate {
                        stamp_ns: env.payload.stamp_ns,
                        ..reply.clone()
                    };
                    publisher.put(&reply).expect("echo put");
                },
            )
            .await
            .expect("echo subscriber");
            let lat = latency(&session, &v, &s.imu, &[], false).await;
            report(
                "Zenoh alone (an echo in a second session of this process)",
                &lat.fast,
                s.imu.len(),
            );
        }

        // 1. IMU only: the estimator without cameras.
        let v = vehicle("bench-imu");
        let _est = estimator(&session, &ep, &v, None).await;
        let lat = latency(&session, &v, &s.imu, &[], true).await;
        lat.report("IMU only, 200 Hz, real time", s.imu.len(), 0);
        drop(_est);

        // 2. IMU and features (generic scenario, 20 Hz), real time.
        let data = dir.path().join("generic");
        isfm_sim::write_dataset(&data, &s).expect("write dataset");
        let v = vehicle("bench-vi");
        let _est = estimator(&session, &ep, &v, Some(&data)).await;
        let lat = latency(&session, &v, &s.imu, &s.frames, true).await;
        lat.report(
            "IMU + features 20 Hz, real time",
            s.imu.len(),
            s.frames.len(),
        );
        drop(_est);

        // 2b. The same with a logger recording everything that stops
        // (SIGSTOP) 5 s in, for 20 s: the vehicle must not notice.
        let s30 = sim(30.0);
        let data30 = dir.path().join("generic30");
        isfm_sim::write_dataset(&data30, &s30).expect("write dataset");
        let v = vehicle("bench-stall");
        let _est = estimator(&session, &ep, &v, Some(&data30)).await;
        let mut logger_health = health_of(&session, &v, "logger").await;
        let rec = dir.path().join("stalled.mcap");
        let logger = Service::start(
            "logger",
            &["logger", "--output", rec.to_str().expect("utf-8 path")],
            &ep,
            &v,
        );
        health_until(&mut logger_health, "the logger recording", |h| {
            h.status.starts_with("recording")
        })
        .await;
        // The fault's own timing, not a synchronisation.
        let stall = tokio::spawn(async move {
            tokio::time::sleep(Duration::from_secs(5)).await;
            logger.signal("-STOP");
            tokio::time::sleep(Duration::from_secs(20)).await;
            logger.signal("-CONT");
            logger
        });
        let lat = latency(&session, &v, &s30.imu, &s30.frames, true).await;
        lat.report(
            "IMU + features 20 Hz, real time, logger stopped for 20 s",
            s30.imu.len(),
            s30.frames.len(),
        );
        let logger = stall.await.expect("stall task");
        let stopped = health_until(&mut logger_health, "the logger resumed", |h| {
            h.dropped.iter().any(|c| c.cause == "gap")
        })
        .await;
        println!("  the logger, resumed: {}", stopped.summary());
        drop(logger);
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
