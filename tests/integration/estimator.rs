//! `isfm sim --publish` → `isfm estimator`, separate processes: the state
//! follows the ground truth, nothing is lost flat out, and the estimator
//! rides out the death of its feature source.

use crate::util::{
    ground_truth_poses, health_until, pose, publish_sim, start_estimator, test_session, vehicle,
    within, write_dataset, Service, WARM_UP,
};
use isfm_bus::{HealthCounters, TypedSubscriber};
use isfm_proto::state::cov_index;
use isfm_proto::{topics, FeatureFrame, GroundTruth, StateEstimate, StatusFlags};
use nalgebra::Isometry3;
use std::collections::HashMap;

/// The next state for which `want` holds.
async fn next(
    states: &mut TypedSubscriber<StateEstimate>,
    what: &str,
    want: impl Fn(&StateEstimate) -> bool,
) -> StateEstimate {
    within(what, async {
        loop {
            let s = states.recv().await.expect("session open").payload;
            if want(&s) {
                return s;
            }
        }
    })
    .await
}

/// issue 6: a short simulated run end to end, checked against ground truth.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulated_run_through_the_estimator_follows_ground_truth() {
    let _machine = crate::util::sharing_the_machine().await;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("sim");
    write_dataset(&data, "8", "3").await;
    let (session, ep) = test_session().await;
    let v = vehicle("sim-est");
    let counters = HealthCounters::new("test");
    let mut states = TypedSubscriber::<StateEstimate>::new(&session, topics::state(&v), &counters)
        .await
        .unwrap();
    let mut truth =
        TypedSubscriber::<GroundTruth>::new(&session, topics::groundtruth(&v), &counters)
            .await
            .unwrap();
    let _est = start_estimator(&session, &ep, &v, &data).await;
    let mut sim = publish_sim(&ep, &v, "8", "3", &["--flat-out"]);
    // Ground truth comes at every IMU sample, and the estimator publishes a
    // state after each: flat out, both streams must be complete.
    let mut gt: HashMap<i64, Isometry3<f64>> = HashMap::new();
    let mut est: Vec<StateEstimate> = Vec::new();
    // 8 s at 200 Hz, both ends included.
    const SAMPLES: usize = 8 * 200 + 1;
    within("every state and ground truth", async {
        while gt.len() < SAMPLES || est.len() < SAMPLES - WARM_UP {
            tokio::select! {
                s = states.recv() => est.push(s.expect("session open").payload),
                g = truth.recv() => {
                    let g = g.expect("session open").payload;
                    gt.insert(g.stamp_ns, pose(&g.world_from_body));
                }
            }
        }
    })
    .await;
    assert!(sim.wait().await.success());
    assert_eq!(est.len(), SAMPLES - WARM_UP, "states lost or duplicated");
    assert!(
        est.windows(2).all(|w| w[0].stamp_ns < w[1].stamp_ns),
        "states out of order"
    );
    // The estimator's world is the IMU frame at its first sample.
    let first = est.first().unwrap();
    let est_from_gt = gt[&first.stamp_ns].inverse();
    let mut sq = 0.0;
    let mut worst: f64 = 0.0;
    for s in &est {
        let t = est_from_gt * gt[&s.stamp_ns];
        let e = (pose(&s.world_from_body).translation.vector - t.translation.vector).norm();
        sq += e * e;
        worst = worst.max(e);
    }
    let rms = (sq / est.len() as f64).sqrt();
    eprintln!("sim → estimator: position error RMS {rms:.3} m, worst {worst:.3} m");
    assert!(rms < 0.25, "position RMS {rms} m");
    let last = est.last().unwrap();
    assert!(
        !last.flags.contains(StatusFlags::VISION_LOST),
        "vision lost at the end: {:?}",
        last.flags.names()
    );
    assert!(last.num_points > 0);
}

