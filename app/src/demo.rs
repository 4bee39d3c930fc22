//! `isfm demo`: the whole system in one process.
//!
//! The simulator, the estimator, the logger and the validator each get
//! their own Zenoh peer session, linked over TCP on loopback (a full mesh
//! of explicit `tcp/127.0.0.1:PORT` endpoints, multicast scouting off, no
//! router): exactly the messages that would cross between processes cross
//! here. A fifth session, the demo's own, listens to the state, metrics
//! and health to draw the progress bar and collect the results.
//!
//! The simulator publishes flat out (its publishers block rather than drop
//! when a subscriber falls behind, so nothing is lost and the pipeline runs
//! as fast as its slowest part, the filter). The estimator starts from a
//! perturbed camera-IMU calibration and from gravity as the first
//! accelerometer reading gives it; the summary shows what it made of them.
//! An inertial-only filter runs on the same IMU samples afterwards, in
//! memory, for the trajectory plot.

use crate::plots;
use anyhow::{bail, Context};
use indicatif::{ProgressBar, ProgressStyle};
use isfm_bus::{HealthCounters, Shutdown, TypedSubscriber, ZenohArgs};
use isfm_dataset::tum::StampedPose;
use isfm_dataset::CalibPrior;
use isfm_estimator::service::{Diagnostic, EstimatorConfig};
use isfm_filter::runner::{replay, Step};
use isfm_filter::FilterConfig;
use isfm_offline::outputs::calibration_yaml;
use isfm_proto::{topics, Health, Metrics, StateEstimate, VehicleId};
use isfm_sim::service::PublishConfig;
use isfm_sim::{Scenario, SimConfig, SimOutput};
use isfm_validator::{calib_errors, gravity_dir_err_deg, Alignment};
use nalgebra::{Isometry3, Vector3};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Arguments of `isfm demo`.
#[derive(Clone, Debug, clap::Args)]
pub struct DemoArgs {
    /// Output folder (created): trajectory.tum, groundtruth.tum,
    /// calibration.yaml, config.toml, recording.mcap, summary.txt and the
    /// PNG plots.
    #[arg(long, value_name = "DIR", default_value = "isfm-demo")]
    pub out: PathBuf,
    /// Simulated motion.
    #[arg(long, default_value = "generic")]
    pub scenario: Scenario,
    /// Seconds to simulate.
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    pub duration: f64,
    /// Seed of the simulation, the calibration perturbation and the filter.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Where the estimator's camera-IMU calibration starts: truth,
    /// perturbed:DEG,M (rotated DEG degrees, moved M metres) or file:PATH.
    #[arg(long, value_name = "PRIOR", default_value = "perturbed:5,0.1")]
    pub calib_prior: CalibPrior,
    /// Publish the state after every N-th IMU sample (default: the
    /// configuration's `[estimator] state_decimation`, 1).
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub state_decimation: Option<u32>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// The filter's configuration (--config FILE, --imu FILE).
    #[command(flatten)]
    pub settings: isfm_estimator::ConfigArgs,
    /// The live view (--live IP:PORT) of vehicle `demo`. With it the
    /// simulator publishes at real time, so that the flight can be
    /// watched, unless --flat-out.
    #[command(flatten)]
    pub live: isfm_live::LiveArgs,
    /// With --live: keep the demo flat out; a client sees it fast.
    #[arg(long, requires = "live")]
    pub flat_out: bool,
}

/// The vehicle name on the demo's (private, loopback) bus.
const VEHICLE: &str = "demo";

/// How long any one step of the pipeline may stall before the demo gives
/// up, so that a broken link fails loudly instead of hanging.
const STALL: Duration = Duration::from_secs(30);

/// Zenoh settings of the demo's sessions.
///
/// - No gossip: the mesh is explicit, and gossip only makes each session
///   wait for peers it already has (half a second each at start).
/// - A blocked publisher waits up to 10 minutes for a slow subscriber
///   instead of Zenoh's 5 s before it closes the link: flat out, the
///   subscribers are slower than the simulator by design, and a closed
///   link would lose messages.
const SESSION_CFG: &[&str] = &[
    "scouting/gossip/enabled:false",
    "transport/link/tx/queue/congestion_control/block/wait_before_close:600000000",
];

