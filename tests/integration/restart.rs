//! issue 26: kill -9 and restart of the services the other files do not
//! restart: `isfm imu-ingest` and `isfm validator`, each killed with
//! SIGKILL in the middle of a paced run and started again with the same
//! arguments, as a supervisor would.

use crate::util::{
    count, ground_truth_poses, health_of, health_until, pose, publish_sim, start_estimator,
    test_session, vehicle, within, write_dataset, Service, WARM_UP,
};
use isfm_bus::{HealthCounters, TypedSubscriber};
use isfm_proto::{topics, Health, ImuSample, Metrics, StateEstimate, StatusFlags};

/// What the test's own subscribers heard while it waited.
#[derive(Default)]
struct Heard {
    states: Vec<StateEstimate>,
    imu: Vec<i64>,
}

impl Heard {
    /// Takes states and IMU samples until a state for which `done` holds.
    async fn until(
        &mut self,
        what: &str,
        states: &mut TypedSubscriber<StateEstimate>,
        imu: &mut TypedSubscriber<ImuSample>,
        done: impl Fn(&StateEstimate) -> bool,
    ) {
        within(what, async {
            loop {
                tokio::select! {
                    s = states.recv() => {
                        let s = s.expect("session open").payload;
                        let stop = done(&s);
                        self.states.push(s);
                        if stop {
                            return;
                        }
                    }
                    s = imu.recv() => self.imu.push(s.expect("session open").payload.stamp_ns),
                }
            }
        })
        .await
    }
}