/// issue 6: at real time, `state/fast` carries a state for (nearly) every
/// IMU sample, in order, flagged predicted unless the filter was there
/// first, and within millimetres of the filter's own state of the same
/// stamp, with a σ that covers the difference.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_fast_state_runs_ahead_of_the_filter_and_agrees_with_it() {
    let _machine = crate::util::alone_on_the_machine().await;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("sim");
    write_dataset(&data, "4", "6").await;
    let (session, ep) = test_session().await;
    let v = vehicle("fast-state");
    let counters = HealthCounters::new("test");
    let mut states = TypedSubscriber::<StateEstimate>::new(&session, topics::state(&v), &counters)
        .await
        .unwrap();
    let mut fast =
        TypedSubscriber::<StateEstimate>::new(&session, topics::state_fast(&v), &counters)
            .await
            .unwrap();
    let _est = start_estimator(&session, &ep, &v, &data).await;
    let mut sim = publish_sim(&ep, &v, "4", "6", &["--only", "imu", "--only", "features"]);
    const SAMPLES: usize = 4 * 200 + 1;
    let mut filtered: HashMap<i64, StateEstimate> = HashMap::new();
    let mut predicted: Vec<StateEstimate> = Vec::new();
    let last_ns = 4_000_000_000;
    within("every filtered state", async {
        while filtered.len() < SAMPLES - WARM_UP {
            tokio::select! {
                s = states.recv() => {
                    let s = s.expect("session open").payload;
                    filtered.insert(s.stamp_ns, s);
                }
                s = fast.recv() => predicted.push(s.expect("session open").payload),
            }
        }
        // The fast state of the last sample was sent before the filtered
        // one; it may still be on its way.
        while predicted.last().is_none_or(|p| p.stamp_ns < last_ns) {
            predicted.push(fast.recv().await.expect("session open").payload);
        }
    })
    .await;
    assert!(sim.wait().await.success());
    // Paced at real time nothing is dropped; the samples before the
    // filter's start have no filtered state to start from, nor the few
    // that come while the filter catches up through its window.
    assert!(
        predicted.len() >= SAMPLES - WARM_UP - 20,
        "{} fast states of {SAMPLES}",
        predicted.len()
    );
    assert!(
        predicted.windows(2).all(|w| w[0].stamp_ns < w[1].stamp_ns),
        "fast states out of order or repeated"
    );
    let ahead = predicted
        .iter()
        .filter(|p| p.flags.contains(StatusFlags::PREDICTED))
        .count();
    let (mut worst_m, mut worst_sigmas) = (0.0f64, 0.0f64);
    for p in &predicted {
        let f = &filtered[&p.stamp_ns];
        let d = (pose(&p.world_from_body).translation.vector
            - pose(&f.world_from_body).translation.vector)
            .norm();
        let var: f64 = (0..3)
            .map(|i| {
                let k = cov_index::POSITION + i;
                p.covariance.get(k, k).unwrap_or(f64::NAN)
            })
            .sum();
        // The first second is the filter's start, when a frame moves
        // the state most: there only the σ must cover it.
        if p.stamp_ns >= 1_000_000_000 {
            worst_m = worst_m.max(d);
        }
        worst_sigmas = worst_sigmas.max(d / var.sqrt());
    }
    eprintln!(
        "state/fast: {} states, {ahead} ahead of the filter; worst {worst_m:.4} m after 1 s, worst {worst_sigmas:.2} σ",
        predicted.len()
    );
    // Each frame's tracking and camera update put the filter behind the
    // IMU by a sample or more, at least at every frame.
    assert!(ahead >= 4 * 20, "only {ahead} predictions");
    assert!(worst_m < 0.01, "a fast state {worst_m} m from the filter's");
    assert!(
        worst_sigmas < 3.0,
        "a fast state {worst_sigmas} σ from the filter's"
    );
}

/// issue 6: kill -9 the feature source mid-run; the estimator keeps
/// publishing, flagged inertial only, and recovers when features return.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn estimator_survives_the_feature_source_being_killed() {
    let _machine = crate::util::sharing_the_machine().await;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("sim");
    write_dataset(&data, "40", "4").await;
    let (session, ep) = test_session().await;
    let v = vehicle("kill-features");
    let counters = HealthCounters::new("test");
    let mut states = TypedSubscriber::<StateEstimate>::new(&session, topics::state(&v), &counters)
        .await
        .unwrap();
    let _est = start_estimator(&session, &ep, &v, &data).await;
    let args = |only: &str, extra: &[&str]| -> Vec<String> {
        let mut a = vec![
            "sim",
            "--quiet",
            "--duration",
            "40",
            "--seed",
            "4",
            "--publish",
        ];
        a.extend(["--only", only]);
        a.extend(extra);
        a.into_iter().map(str::to_owned).collect()
    };
    let feature_args = args("features", &["--follow-imu"]);
    let feature_args: Vec<&str> = feature_args.iter().map(String::as_str).collect();
    // Features first: they follow the IMU on the bus, so they wait for it.
    let mut features = Service::start("features", &feature_args, &ep, &v);
    // At the IMU's own pace: twice as fast, the 40 s of IMU lasted 20 s of
    // wall time, little slack on a loaded machine for the restarted
    // feature source to come up before the IMU (its clock) ends.
    let imu_args = args("imu", &["--rate", "1", "--wait-for-subscriber", "20"]);
    let imu_args: Vec<&str> = imu_args.iter().map(String::as_str).collect();
    let _imu = Service::start("imu", &imu_args, &ep, &v);

    let lost = |s: &StateEstimate| s.flags.contains(StatusFlags::VISION_LOST);
    let seeing = next(&mut states, "a state with vision", |s| {
        !s.flags.contains(StatusFlags::VISION_LOST) && s.num_points > 0
    })
    .await;

    features.signal("-KILL");
    features.wait().await;
    let blind = next(&mut states, "a state flagged vision lost", lost).await;
    assert!(blind.stamp_ns > seeing.stamp_ns);
    assert!(blind.flags.contains(StatusFlags::INERTIAL_ONLY));
    // It keeps publishing, at IMU rate, while blind.
    let mut stamps = vec![blind.stamp_ns];
    while stamps.len() < 100 {
        let s = next(&mut states, "states while blind", |_| true).await;
        stamps.push(s.stamp_ns);
    }
    let span_s = (stamps[99] - stamps[0]) as f64 * 1e-9;
    assert!(
        (0.4..0.6).contains(&span_s),
        "100 states over {span_s} s of sensor time: not at IMU rate"
    );

    let mut features = Service::start("features", &feature_args, &ep, &v);
    let back = next(&mut states, "a state with vision again", |s| {
        !s.flags.contains(StatusFlags::VISION_LOST)
    })
    .await;
    assert!(back.stamp_ns > stamps[99]);
    features.signal("-KILL");
    features.wait().await;
}