/// What the live run produced.
struct Live {
    states: Vec<StateEstimate>,
    metrics: Option<Metrics>,
    diagnostics: Vec<Diagnostic>,
    wall: Duration,
    recorded: u64,
    health: Vec<Health>,
}

/// Every figure of the summary.
pub struct Summary {
    /// Simulated seconds.
    pub duration_s: f64,
    /// States received.
    pub states: usize,
    /// Simulated time over wall time of the bus pipeline.
    pub realtime_factor: f64,
    /// ATE RMSE after SE(3) alignment, m.
    pub ate_rmse_m: f64,
    /// Orientation RMSE after the same alignment, degrees.
    pub ate_rot_deg: f64,
    /// The inertial-only run's ATE RMSE (SE(3)-aligned), m.
    pub inertial_ate_rmse_m: Option<f64>,
    /// Position error at the end without alignment, m.
    pub final_position_error_m: f64,
    /// Camera 0: rotation error at the start and at the end, degrees.
    pub calib_rot_deg: (f64, f64),
    /// Camera 0: translation error at the start and at the end, m.
    pub calib_trans_m: (f64, f64),
    /// Gravity direction error at the start and at the end, degrees.
    pub gravity_deg: (f64, f64),
    /// The validator's last live metrics.
    pub live: Option<Metrics>,
    /// Messages in the recording.
    pub recorded: u64,
}

/// `isfm demo`.
pub fn run_cli(args: DemoArgs) -> anyhow::Result<()> {
    let started = Instant::now();
    let settings = args.settings.settings()?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let sim_config = SimConfig::new(args.scenario.clone(), args.duration, args.seed);
    let sim = Arc::new(isfm_sim::simulate(&sim_config).context("simulating")?);
    let Some(first_gt) = sim.groundtruth.first() else {
        bail!("the simulation has no samples: is --duration positive?");
    };
    let sensors: Vec<(u8, isfm_dataset::CameraSensor)> = sim
        .cameras
        .iter()
        .enumerate()
        .map(|(n, c)| (u8::try_from(n).unwrap_or(u8::MAX), c.clone()))
        .collect();
    let priors = isfm_estimator::camera_priors(&sensors, &args.calib_prior, args.seed)?;
    let filter = filter_config(&sim, args.seed, &settings);
    let inertial_priors = priors.clone();
    let vehicle = VehicleId::new(VEHICLE).context("vehicle name")?;
    let mut config = EstimatorConfig::new(vehicle, filter, priors);
    config.intrinsics = sensors.iter().map(|(n, s)| (*n, s.intrinsics)).collect();
    // The [estimator] section (the points' and calibration's periods, the
    // reorder window, …), then what the command line says.
    let service: isfm_estimator::cli::ServiceOptions = settings.file.section("estimator")?;
    service.apply(&mut config)?;
    if let Some(n) = args.state_decimation {
        config.state_decimation = n;
    }
    config.startup = settings.startup.clone();
    let effective = isfm_estimator::cli::ServiceOptions {
        state_decimation: config.state_decimation,
        ..service
    };
    settings.write_effective(&args.out, &config.filter, &[("estimator", &effective)])?;

    let rt = isfm_bus::runtime().context("cannot start the tokio runtime")?;
    let live = rt.block_on(run_bus(&sim, config, &args))?;

    // The baseline: the same filter, prior and tuning on the same IMU
    // samples, with no frames.
    let inertial = inertial_only(
        &sim,
        filter_config(&sim, args.seed, &settings),
        inertial_priors,
    );

    // The estimator's world is the IMU frame at its first sample.
    let gt0 = first_gt
        .world_from_body
        .to_nalgebra()
        .context("the simulation's first pose is not finite")?;
    let est_from_gt = gt0.inverse();
    let gravity_truth = est_from_gt.rotation * Vector3::from(sim.gravity_world_m_s2);
    let groundtruth: Vec<StampedPose> = sim
        .groundtruth
        .iter()
        .filter_map(|g| {
            Some(StampedPose {
                stamp_ns: g.stamp_ns,
                world_from_body: est_from_gt * g.world_from_body.to_nalgebra()?,
            })
        })
        .collect();
    let trajectory: Vec<StampedPose> = live
        .states
        .iter()
        .filter_map(|s| {
            Some(StampedPose {
                stamp_ns: s.stamp_ns,
                world_from_body: s.world_from_body.to_nalgebra()?,
            })
        })
        .collect();
    let summary = summarize(
        &sim,
        &live,
        &trajectory,
        &groundtruth,
        &inertial,
        &gravity_truth,
    )?;

    let out = &args.out;
    isfm_dataset::tum::write(&out.join("trajectory.tum"), &trajectory)?;
    isfm_dataset::tum::write(&out.join("groundtruth.tum"), &groundtruth)?;
    if let Some(last) = live.states.last() {
        let yaml = calibration_yaml(last, &sensors);
        std::fs::write(out.join("calibration.yaml"), yaml)
            .with_context(|| format!("writing {}", out.join("calibration.yaml").display()))?;
    }
    let truth_calib: Vec<Isometry3<f64>> = sim.cameras.iter().map(|c| c.body_from_camera).collect();
    let pngs = plots::demo_plots(
        out,
        &plots::DemoData {
            states: &live.states,
            groundtruth_world: &sim
                .groundtruth
                .iter()
                .filter_map(|g| g.world_from_body.to_nalgebra())
                .collect::<Vec<_>>(),
            gt_from_est: gt0,
            trajectory: &trajectory,
            inertial: &inertial,
            diagnostics: &live.diagnostics,
            truth_body_from_camera: &truth_calib,
            gravity_truth_est: gravity_truth,
            t0_ns: first_gt.stamp_ns,
        },
    )?;
    let text = summary_text(&summary, &args, out, &pngs, started.elapsed(), &live.health);
    std::fs::write(out.join("summary.txt"), &text)
        .with_context(|| format!("writing {}", out.join("summary.txt").display()))?;
    print!("{text}");
    Ok(())
}