/// imu-ingest, paced at the data's rate, killed with SIGKILL 5 s into a
/// 12 s run and started again with the same `--resume` file. The new
/// process goes on from the stamp in the file, which lags what was
/// published by one to two checkpoint periods, so that what Zenoh still
/// had queued at the kill is sent again rather than lost: the estimator
/// refuses that overlap as `late` (counted on its health), never starts
/// its filter over, and follows the ground truth across the restart.
/// Every IMU sample gives exactly one state.
///
/// Without `--resume` (as before it existed) the new process read its
/// file from the start: the estimator took the time going back 5 s for a
/// source that started over, began a new filter (`restart`) and published
/// the first 5 s of states a second time, blind, since the feature
/// source had gone on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_imu_ingest_resumes_where_it_stopped() {
    let _machine = crate::util::sharing_the_machine().await;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("sim");
    write_dataset(&data, "12", "12").await;
    let ds = isfm_dataset::Dataset::open(&data).expect("the simulated dataset");
    let samples: Vec<i64> = ds
        .read_imu()
        .expect("its IMU")
        .rows
        .iter()
        .map(|s| s.stamp_ns)
        .collect();
    let gt = ground_truth_poses(&ds);
    let last_imu = *samples.last().expect("IMU samples");

    let (session, ep) = test_session().await;
    let v = vehicle("ingest-restart");
    let counters = HealthCounters::new("test");
    let mut states = TypedSubscriber::<StateEstimate>::new(&session, topics::state(&v), &counters)
        .await
        .unwrap();
    let mut imu = TypedSubscriber::<ImuSample>::new(&session, topics::imu(&v), &counters)
        .await
        .unwrap();
    let mut est_health = health_of(&session, &v, "estimator").await;
    let mut ingest_health = health_of(&session, &v, "imu-ingest").await;
    let est = start_estimator(&session, &ep, &v, &data).await;
    // The features follow the IMU on the bus, as a camera triggered by
    // it: they wait for the ingest, also across its restart.
    let mut features = Service::start(
        "features",
        &[
            "sim",
            "--quiet",
            "--duration",
            "12",
            "--seed",
            "12",
            "--publish",
            "--only",
            "features",
            "--follow-imu",
        ],
        &ep,
        &v,
    );
    let resume = dir.path().join("imu-ingest.resume");
    let ds_arg = data.to_str().expect("utf-8 temp path");
    let resume_arg = resume.to_str().expect("utf-8 temp path");
    let ingest_args = [
        "imu-ingest",
        ds_arg,
        "--rate",
        "1",
        "--wait-for-subscriber",
        "20",
        "--resume",
        resume_arg,
    ];
    let mut ingest = Service::start("imu-ingest", &ingest_args, &ep, &v);

    const KILL_AT_NS: i64 = 5_000_000_000;
    let mut heard = Heard::default();
    heard
        .until("a state 5 s in", &mut states, &mut imu, |s| {
            s.stamp_ns >= KILL_AT_NS
        })
        .await;
    ingest.signal("-KILL");
    assert!(!ingest.wait().await.success());
    let resumed_ns: i64 = std::fs::read_to_string(&resume)
        .expect("the killed ingest's resume file")
        .trim()
        .parse()
        .expect("a stamp in the resume file");
    let state_at_kill = heard.states.last().expect("states").stamp_ns;

    let mut ingest = Service::start("imu-ingest", &ingest_args, &ep, &v);
    heard
        .until("the state at the last sample", &mut states, &mut imu, |s| {
            s.stamp_ns == last_imu
        })
        .await;
    let second = health_until(&mut ingest_health, "the new ingest to finish", |h| {
        h.status == "finished"
    })
    .await;
    assert!(ingest.wait().await.success());
    assert!(features.wait().await.success());
    while let Some(s) = imu.try_recv() {
        heard.imu.push(s.payload.stamp_ns);
    }
    est.signal("-INT");
    let h = health_until(&mut est_health, "the estimator's last health", |h| {
        h.status.starts_with("stopped")
    })
    .await;

    // What the first process had got onto the bus, as far as the test
    // heard, ends where the time goes back: the new process starts before
    // it (the overlap, asserted below). Split there rather than at what had
    // arrived when the kill returned, since the last samples of the killed
    // process may still have been on their way.
    let delivered = (1..heard.imu.len())
        .find(|&i| heard.imu[i] <= heard.imu[i - 1])
        .expect("the new process's samples start before the old one's last");
    let last_delivered = heard.imu[delivered - 1];
    assert!(
        heard.imu[..delivered].windows(2).all(|w| w[0] < w[1])
            && heard.imu[delivered..].windows(2).all(|w| w[0] < w[1]),
        "each process's samples in order"
    );
    // The new process published exactly what came after the file's stamp.
    let after = samples.iter().filter(|&&t| t > resumed_ns).count();
    assert_eq!(second.published, after as u64, "{second:?}");
    assert_eq!(heard.imu[delivered], samples[samples.len() - after]);
    // The overlap: what the first process had sent after the file's stamp,
    // one to two checkpoint periods (50 ms) of 200 Hz samples.
    let overlap = heard.imu[..delivered]
        .iter()
        .filter(|&&t| t > resumed_ns)
        .count();
    let lag_ms = (last_delivered - resumed_ns) as f64 * 1e-6;
    eprintln!(
        "imu-ingest killed at {:.3} s of sensor time (state {:.3} s): resumed after {:.3} s, \
         {overlap} samples sent again; estimator: {}",
        last_delivered as f64 * 1e-9,
        state_at_kill as f64 * 1e-9,
        resumed_ns as f64 * 1e-9,
        h.summary()
    );
    assert!(
        (10..20).contains(&overlap),
        "{overlap} samples ({lag_ms} ms) between the resume file and the last one sent"
    );
    // The estimator refused the overlap, lost nothing and never started
    // over. The overlap is what the test's own subscriber heard of the
    // killed process: the kill cuts that delivery and the estimator's at
    // different samples, either way round (the fresh-clone CI saw one
    // `late` more and, another time, one fewer than the test heard), so
    // the count may differ from it by a sample or two. That nothing was
    // lost is the state count below.
    let late = count(&h.dropped, "late");
    assert!(
        late.abs_diff(overlap as u64) <= 2,
        "{late} late against an overlap of {overlap}: {h:?}"
    );
    assert_eq!(count(&h.dropped, "restart"), 0, "{h:?}");
    assert_eq!(count(&h.dropped, "input_gap"), 0, "{h:?}");
    assert_eq!(count(&h.dropped, "gap"), 0, "{h:?}");
    assert!(h.invalid.is_empty(), "{h:?}");

    // One state per IMU sample, in order: nothing replayed, nothing lost.
    let out = &heard.states;
    assert!(
        out.windows(2).all(|w| w[0].stamp_ns < w[1].stamp_ns),
        "states out of order or repeated"
    );
    assert_eq!(out.len(), samples.len() - WARM_UP, "states lost");
    assert!(out
        .iter()
        .all(|s| !s.flags.contains(StatusFlags::MOTION_RESTARTED)));

    // Against the truth, in the estimator's world (the IMU frame at its
    // first sample).
    let est_from_gt = gt[&out[0].stamp_ns].inverse();
    let (mut before, mut after): (f64, f64) = (0.0, 0.0);
    for s in out {
        let t = est_from_gt * gt[&s.stamp_ns];
        let e = (pose(&s.world_from_body).translation.vector - t.translation.vector).norm();
        if s.stamp_ns <= last_delivered {
            before = before.max(e);
        } else {
            after = after.max(e);
        }
    }
    let last = out.last().unwrap();
    eprintln!(
        "worst position error {before:.3} m before the kill, {after:.3} m after; {} points at the end",
        last.num_points
    );
    assert!(
        after < 0.25,
        "worst position error after the restart {after} m"
    );
    assert!(!last.flags.contains(StatusFlags::VISION_LOST));
    assert!(last.num_points > 0);
}