/// issue 4 and 6: started with an identity calibration prior, the
/// estimator service finds the camera rotation by hand-eye from what it
/// has received, then converges, and still publishes a state for every
/// IMU sample.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn estimator_service_calibrates_from_an_identity_prior() {
    let _machine = crate::util::sharing_the_machine().await;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("sim");
    write_dataset(&data, "20", "6").await;
    let reference = isfm_dataset::euroc::Dataset::open(&data)
        .expect("the written dataset opens")
        .cameras[0]
        .1
        .body_from_camera;
    let (session, ep) = test_session().await;
    let v = vehicle("handeye");
    let counters = HealthCounters::new("test");
    let mut states = TypedSubscriber::<StateEstimate>::new(&session, topics::state(&v), &counters)
        .await
        .unwrap();
    let mut health = crate::util::health_of(&session, &v, "estimator").await;
    let ds = data.to_str().expect("utf-8 temp path");
    let _est = Service::start(
        "estimator",
        &["estimator", "--dataset", ds, "--calib-prior", "identity"],
        &ep,
        &v,
    );
    crate::util::health_until(&mut health, "the estimator's first health", |_| true).await;
    let mut sim = publish_sim(
        &ep,
        &v,
        "20",
        "6",
        &["--only", "imu", "--only", "features", "--flat-out"],
    );
    const SAMPLES: usize = 20 * 200 + 1;
    let mut est: Vec<StateEstimate> = Vec::with_capacity(SAMPLES);
    within("every state", async {
        while est.len() < SAMPLES - WARM_UP {
            est.push(states.recv().await.expect("session open").payload);
        }
    })
    .await;
    assert!(sim.wait().await.success());
    assert!(
        est.windows(2).all(|w| w[0].stamp_ns < w[1].stamp_ns),
        "states out of order or repeated"
    );
    let last = est.last().unwrap();
    let cam = last.cameras.first().expect("a camera in the state");
    let got = cam.body_from_camera.to_nalgebra().expect("finite mounting");
    let rot_err = got.rotation.angle_to(&reference.rotation).to_degrees();
    let trans_err = (got.translation.vector - reference.translation.vector).norm();
    eprintln!(
        "identity prior through the service: rotation {rot_err:.3}°, translation {trans_err:.4} m"
    );
    // From 90° off: hand-eye gets within a degree, the filter the rest.
    assert!(rot_err < 0.3, "mounting rotation {rot_err}° off");
    assert!(trans_err < 0.02, "mounting translation {trans_err} m off");
}

/// issue 4 and 6: a pause in the input (here 0.5 s of wall time, at a
/// frame's instant 4 s into the run) lets the estimator's idle timer
/// release everything it holds, but must not end the hand-eye warm-up: the rotation is still
/// found once enough has come, and the run converges from an identity
/// prior as without the pause.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_pause_in_the_input_does_not_end_the_hand_eye_warm_up() {
    let _machine = crate::util::sharing_the_machine().await;
    let mut t = hand_fed(
        "handeye-pause",
        20.0,
        6,
        &["--calib-prior", "identity", "--no-fast-state"],
    )
    .await;
    let reference = t.sim.cameras[0].body_from_camera;
    const PAUSE_AT_NS: i64 = 4_000_000_000;
    let mut paused = false;
    let mut f = t.sim.frames.iter().peekable();
    for s in &t.sim.imu {
        // As a real source: the IMU sample of a frame's instant before the
        // frame (a sample after a released frame of its stamp is late).
        while let Some(fr) = f.next_if(|fr| fr.stamp_ns < s.stamp_ns) {
            t.frames.put(fr).await.unwrap();
        }
        t.imu.put(s).await.unwrap();
        if !paused && s.stamp_ns >= PAUSE_AT_NS {
            // The input itself, not a synchronisation: a source that
            // stalls right after a frame's instant, while the estimator
            // holds that sample for the frame.
            tokio::time::sleep(std::time::Duration::from_millis(500)).await;
            paused = true;
        }
    }
    for fr in f {
        t.frames.put(fr).await.unwrap();
    }
    let samples = t.sim.imu.len() - WARM_UP;
    let mut est: Vec<StateEstimate> = Vec::with_capacity(samples);
    within("every state", async {
        while est.len() < samples {
            est.push(t.states.recv().await.expect("session open").payload);
        }
    })
    .await;
    let got = est
        .last()
        .and_then(|s| s.cameras.first())
        .expect("a camera in the state")
        .body_from_camera
        .to_nalgebra()
        .expect("finite mounting");
    let rot_err = got.rotation.angle_to(&reference.rotation).to_degrees();
    eprintln!("identity prior with a pause: rotation {rot_err:.3}°");
    assert!(rot_err < 0.3, "mounting rotation {rot_err}° off");
}