/// The filter's tuning: the configuration's, with the simulated IMU's
/// noise densities and rate (the simulator gives them as a real IMU's
/// `sensor.yaml` would) unless the configuration gave the IMU's.
fn filter_config(sim: &SimOutput, seed: u64, settings: &isfm_estimator::Settings) -> FilterConfig {
    let mut f = FilterConfig {
        seed,
        ..settings.filter.clone()
    };
    if !settings.imu_given {
        f.imu = sim.noise;
    }
    f
}

/// The pose after every IMU sample of a filter that sees no camera.
fn inertial_only(
    sim: &SimOutput,
    config: FilterConfig,
    priors: Vec<isfm_filter::CameraPrior>,
) -> Vec<StampedPose> {
    let mut filter = isfm_filter::Filter::new(config, priors);
    let mut out = Vec::with_capacity(sim.imu.len());
    replay(&mut filter, &sim.imu, &[], |f, step| {
        if let (Step::Imu { accepted: true, .. }, true) = (step, f.is_initialized()) {
            let e = f.estimate();
            if let Some(p) = e.world_from_body.to_nalgebra() {
                out.push(StampedPose {
                    stamp_ns: e.stamp_ns,
                    world_from_body: p,
                });
            }
        }
    });
    out
}

/// Opens `n` peer sessions, each listening on its own loopback port and
/// dialling every one opened before it: a full mesh, so every message
/// takes one direct hop, as between separate processes on one machine.
async fn mesh(n: usize) -> anyhow::Result<Vec<zenoh::Session>> {
    let mut endpoints: Vec<String> = Vec::with_capacity(n);
    let mut sessions = Vec::with_capacity(n);
    for _ in 0..n {
        let ep = isfm_bus::testing::free_endpoint().context("no free loopback port")?;
        let mut args = ZenohArgs::loopback_peer(std::slice::from_ref(&ep), &endpoints);
        args.cfg = SESSION_CFG.iter().map(|s| (*s).to_owned()).collect();
        let s = tokio::time::timeout(STALL, isfm_bus::open(&args))
            .await
            .context("opening a session timed out")?
            .with_context(|| format!("opening a peer session on {ep}"))?;
        sessions.push(s);
        endpoints.push(ep);
    }
    Ok(sessions)
}