/// The next metrics message for which `want` holds, every one on the
/// way kept in `all`.
async fn metrics_until(
    sub: &mut TypedSubscriber<Metrics>,
    all: &mut Vec<Metrics>,
    what: &str,
    want: impl Fn(&Metrics) -> bool,
) -> Metrics {
    within(what, async {
        loop {
            let m = sub.recv().await.expect("session open").payload;
            all.push(m.clone());
            if want(&m) {
                return m;
            }
        }
    })
    .await
}

/// Starts `isfm validator` and waits until it says it compares (its
/// subscriptions are declared then).
async fn start_validator(
    health: &mut TypedSubscriber<Health>,
    args: &[&str],
    ep: &str,
    v: &isfm_proto::VehicleId,
) -> Service {
    let validator = Service::start("validator", args, ep, v);
    health_until(health, "the validator comparing", |h| {
        h.status == "comparing"
    })
    .await;
    validator
}

/// Metrics that a person watching them could believe: every figure there
/// and finite, the errors small (the run follows the truth within
/// centimetres, its gravity within degrees) and, over a second of pairs
/// or more, the NEES of the order of its ideal, 3 (over the first few
/// pairs it is the mean of a handful of nearly zero errors, far below 3).
/// The rotation ATE only with `rotation`: over the first second or two of
/// pairs the path is nearly a line, the alignment's rotation about it is
/// anyone's, and the rotation ATE under it reads anything up to 180°,
/// restart or not.
fn assert_sane(m: &Metrics, rotation: bool) {
    let get = |what: &str, x: Option<f64>| -> f64 {
        let x = x.unwrap_or_else(|| panic!("no {what} in {m:?}"));
        assert!(x.is_finite() && x >= 0.0, "{what} {x} in {m:?}");
        x
    };
    assert!(get("ATE", m.ate_rmse_m) < 0.1, "{m:?}");
    if rotation {
        assert!(get("rotation ATE", m.ate_rot_deg) < 1.0, "{m:?}");
    }
    assert!(get("position error", m.position_error_m) < 0.1, "{m:?}");
    // Two seconds in, the filter's gravity is still settling (past 1°
    // there in a run where the validator was never stopped): the bound
    // is for a validator that computes the error wrongly, not for the
    // filter.
    assert!(get("gravity error", m.gravity_dir_err_deg) < 3.0, "{m:?}");
    assert!(
        get("mounting rotation error", m.calib_rot_err_deg) < 1.0,
        "{m:?}"
    );
    assert!(
        get("mounting translation error", m.calib_trans_err_m) < 0.05,
        "{m:?}"
    );
    for (what, x) in [("position NEES", m.nees_pos), ("rotation NEES", m.nees_rot)] {
        let x = get(what, x);
        if m.pairs >= 200 {
            assert!(x > 0.05 && x < 30.0, "{what} {x} in {m:?}");
        }
    }
}