/// A simulation written as a dataset (the estimator's calibration), a
/// session, the estimator started on it with `args`, and publishers of IMU
/// and camera 0's features that it subscribes to: for tests that feed the
/// estimator by hand.
struct HandFed {
    _dir: tempfile::TempDir,
    sim: isfm_sim::SimOutput,
    /// Held open: the publishers and subscribers live on it.
    session: zenoh::Session,
    ep: String,
    v: isfm_proto::VehicleId,
    data: std::path::PathBuf,
    states: TypedSubscriber<StateEstimate>,
    health: TypedSubscriber<isfm_proto::Health>,
    est: Service,
    imu: isfm_bus::TypedPublisher<isfm_proto::ImuSample>,
    frames: isfm_bus::TypedPublisher<isfm_proto::FeatureFrame>,
}

async fn hand_fed(name: &str, duration_s: f64, seed: u64, args: &[&str]) -> HandFed {
    use isfm_bus::TypedPublisher;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("sim");
    let sim = isfm_sim::simulate(&isfm_sim::SimConfig::new(
        isfm_sim::Scenario::Generic,
        duration_s,
        seed,
    ))
    .expect("simulate");
    isfm_sim::write_dataset(&data, &sim).expect("write dataset");
    let (session, ep) = test_session().await;
    let v = vehicle(name);
    let counters = HealthCounters::new("test");
    let states = TypedSubscriber::<StateEstimate>::new(&session, topics::state(&v), &counters)
        .await
        .unwrap();
    let health = crate::util::health_of(&session, &v, "estimator").await;
    let est = crate::util::start_estimator_with(&session, &ep, &v, &data, args).await;
    let imu = TypedPublisher::new(&session, topics::imu(&v))
        .await
        .unwrap();
    let frames = TypedPublisher::new(&session, topics::features(&v, 0))
        .await
        .unwrap();
    for (what, ready) in [
        ("IMU", imu.wait_for_subscriber(crate::util::T).await),
        ("features", frames.wait_for_subscriber(crate::util::T).await),
    ] {
        assert!(ready.unwrap(), "the estimator's {what} subscription");
    }
    HandFed {
        _dir: dir,
        sim,
        session,
        ep,
        v,
        data,
        states,
        health,
        est,
        imu,
        frames,
    }
}

impl HandFed {
    /// How far the state `last` is from the truth, in the estimator's
    /// world (the IMU frame at its first state `first`), m.
    fn position_error(&self, first: &StateEstimate, last: &StateEstimate) -> f64 {
        let truth_at = |t: i64| {
            self.sim
                .groundtruth
                .iter()
                .min_by_key(|g| (g.stamp_ns - t).abs())
                .map(|g| pose(&g.world_from_body))
                .expect("ground truth")
        };
        let moved = truth_at(first.stamp_ns).inverse() * truth_at(last.stamp_ns);
        (pose(&last.world_from_body).translation.vector - moved.translation.vector).norm()
    }

    /// Publishes the simulation's IMU samples and camera 0's frames whose
    /// stamps `keep` says, as a real source does: the sample of a frame's
    /// instant before the frame.
    async fn feed(&mut self, keep: impl Fn(i64) -> bool) {
        self.feed_altered(keep, |_| {}).await;
    }

    /// [`HandFed::feed`], with every IMU sample altered by `alter` first.
    async fn feed_altered(
        &mut self,
        keep: impl Fn(i64) -> bool,
        alter: impl Fn(&mut isfm_proto::ImuSample),
    ) {
        let HandFed {
            sim, imu, frames, ..
        } = self;
        let mut f = sim.frames.iter().filter(|fr| keep(fr.stamp_ns)).peekable();
        for s in sim.imu.iter().filter(|s| keep(s.stamp_ns)) {
            while let Some(fr) = f.next_if(|fr| fr.stamp_ns < s.stamp_ns) {
                frames.put(fr).await.unwrap();
            }
            let mut s = *s;
            alter(&mut s);
            imu.put(&s).await.unwrap();
        }
        for fr in f {
            frames.put(fr).await.unwrap();
        }
    }

    /// Waits for the first state and for the state of the last sample,
    /// showing `watch` every state until then; returns the last and how
    /// far it is from the truth, m.
    async fn run_to_the_end(&mut self, watch: impl Fn(&StateEstimate)) -> (StateEstimate, f64) {
        let last_stamp = self.sim.imu.last().map_or(0, |s| s.stamp_ns);
        let first = next(&mut self.states, "the first state", |_| true).await;
        let last = next(&mut self.states, "the last state", |s| {
            watch(s);
            s.stamp_ns == last_stamp
        })
        .await;
        let err = self.position_error(&first, &last);
        (last, err)
    }