/// Runs the services on the bus until the estimator has used the last IMU
/// sample, then stops them and collects what they produced.
async fn run_bus(
    sim: &Arc<SimOutput>,
    mut config: EstimatorConfig,
    args: &DemoArgs,
) -> anyhow::Result<Live> {
    let vehicle = config.vehicle.clone();
    let decimation = config.state_decimation;
    let sessions = mesh(5).await?;
    let [est_s, log_s, val_s, sim_s, me] = <[zenoh::Session; 5]>::try_from(sessions)
        .map_err(|_| anyhow::anyhow!("expected five sessions"))?;
    let counters = HealthCounters::new("demo");
    let mut health =
        TypedSubscriber::<Health>::new(&me, topics::health_all(&vehicle), &counters).await?;
    let mut states =
        TypedSubscriber::<StateEstimate>::new(&me, topics::state(&vehicle), &counters).await?;
    let mut metrics =
        TypedSubscriber::<Metrics>::new(&me, topics::metrics(&vehicle), &counters).await?;

    let (stop, shutdown) = Shutdown::new();
    let (diag_tx, diag_rx) = std::sync::mpsc::channel();
    config.diagnostics = Some(diag_tx);
    let estimator = tokio::spawn({
        let (s, sd) = (est_s.clone(), shutdown.clone());
        async move { isfm_estimator::service::run(&s, config, sd).await }
    });
    let logger = tokio::spawn({
        let (s, sd) = (log_s.clone(), shutdown.clone());
        let cfg = isfm_logger::LoggerConfig {
            vehicle: vehicle.clone(),
            output: args.out.join("recording.mcap"),
            // The demo's folder is its own: a second run replaces it.
            overwrite: true,
            flush_every: Duration::from_secs(1),
        };
        async move { isfm_logger::run(&s, cfg, sd).await }
    });
    let validator = tokio::spawn({
        let (s, sd) = (val_s.clone(), shutdown.clone());
        let cfg = isfm_validator::ValidatorConfig {
            vehicle: vehicle.clone(),
            running: isfm_validator::RunningConfig {
                reference_body_from_camera: sim
                    .cameras
                    .iter()
                    .map(|c| c.body_from_camera)
                    .collect(),
                ..isfm_validator::RunningConfig::default()
            },
            period: Duration::from_millis(200),
        };
        async move { isfm_validator::run(&s, cfg, sd).await }
    });

    // Each service declares its subscribers before its first health
    // message: once all three have spoken, the simulator may start.
    let mut ready: Vec<&str> = vec![
        isfm_estimator::service::SERVICE,
        isfm_logger::SERVICE,
        isfm_validator::service::SERVICE,
    ];
    let waiting = async {
        while !ready.is_empty() {
            let Some(h) = health.recv().await else { break };
            ready.retain(|s| *s != h.payload.service);
        }
    };
    if tokio::time::timeout(STALL, waiting).await.is_err() {
        bail!("the services did not come up within {STALL:?}");
    }

    let live = match args.live.live {
        Some(addr) => Some(start_live(addr, sim, &me, &vehicle, shutdown.clone()).await?),
        None => None,
    };

    let progress = Arc::new(AtomicI64::new(i64::MIN));
    let started = Instant::now();
    let publisher = tokio::spawn({
        let (s, sd, sim) = (sim_s.clone(), shutdown.clone(), Arc::clone(sim));
        let mut cfg = PublishConfig::flat_out(vehicle.clone());
        if live.is_some() && !args.flat_out {
            cfg.pacing = isfm_bus::Pacing::Rate(1.0);
        }
        cfg.progress = Some(Arc::clone(&progress));
        async move { isfm_sim::service::publish(&s, &sim, cfg, sd).await }
    });

    let t0 = sim.imu.first().map_or(0, |m| m.stamp_ns);
    let n = u64::from(decimation.max(1));
    let total = sim.imu.len() as u64;
    // The stamp of the last state the estimator will publish (every n-th
    // IMU sample, the first counting as one).
    let last_stamp = usize::try_from((total / n) * n)
        .ok()
        .and_then(|k| k.checked_sub(1))
        .and_then(|k| sim.imu.get(k))
        .map_or(i64::MAX, |m| m.stamp_ns);
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        let b = ProgressBar::new((args.duration * 10.0).max(1.0) as u64);
        b.set_style(
            ProgressStyle::with_template("demo [{bar:40}] {msg} ({elapsed}, eta {eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        b
    };
    let mut collected: Vec<StateEstimate> = Vec::with_capacity(sim.imu.len());
    let mut last_metrics: Option<Metrics> = None;
    let mut tick = tokio::time::interval(Duration::from_millis(100));
    let mut last_progress = Instant::now();
    loop {
        tokio::select! {
            s = states.recv() => {
                let Some(s) = s else { bail!("the demo's session closed") };
                let done = s.payload.stamp_ns >= last_stamp;
                collected.push(s.payload);
                last_progress = Instant::now();
                if done { break; }
            }
            m = metrics.recv() => if let Some(m) = m { last_metrics = Some(m.payload) },
            _ = tick.tick() => {
                let t = collected.last().map_or(t0, |s| s.stamp_ns);
                bar.set_position(((t - t0).max(0) as f64 * 1e-8) as u64);
                let published = progress.load(Ordering::Relaxed);
                bar.set_message(format!(
                    "sim {:.1} s, estimator {:.1} s of {:.0} s",
                    if published == i64::MIN { 0.0 } else { (published - t0) as f64 * 1e-9 },
                    (t - t0) as f64 * 1e-9,
                    args.duration
                ));
                if last_progress.elapsed() > STALL {
                    bar.abandon();
                    bail!("no state for {STALL:?}: the pipeline stalled");
                }
            }
        }
    }
    let wall = started.elapsed();
    bar.finish_and_clear();

    // The validator gets the same last state on its own link: wait for its
    // metrics to catch up before stopping it (its final report is then
    // over every state).
    let final_stamp = collected.last().map_or(i64::MIN, |s| s.stamp_ns);
    let catch_up = async {
        while last_metrics
            .as_ref()
            .is_none_or(|m| m.stamp_ns < final_stamp)
        {
            match metrics.recv().await {
                Some(m) => last_metrics = Some(m.payload),
                None => break,
            }
        }
    };
    if tokio::time::timeout(Duration::from_secs(5), catch_up)
        .await
        .is_err()
    {
        tracing::warn!("the validator's metrics did not reach the last state within 5 s");
    }
    stop.trigger();
    let joined = |what: &str, e: tokio::task::JoinError| anyhow::anyhow!("{what} panicked: {e}");
    let sim_report = publisher
        .await
        .map_err(|e| joined("sim", e))?
        .context("sim")?;
    let est_report = estimator
        .await
        .map_err(|e| joined("estimator", e))?
        .context("estimator")?;
    let log_report = logger
        .await
        .map_err(|e| joined("logger", e))?
        .context("logger")?;
    let val_report = validator
        .await
        .map_err(|e| joined("validator", e))?
        .context("validator")?;
    if let Some((server, view)) = live {
        let view = view.await.map_err(|e| joined("live view", e))?;
        server.close(isfm_live::CLOSE_GRACE).await;
        view.context("live view")?;
    }
    for s in [est_s, log_s, val_s, sim_s, me] {
        // Closing is best effort: the results are already in memory.
        let _ = s.close().await;
    }
    if sim_report.imu != total {
        bail!(
            "the simulator published {} of {total} IMU samples",
            sim_report.imu
        );
    }
    let metrics = if val_report.metrics.pairs > 0 {
        Some(val_report.metrics)
    } else {
        last_metrics
    };
    Ok(Live {
        states: collected,
        metrics,
        diagnostics: diag_rx.try_iter().collect(),
        wall,
        recorded: log_report.written,
        health: vec![
            sim_report.health,
            est_report.health,
            log_report.health,
            val_report.health,
        ],
    })
}

/// A running live view task.
type LiveTask = (
    isfm_live::LiveServer,
    tokio::task::JoinHandle<Result<isfm_live::LiveView, isfm_bus::BusError>>,
);

/// Starts the live view on `addr`, fed from the bus through the demo's
/// own session: the simulation's cameras are the calibration's truth,
/// and its first pose puts the ground truth in the estimator's world.
async fn start_live(
    addr: std::net::SocketAddr,
    sim: &SimOutput,
    session: &zenoh::Session,
    vehicle: &VehicleId,
    shutdown: Shutdown,
) -> anyhow::Result<LiveTask> {
    let server = isfm_live::start(addr, vehicle.as_str()).await?;
    let reference = isfm_live::Reference {
        body_from_camera: sim
            .cameras
            .iter()
            .enumerate()
            .map(|(n, c)| (u8::try_from(n).unwrap_or(u8::MAX), c.body_from_camera))
            .collect(),
        time_offset_s: None,
    };
    let view = isfm_live::LiveView::new(server.handle(), vehicle.as_str(), reference);
    let est_from_gt = sim
        .groundtruth
        .first()
        .and_then(|g| g.world_from_body.to_nalgebra())
        .map(|g| g.inverse());
    let task = tokio::spawn({
        let (session, vehicle) = (session.clone(), vehicle.clone());
        async move { isfm_live::bus::show(&session, &vehicle, view, est_from_gt, shutdown).await }
    });
    Ok((server, task))
}

/// The camera-0 calibration errors of a state, (degrees, metres).
fn calib_error(s: &StateEstimate, truth: &Isometry3<f64>) -> Option<(f64, f64)> {
    let e = s.cameras.first()?.body_from_camera.to_nalgebra()?;
    Some(calib_errors(&e, truth))
}

fn summarize(
    sim: &SimOutput,
    live: &Live,
    trajectory: &[StampedPose],
    groundtruth: &[StampedPose],
    inertial: &[StampedPose],
    gravity_truth: &Vector3<f64>,
) -> anyhow::Result<Summary> {
    let (Some(first), Some(last)) = (live.states.first(), live.states.last()) else {
        bail!("the estimator published no state");
    };
    let ate_of = |est: &[StampedPose]| -> anyhow::Result<isfm_validator::AteResult> {
        let a = isfm_validator::Associated::new(groundtruth, est, 1e-4, 0.0)?;
        Ok(isfm_validator::ate(
            &a.reference,
            &a.estimate,
            Alignment::Se3,
        )?)
    };
    let ate = ate_of(trajectory).context("ATE")?;
    let inertial_ate = ate_of(inertial).ok().map(|a| a.translation_m.rmse);
    let truth = sim
        .cameras
        .first()
        .map(|c| c.body_from_camera)
        .unwrap_or_else(Isometry3::identity);
    let nan2 = (f64::NAN, f64::NAN);
    let (r0, t0) = calib_error(first, &truth).unwrap_or(nan2);
    let (r1, t1) = calib_error(last, &truth).unwrap_or(nan2);
    let g = |s: &StateEstimate| {
        gravity_dir_err_deg(&Vector3::from(s.gravity_world_m_s2), gravity_truth).unwrap_or(f64::NAN)
    };
    let final_err = match (
        trajectory.last(),
        groundtruth
            .iter()
            .rev()
            .find(|g| trajectory.last().is_some_and(|t| t.stamp_ns == g.stamp_ns)),
    ) {
        (Some(e), Some(g)) => {
            (e.world_from_body.translation.vector - g.world_from_body.translation.vector).norm()
        }
        _ => f64::NAN,
    };
    let duration_s = sim.config.duration_s;
    Ok(Summary {
        duration_s,
        states: live.states.len(),
        realtime_factor: duration_s / live.wall.as_secs_f64().max(1e-9),
        ate_rmse_m: ate.translation_m.rmse,
        ate_rot_deg: ate.rotation_deg.rmse,
        inertial_ate_rmse_m: inertial_ate,
        final_position_error_m: final_err,
        calib_rot_deg: (r0, r1),
        calib_trans_m: (t0, t1),
        gravity_deg: (g(first), g(last)),
        live: live.metrics.clone(),
        recorded: live.recorded,
    })
}

fn summary_text(
    s: &Summary,
    args: &DemoArgs,
    out: &Path,
    pngs: &[PathBuf],
    elapsed: Duration,
    health: &[Health],
) -> String {
    use std::fmt::Write;
    let mut t = String::new();
    let opt = |v: Option<f64>, unit: &str| v.map_or("n/a".to_owned(), |v| format!("{v:.3} {unit}"));
    let _ = writeln!(
        t,
        "isfm demo: {} scenario, {:.0} s simulated, seed {}, calibration prior {}",
        args.scenario,
        s.duration_s,
        args.seed,
        prior_name(&args.calib_prior)
    );
    let _ = writeln!(
        t,
        "  pipeline     sim → estimator → logger + validator over Zenoh (loopback peers): \
         {} states, {:.1}× real time",
        s.states, s.realtime_factor
    );
    let _ = writeln!(
        t,
        "  ATE          {:.3} m RMSE, {:.2}° rotation (SE(3)-aligned; inertial only: {}); \
         final position error {:.3} m unaligned",
        s.ate_rmse_m,
        s.ate_rot_deg,
        opt(s.inertial_ate_rmse_m, "m"),
        s.final_position_error_m
    );
    let _ = writeln!(
        t,
        "  calibration  cam0 rotation {:.3}° → {:.3}°, translation {:.4} m → {:.4} m (start → end)",
        s.calib_rot_deg.0, s.calib_rot_deg.1, s.calib_trans_m.0, s.calib_trans_m.1
    );
    let _ = writeln!(
        t,
        "  gravity      direction error {:.3}° → {:.3}°",
        s.gravity_deg.0, s.gravity_deg.1
    );
    if let Some(m) = &s.live {
        let _ = writeln!(
            t,
            "  validator    live: {} pairs, ATE {}, NEES position {} rotation {} (3 = consistent)",
            m.pairs,
            opt(m.ate_rmse_m, "m"),
            opt(m.nees_pos, ""),
            opt(m.nees_rot, "")
        );
    }
    for h in health {
        let causes = |l: &[isfm_proto::CauseCount]| {
            l.iter()
                .map(|c| format!("{} {}", c.cause, c.count))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let (d, i) = (causes(&h.dropped), causes(&h.invalid));
        if !d.is_empty() || !i.is_empty() {
            let _ = writeln!(
                t,
                "  health       {}: dropped [{d}] invalid [{i}]",
                h.service
            );
        }
    }
    let _ = writeln!(
        t,
        "  wrote        {}/{{trajectory.tum, groundtruth.tum, calibration.yaml, recording.mcap ({} messages), summary.txt}}",
        out.display(),
        s.recorded
    );
    for p in pngs {
        let _ = writeln!(t, "               {}", p.display());
    }
    let _ = writeln!(t, "  total        {:.1} s", elapsed.as_secs_f64());
    t
}

fn prior_name(p: &CalibPrior) -> String {
    match p {
        CalibPrior::Truth => "truth".to_owned(),
        CalibPrior::Identity => "identity".to_owned(),
        CalibPrior::Perturbed { deg, m } => format!("perturbed {deg}°, {m} m"),
        CalibPrior::File(path) => format!("from {}", path.display()),
    }
}