/// The validator killed with SIGKILL 5 s into a 12 s run paced at real
/// time and started again with the same `--resume` file: the new process
/// picks up the ongoing state and ground-truth streams and goes on with
/// the run's metrics, pairs counted on from the checkpoint, its errors in
/// the relation of the two worlds taken at the run's first state (checked
/// here against the test's own computation from the ground truth), and
/// pairs every state from its start on.
///
/// Without `--resume` (as before it existed) the new process counted its
/// pairs from 0 and took the relation of the two worlds at its own first
/// pair, so that its errors were relative to the moment of the restart:
/// the drift until then hidden, and its NEES that error against the
/// covariance of the whole run (far below the run's own NEES; the
/// figures: docs/experiments.md).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_validator_goes_on_with_the_runs_metrics() {
    let _machine = crate::util::sharing_the_machine().await;
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("sim");
    write_dataset(&data, "12", "13").await;
    let ds = isfm_dataset::Dataset::open(&data).expect("the simulated dataset");
    let gt = ground_truth_poses(&ds);
    let (session, ep) = test_session().await;
    let v = vehicle("validator-restart");
    let counters = HealthCounters::new("test");
    let mut states = TypedSubscriber::<StateEstimate>::new(&session, topics::state(&v), &counters)
        .await
        .unwrap();
    let mut metrics = TypedSubscriber::<Metrics>::new(&session, topics::metrics(&v), &counters)
        .await
        .unwrap();
    let mut health = health_of(&session, &v, "validator").await;
    let _est = start_estimator(&session, &ep, &v, &data).await;
    let reference = data.join("mav0/cam0/sensor.yaml");
    let reference = reference.to_str().expect("utf-8 temp path");
    let resume = dir.path().join("validator.resume");
    let resume_arg = resume.to_str().expect("utf-8 temp path");
    let args = [
        "validator",
        "--reference-calib",
        reference,
        "--resume",
        resume_arg,
    ];
    let mut validator = start_validator(&mut health, &args, &ep, &v).await;
    // At the data's own rate (the default): the run goes on while the
    // validator is down.
    let mut sim = publish_sim(&ep, &v, "12", "13", &[]);

    let (mut first_run, mut second_run) = (Vec::new(), Vec::new());
    const KILL_AT_NS: i64 = 5_000_000_000;
    let before = metrics_until(&mut metrics, &mut first_run, "metrics 5 s in", |m| {
        m.stamp_ns >= KILL_AT_NS
    })
    .await;
    validator.signal("-KILL");
    assert!(!validator.wait().await.success());
    assert!(resume.is_file(), "no checkpoint after 5 s of metrics");
    // Whatever the killed process had sent is in by the time the new one
    // says it compares: both come through the same link.
    let mut validator = start_validator(&mut health, &args, &ep, &v).await;
    while let Some(m) = metrics.try_recv() {
        first_run.push(m.payload);
    }
    const LAST_NS: i64 = 12_000_000_000;
    let last = metrics_until(&mut metrics, &mut second_run, "metrics at the end", |m| {
        m.stamp_ns >= LAST_NS
    })
    .await;
    assert!(sim.wait().await.success());
    validator.signal("-TERM");
    assert!(validator.wait().await.success());
    let stopped = health_until(&mut health, "the validator stopped", |h| {
        h.status == "stopped"
    })
    .await;
    assert!(stopped.invalid.is_empty(), "{stopped:?}");

    // Every state the test heard, to count what the validator paired and
    // to compute its position error.
    let mut heard = Vec::new();
    while let Some(s) = states.try_recv() {
        heard.push(s.payload);
    }
    let states_in = |from: i64, to: i64| {
        heard
            .iter()
            .filter(|s| from < s.stamp_ns && s.stamp_ns <= to)
            .count() as u64
    };
    let first_run_end = first_run.last().expect("metrics before the kill");
    let first = second_run.first().expect("metrics after the restart");
    eprintln!(
        "validator killed at {:.2} s ({} pairs, ATE {:.4} m, position error {:.4} m, NEES {:.2} / \
         {:.2}); restarted: first metrics at {:.2} s with {} pairs; at the end {} pairs, ATE \
         {:.4} m, position error {:.4} m, NEES {:.2} / {:.2}",
        first_run_end.stamp_ns as f64 * 1e-9,
        first_run_end.pairs,
        first_run_end.ate_rmse_m.unwrap_or(f64::NAN),
        first_run_end.position_error_m.unwrap_or(f64::NAN),
        first_run_end.nees_pos.unwrap_or(f64::NAN),
        first_run_end.nees_rot.unwrap_or(f64::NAN),
        first.stamp_ns as f64 * 1e-9,
        first.pairs,
        last.pairs,
        last.ate_rmse_m.unwrap_or(f64::NAN),
        last.position_error_m.unwrap_or(f64::NAN),
        last.nees_pos.unwrap_or(f64::NAN),
        last.nees_rot.unwrap_or(f64::NAN),
    );
    assert!(before.pairs > 0);
    for m in first_run.iter().chain(&second_run) {
        assert_sane(m, false);
    }
    // Each process's last, over seconds of path.
    assert_sane(first_run_end, true);
    assert_sane(&last, true);
    // The new process took the stream as it went on: its first metrics are
    // of states after the killed one's last, and from then on it paired
    // every state, in order, to the last.
    assert!(first.stamp_ns > first_run_end.stamp_ns);
    assert!(second_run.windows(2).all(|w| w[0].stamp_ns < w[1].stamp_ns));
    assert_eq!(
        last.pairs - first.pairs,
        states_in(first.stamp_ns, last.stamp_ns),
        "states left unpaired after the restart"
    );
    // It went on from the checkpoint (the killed process's last metrics,
    // written after each): its pairs count on from there, by no more than
    // the states since.
    assert!(
        first.pairs > first_run_end.pairs,
        "{} pairs after the restart, {} before: started over",
        first.pairs,
        first_run_end.pairs
    );
    assert!(first.pairs - first_run_end.pairs <= states_in(first_run_end.stamp_ns, first.stamp_ns));
    // In the run's relation of the two worlds, taken at its first state:
    // the position error the test computes from the ground truth.
    let s0 = heard.first().expect("states");
    let w_from_e = gt[&s0.stamp_ns] * pose(&s0.world_from_body).inverse();
    let error_at = |m: &Metrics| {
        let s = heard
            .iter()
            .find(|s| s.stamp_ns == m.stamp_ns)
            .expect("the state of the metrics");
        let truth = w_from_e.inverse() * gt[&s.stamp_ns];
        (pose(&s.world_from_body).translation.vector - truth.translation.vector).norm()
    };
    for m in [first_run_end, first, &last] {
        let (got, want) = (m.position_error_m.expect("a position error"), error_at(m));
        assert!(
            (got - want).abs() < 1e-6,
            "position error {got} m at {} s, {want} m in the run's relation",
            m.stamp_ns as f64 * 1e-9
        );
    }
}