    /// Stops the estimator and returns its last health.
    async fn stop(&mut self) -> isfm_proto::Health {
        self.est.signal("-INT");
        health_until(&mut self.health, "the estimator's last health", |h| {
            h.status.starts_with("stopped")
        })
        .await
    }
}

/// How many of `cause` a health list counts.
fn count(list: &[isfm_proto::CauseCount], cause: &str) -> u64 {
    list.iter()
        .find(|c| c.cause == cause)
        .map_or(0, |c| c.count)
}

/// issue 26: stamps far from the stream's clock are refused and counted,
/// not propagated to (a state hundreds of km off) or restarted from.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stamps_far_from_the_clock_are_refused_and_counted() {
    let _machine = crate::util::sharing_the_machine().await;
    let mut t = hand_fed("hostile-stamps", 6.0, 8, &["--no-fast-state"]).await;
    const FAR_NS: i64 = 1_000_000_000_000;
    let mut f = t.sim.frames.iter().peekable();
    for (i, s) in t.sim.imu.iter().enumerate() {
        while let Some(fr) = f.next_if(|fr| fr.stamp_ns < s.stamp_ns) {
            t.frames.put(fr).await.unwrap();
        }
        t.imu.put(s).await.unwrap();
        // One sample 1000 s ahead, one 3 s back (enough to start the
        // filter over, were it believed), one frame 1000 s ahead.
        match i {
            400 | 1000 => {
                let mut bad = *s;
                bad.stamp_ns += if i == 400 { FAR_NS } else { -3_000_000_000 };
                t.imu.put(&bad).await.unwrap();
            }
            600 => {
                let mut bad = t.sim.frames[0].clone();
                bad.stamp_ns = s.stamp_ns + FAR_NS;
                t.frames.put(&bad).await.unwrap();
            }
            _ => {}
        }
    }
    for fr in f {
        t.frames.put(fr).await.unwrap();
    }
    let (_, err) = t.run_to_the_end(|_| {}).await;
    assert!(err < 0.5, "final position {err} m off");
    let h = t.stop().await;
    assert_eq!(count(&h.invalid, "future_stamp"), 2, "{h:?}");
    assert_eq!(count(&h.invalid, "past_stamp"), 1, "{h:?}");
    assert_eq!(count(&h.dropped, "restart"), 0, "{h:?}");
}

/// issue 26: twenty plausible IMU samples that lie (1 rad/s and 5 m/s²
/// off, 0.1 s), which used to diverge the estimator for good, are not
/// believed once the images contradict them: the states say so, the
/// health counts it, and the estimate comes back.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn lying_imu_samples_are_flagged_and_not_believed() {
    let _machine = crate::util::sharing_the_machine().await;
    let mut t = hand_fed("lying-imu", 12.0, 9, &["--no-fast-state"]).await;
    let t0 = t.sim.imu[0].stamp_ns;
    t.feed_altered(
        |_| true,
        |s| {
            if (6_000_000_000..6_100_000_000).contains(&(s.stamp_ns - t0)) {
                s.gyro_rad_s[2] += 1.0;
                s.accel_m_s2[0] += 5.0;
            }
        },
    )
    .await;
    let flagged = std::cell::Cell::new(false);
    let (last, err) = t
        .run_to_the_end(|s| {
            flagged.set(flagged.get() || s.flags.contains(StatusFlags::IMU_CONTRADICTED));
        })
        .await;
    assert!(flagged.get(), "no state said IMU_CONTRADICTED");
    assert!(!last.flags.contains(StatusFlags::IMU_CONTRADICTED));
    // Believed, the same samples leave it metres off.
    assert!(err < 0.2, "final position {err} m off");
    let h = t.stop().await;
    assert_eq!(count(&h.dropped, "imu_contradicted"), 1, "{h:?}");
}

/// issue 26: a gyro bias that steps by 0.02 rad/s on the bus, too little
/// to contradict a frame, is learnt by the estimator service in seconds:
/// the states it publishes end with the bias the sensor now has.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gyro_bias_step_on_the_bus_is_learnt() {
    let _machine = crate::util::sharing_the_machine().await;
    let mut t = hand_fed("bias-step", 12.0, 9, &["--no-fast-state"]).await;
    let t0 = t.sim.imu[0].stamp_ns;
    let truth = t.sim.groundtruth.last().unwrap().gyro_bias_rad_s[0] + 0.02;
    t.feed_altered(
        |_| true,
        |s| {
            if s.stamp_ns - t0 >= 4_000_000_000 {
                s.gyro_rad_s[0] += 0.02;
            }
        },
    )
    .await;
    let (last, err) = t.run_to_the_end(|_| {}).await;
    let learnt = last.gyro_bias_rad_s[0];
    eprintln!("gyro x bias {learnt} rad/s, truth {truth}, final position {err} m off");
    assert!(
        (learnt - truth).abs() < 0.004,
        "gyro x bias {learnt}, truth {truth}"
    );
    assert!(err < 0.2, "final position {err} m off");
    t.stop().await;
}

/// issue 26: an IMU stream frozen for a second (every sample the same
/// reading, to the bit) is refused and counted on the bus, sample by
/// sample, beyond the few repeats a real stream may hold.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frozen_imu_stream_is_refused_and_counted_on_the_bus() {
    let _machine = crate::util::sharing_the_machine().await;
    let mut t = hand_fed("frozen-imu", 12.0, 9, &["--no-fast-state"]).await;
    let t0 = t.sim.imu[0].stamp_ns;
    let frozen = |t: i64| (6_000_000_000..7_000_000_000).contains(&(t - t0));
    let held = *t.sim.imu.iter().find(|s| frozen(s.stamp_ns)).unwrap();
    let n = t.sim.imu.iter().filter(|s| frozen(s.stamp_ns)).count() as u64;
    t.feed_altered(
        |_| true,
        |s| {
            if frozen(s.stamp_ns) {
                s.gyro_rad_s = held.gyro_rad_s;
                s.accel_m_s2 = held.accel_m_s2;
            }
        },
    )
    .await;
    let (_, err) = t.run_to_the_end(|_| {}).await;
    assert!(err < 0.2, "final position {err} m off");
    let h = t.stop().await;
    // `[filter.health] frozen_imu_repeats`, its default: the reading
    // and that many repeats are taken.
    let limit = 10;
    assert_eq!(count(&h.dropped, "frozen_imu"), n - 1 - limit, "{h:?}");
}

/// issue 26: flat out, every input reaches the estimator: the source
/// waits until the estimator's health says it has handled the last stamp
/// before it closes its session (which used to take the last few
/// thousand queued messages with it).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn flat_out_nothing_is_lost_at_the_end() {
    let _machine = crate::util::sharing_the_machine().await;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("sim");
    write_dataset(&data, "60", "4").await;
    let (session, ep) = test_session().await;
    let v = vehicle("flat-out-drain");
    let mut health = crate::util::health_of(&session, &v, "estimator").await;
    let est = start_estimator(&session, &ep, &v, &data).await;
    // No ground truth: nobody here takes it.
    let mut sim = publish_sim(
        &ep,
        &v,
        "60",
        "4",
        &["--flat-out", "--only", "imu", "--only", "features"],
    );
    assert!(sim.wait().await.success());
    // The sim has returned: the drain wait saw the estimator's health
    // past the last stamp, so nothing is still on its way.
    est.signal("-INT");
    let h = health_until(&mut health, "the estimator's last health", |h| {
        h.status.starts_with("stopped")
    })
    .await;
    // 60 s at 200 Hz and 20 Hz, both ends included.
    assert_eq!(h.received, 12_001 + 1_201, "{h:?}");
    assert!(h.dropped.iter().all(|c| c.cause != "gap"), "{h:?}");
}

/// issue 26: a gap in the input (a router restart, a lost link) restarts
/// the estimator's motion instead of diverging it, and its health says so.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_gap_in_the_input_restarts_the_motion_on_the_bus() {
    let _machine = crate::util::sharing_the_machine().await;
    let mut t = hand_fed("input-gap", 12.0, 9, &["--no-fast-state"]).await;
    // Three seconds of nothing from 5 s on, as a router restart leaves.
    let in_gap = |t: i64| (5_000_000_000..8_000_000_000).contains(&t);
    t.feed(|s| !in_gap(s)).await;
    let restarted = std::cell::Cell::new(false);
    let (last, err) = t
        .run_to_the_end(|s| {
            restarted.set(restarted.get() || s.flags.contains(StatusFlags::MOTION_RESTARTED));
        })
        .await;
    let restarted = restarted.get();
    let speed = nalgebra::Vector3::from(last.velocity_world_m_s).norm();
    // Propagated across in one step, the same gap left the state at
    // hundreds of metres and m/s; carried across, the pose is a guess of
    // about the distance the body went in the gap.
    assert!(err < 5.0, "final position {err} m off");
    assert!(speed < 5.0, "final speed {speed} m/s");
    assert!(restarted, "no state said MOTION_RESTARTED");
    let h = t.stop().await;
    assert_eq!(count(&h.dropped, "input_gap"), 1, "{h:?}");
    assert_eq!(count(&h.dropped, "restart"), 0, "{h:?}");
}

/// issue 26: an estimator killed with SIGKILL and started again with the
/// same checkpoint goes on from its last pose and calibration, not from
/// the origin and its prior.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_estimator_resumes_from_its_checkpoint() {
    let r = kill_and_resume("resume", 0).await;
    assert!(
        r.first_err < 0.1,
        "first state after the restart {} m off",
        r.first_err
    );
    assert!(r.last_err < 0.5, "last state {} m off", r.last_err);
}

/// The same kill, but the sensors go on while no estimator listens (a
/// supervisor's restart takes half a second; the sim of a compose
/// deployment does not wait): the half second is lost, the body turned
/// meanwhile, and the new estimator must not diverge.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_estimator_restarted_while_the_input_runs_on_does_not_diverge() {
    let r = kill_and_resume("resume-running", 500_000_000).await;
    // It starts again with gravity found anew (a few seconds of moving
    // window), from where it was at the kill: the body went on for the
    // lost half second and the window, about 1 m at the generic motion's
    // speed. What matters is that it then follows the truth; diverged,
    // it ended tens of metres off.
    assert!(
        r.first_err < 2.0,
        "first state after the restart {} m off",
        r.first_err
    );
    assert!(r.last_err < 0.5, "last state {} m off", r.last_err);
}

/// What [`kill_and_resume`] measured, m, in the old estimator's world.
struct Resumed {
    first_err: f64,
    last_err: f64,
}

/// Feeds 6 s, SIGKILLs the estimator, drops `lost_ns` of sensor time (what
/// was published while none listened), restarts it on its checkpoint and
/// feeds the rest; checks that the calibration carried over.
async fn kill_and_resume(name: &str, lost_ns: i64) -> Resumed {
    let _machine = crate::util::sharing_the_machine().await;
    let ck_dir = tempfile::tempdir().unwrap();
    let ck = ck_dir.path().join("estimator.ck");
    let ck_arg = ck.to_str().expect("utf-8 path").to_owned();
    // A prior 3° off: what the first run learnt must carry over.
    let args = [
        "--no-fast-state",
        "--calib-prior",
        "perturbed:3,0.05",
        "--resume",
        ck_arg.as_str(),
    ];
    let mut t = hand_fed(name, 12.0, 10, &args).await;
    const KILL_AT_NS: i64 = 6_000_000_000;
    t.feed(|s| s < KILL_AT_NS).await;
    let last_fed = t
        .sim
        .imu
        .iter()
        .map(|s| s.stamp_ns)
        .filter(|&s| s < KILL_AT_NS)
        .max()
        .unwrap_or(0);
    let first_old = next(&mut t.states, "the first state", |_| true).await;
    let last_old = next(&mut t.states, "the state before the kill", |s| {
        s.stamp_ns == last_fed
    })
    .await;
    t.est.signal("-KILL");
    assert!(!t.est.wait().await.success());
    t.est = crate::util::start_estimator_with(&t.session, &t.ep, &t.v, &t.data, &args).await;
    for (what, ready) in [
        ("IMU", t.imu.wait_for_subscriber(crate::util::T).await),
        (
            "features",
            t.frames.wait_for_subscriber(crate::util::T).await,
        ),
    ] {
        assert!(ready.unwrap(), "the new estimator's {what} subscription");
    }
    t.feed(|s| s >= KILL_AT_NS + lost_ns).await;
    let first_new = next(&mut t.states, "the first state after the restart", |_| true).await;
    let last_stamp = t.sim.imu.last().map_or(0, |s| s.stamp_ns);
    let last_new = next(&mut t.states, "the last state", |s| {
        s.stamp_ns == last_stamp
    })
    .await;
    // In the old estimator's world: the truth moved on from where it
    // started, and so must the new estimator's states.
    let before_err = t.position_error(&first_old, &last_old);
    let first_err = t.position_error(&first_old, &first_new);
    let last_err = t.position_error(&first_old, &last_new);
    let from_origin = pose(&last_old.world_from_body).translation.vector.norm();
    eprintln!(
        "{name}: error before the kill {before_err:.3} m, first state after {first_err:.3} m \
         ({:.2} s later), last {last_err:.3} m; the vehicle was {from_origin:.2} m from the origin",
        (first_new.stamp_ns - last_old.stamp_ns) as f64 * 1e-9
    );
    assert!(
        from_origin > 1.0,
        "the test needs a vehicle away from the origin"
    );
    // The calibration carried over: the new run starts from what the old
    // one learnt, not from its prior 3° off.
    let truth = t.sim.cameras[0].body_from_camera;
    let off = |s: &StateEstimate| {
        s.cameras[0]
            .body_from_camera
            .to_nalgebra()
            .expect("finite mounting")
            .rotation
            .angle_to(&truth.rotation)
            .to_degrees()
    };
    let (old_off, new_off) = (off(&last_old), off(&first_new));
    eprintln!("{name}: mounting {old_off:.3}° off before the kill, {new_off:.3}° after");
    assert!(
        new_off < 0.5,
        "the mounting starts {new_off}° off after the restart"
    );
    Resumed {
        first_err,
        last_err,
    }
}

/// issue 26: a feature source killed and started again numbers its tracks
/// from 0 again, so an id it sends next names another point than the one
/// the estimator holds under it. The estimator sees the restart in the
/// sequence numbers and forgets that camera's tracks: the run after it
/// follows the ground truth as one without a restart does.
///
/// The test publishes the simulated dataset's features itself, half
/// through one publisher and half through a second one (its numbers from
/// 0, as a restarted process's), the second half's track ids renumbered
/// from 0 in the order they appear, as a restarted tracker gives them.
///
/// Without the forgetting this run ends as well: a renumbered track's
/// pixel jumps, and the filter's jump check starts it over
/// (`docs/experiments.md`). What the restart makes certain, the jump check makes likely: a new
/// track that lands near the old one of its id passes it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_restarted_feature_source_is_not_taken_for_its_old_tracks() {
    let _machine = crate::util::sharing_the_machine().await;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("sim");
    write_dataset(&data, "20", "6").await;
    let ds = isfm_dataset::Dataset::open(&data).expect("the simulated dataset");
    let frames = ds.read_features(0).expect("its features").rows;
    let gt = ground_truth_poses(&ds);
    let (session, ep) = test_session().await;
    let v = vehicle("feature-restart");
    let counters = HealthCounters::new("test");
    let mut states = TypedSubscriber::<StateEstimate>::new(&session, topics::state(&v), &counters)
        .await
        .unwrap();
    let mut health = crate::util::health_of(&session, &v, "estimator").await;
    // A reorder window longer than the run: every frame waits for the IMU,
    // which comes after them all.
    let mut est = crate::util::start_estimator_with(
        &session,
        &ep,
        &v,
        &data,
        &["--reorder-window-ms", "30000"],
    )
    .await;

    // Early, while the old source's ids are still low (a tracker in a
    // crash loop): later, its live ids are above any a new one gives out
    // before the old tracks have ended.
    let half = 30;
    let mut first =
        isfm_bus::TypedPublisher::<FeatureFrame>::new(&session, topics::features(&v, 0))
            .await
            .unwrap();
    assert!(first
        .wait_for_subscriber(std::time::Duration::from_secs(20))
        .await
        .unwrap());
    for f in &frames[..half] {
        first.put(f).await.unwrap();
    }
    drop(first);
    let mut second =
        isfm_bus::TypedPublisher::<FeatureFrame>::new(&session, topics::features(&v, 0))
            .await
            .unwrap();
    let mut renumbered: HashMap<u64, u64> = HashMap::new();
    let old_ids: std::collections::HashSet<u64> = frames[half - 1]
        .features
        .iter()
        .map(|x| x.track_id)
        .collect();
    for f in &frames[half..] {
        let mut f = f.clone();
        for x in &mut f.features {
            let n = renumbered.len() as u64;
            x.track_id = *renumbered.entry(x.track_id).or_insert(n);
        }
        second.put(&f).await.unwrap();
    }
    // Ids of the new source's first frame that the old one's last had,
    // now naming other points.
    let collisions = frames[half]
        .features
        .iter()
        .filter(|x| {
            let now = renumbered[&x.track_id];
            now != x.track_id && old_ids.contains(&now)
        })
        .count();
    assert!(collisions > 20, "only {collisions} reused ids: no test");
    let received = health_until(&mut health, "the estimator to receive every frame", |h| {
        h.received >= frames.len() as u64
    })
    .await;
    assert_eq!(count(&received.dropped, "gap"), 0, "{received:?}");

    let mut sim = publish_sim(&ep, &v, "20", "6", &["--only", "imu", "--flat-out"]);
    let last_imu = *gt.keys().max().expect("ground truth rows");
    let mut out: Vec<StateEstimate> = Vec::new();
    within("the state at the last IMU sample", async {
        while out.last().is_none_or(|s| s.stamp_ns < last_imu) {
            out.push(states.recv().await.expect("session open").payload);
        }
    })
    .await;
    assert!(sim.wait().await.success());
    est.signal("-INT");
    assert!(est.wait().await.success());
    let h = health_until(&mut health, "the estimator's last health", |h| {
        h.status == "stopped"
    })
    .await;
    assert_eq!(count(&h.dropped, "feature_source_restart"), 1, "{h:?}");
    assert_eq!(count(&h.dropped, "late"), 0, "{h:?}");

    // The estimator's world is the IMU frame at its first sample.
    let est_from_gt = gt[&out[0].stamp_ns].inverse();
    let restart_ns = frames[half].stamp_ns;
    let (mut before, mut after): (f64, f64) = (0.0, 0.0);
    for s in &out {
        let t = est_from_gt * gt[&s.stamp_ns];
        let e = (pose(&s.world_from_body).translation.vector - t.translation.vector).norm();
        if s.stamp_ns < restart_ns {
            before = before.max(e);
        } else {
            after = after.max(e);
        }
    }
    let last = out.last().unwrap();
    eprintln!(
        "feature source restarted at {:.1} s ({collisions} ids reused): worst position error \
         {before:.3} m before, {after:.3} m after; {} points at the end",
        (restart_ns - out[0].stamp_ns) as f64 * 1e-9,
        last.num_points
    );
    assert!(
        after < 0.25,
        "worst position error after the restart {after} m"
    );
    assert!(!last.flags.contains(StatusFlags::VISION_LOST));
    assert!(last.num_points > 0);
}
