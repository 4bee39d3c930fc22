//! The simulator on the bus: `isfm sim --publish`.
//!
//! Publishes a simulated run's IMU samples (`isfm/{vehicle}/imu`), feature
//! frames (`isfm/{vehicle}/cam/{n}/features`) and ground truth
//! (`isfm/{vehicle}/groundtruth`) merged in time order (at equal stamps:
//! IMU, ground truth, then frames, the order a real rig's driver emits
//! them), paced at simulated time × a rate or flat out. Flat out loses
//! nothing: the publishers block when the link is full (see
//! [`isfm_bus::declare_publisher`]), and the run can wait for subscribers
//! before its first message.
//!
//! A feature-only source can follow the IMU on the bus instead of the wall
//! clock ([`PublishConfig::follow_imu`]): it publishes each frame once an
//! IMU sample at or after the frame's stamp has been seen, like a camera
//! triggered by the IMU's clock. Started (or restarted, after a kill) in
//! the middle of a run, it picks up at the IMU's current time.

use crate::SimOutput;
use isfm_bus::{
    HealthCounters, Pacer, Pacing, PacingArgs, Shutdown, TypedPublisher, TypedSubscriber, ZenohArgs,
};
use isfm_proto::{topics, FeatureFrame, GroundTruth, ImuSample, VehicleId};
use std::collections::BTreeMap;
use std::sync::atomic::{AtomicI64, Ordering};
use std::sync::Arc;
use std::time::Duration;

/// The service's name on its health topic.
pub const SERVICE: &str = "sim";

/// What a simulated rig can publish.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, clap::ValueEnum)]
pub enum Stream {
    /// IMU samples.
    Imu,
    /// Feature frames of every camera.
    Features,
    /// Ground truth at every IMU sample.
    Groundtruth,
}

/// What [`publish`] does.
#[derive(Clone, Debug)]
pub struct PublishConfig {
    /// The vehicle whose topics are written.
    pub vehicle: VehicleId,
    /// How fast.
    pub pacing: Pacing,
    /// Which streams (empty: all).
    pub streams: Vec<Stream>,
    /// Before the first message, wait this long at most for a subscriber
    /// on every stream published; `None` starts at once.
    pub wait_for_subscriber: Option<Duration>,
    /// Pace frames by the IMU seen on the bus instead of `pacing` (for a
    /// features-only source next to another IMU source).
    pub follow_imu: bool,
    /// Sensor time of the newest message published, for a progress bar
    /// (`i64::MIN` before the first).
    pub progress: Option<Arc<AtomicI64>>,
    /// At the end, wait for every service that takes input to have
    /// handled the last message, giving up on one that has not moved for
    /// this long ([`isfm_bus::DrainWatch`]); `None` closes at once.
    pub drain_timeout: Option<Duration>,
}

impl PublishConfig {
    /// Every stream of `vehicle`, flat out, waiting up to 10 s for
    /// subscribers.
    pub fn flat_out(vehicle: VehicleId) -> PublishConfig {
        PublishConfig {
            vehicle,
            pacing: Pacing::FlatOut,
            streams: Vec::new(),
            wait_for_subscriber: Some(Duration::from_secs(10)),
            follow_imu: false,
            progress: None,
            drain_timeout: Some(Duration::from_secs(10)),
        }
    }

    fn wants(&self, s: Stream) -> bool {
        self.streams.is_empty() || self.streams.contains(&s)
    }
}

/// What a run did.
#[derive(Clone, Debug, PartialEq)]
pub struct PublishReport {
    /// IMU samples published.
    pub imu: u64,
    /// Feature frames published.
    pub frames: u64,
    /// Ground-truth samples published.
    pub groundtruth: u64,
    /// Whether shutdown cut the run short.
    pub interrupted: bool,
    /// The services that had not handled the last message when the wait
    /// for them ended (see [`PublishConfig::drain_timeout`]).
    pub behind: Vec<isfm_bus::Behind>,
    /// The final health counters.
    pub health: isfm_proto::Health,
}

/// Why publishing failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SimServiceError {
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] isfm_bus::BusError),
}

/// One message to send, in the merged order.
enum Out<'a> {
    Imu(&'a ImuSample),
    Truth(&'a GroundTruth),
    Frame(&'a FeatureFrame),
}

/// The run's messages merged by (stamp, IMU < ground truth < frame).
fn merged<'a>(sim: &'a SimOutput, config: &PublishConfig) -> Vec<(i64, u8, Out<'a>)> {
    let mut out = Vec::new();
    if config.wants(Stream::Imu) {
        out.extend(sim.imu.iter().map(|m| (m.stamp_ns, 0, Out::Imu(m))));
    }
    if config.wants(Stream::Groundtruth) {
        out.extend(
            sim.groundtruth
                .iter()
                .map(|g| (g.stamp_ns, 1, Out::Truth(g))),
        );
    }
    if config.wants(Stream::Features) {
        out.extend(sim.frames.iter().map(|f| (f.stamp_ns, 2, Out::Frame(f))));
    }
    // Stable: frames of several cameras keep their camera order.
    out.sort_by_key(|(t, rank, _)| (*t, *rank));
    out
}

struct Publishers {
    imu: Option<TypedPublisher<ImuSample>>,
    truth: Option<TypedPublisher<GroundTruth>>,
    frames: BTreeMap<u8, TypedPublisher<FeatureFrame>>,
}

impl Publishers {
    async fn new(
        session: &isfm_bus::Session,
        sim: &SimOutput,
        config: &PublishConfig,
        counters: &HealthCounters,
    ) -> Result<Publishers, SimServiceError> {
        let v = &config.vehicle;
        // Following a live IMU is a clock's pace too.
        let congestion = if config.follow_imu {
            isfm_bus::Congestion::Drop
        } else {
            config.pacing.congestion()
        };
        let imu = match config.wants(Stream::Imu) {
            true => Some(
                TypedPublisher::with_congestion(session, topics::imu(v), congestion)
                    .await?
                    .with_counters(counters),
            ),
            false => None,
        };
        let truth = match config.wants(Stream::Groundtruth) {
            true => Some(
                TypedPublisher::with_congestion(session, topics::groundtruth(v), congestion)
                    .await?
                    .with_counters(counters),
            ),
            false => None,
        };
        let mut frames = BTreeMap::new();
        if config.wants(Stream::Features) {
            for n in 0..sim.cameras.len() {
                let n = u8::try_from(n).unwrap_or(u8::MAX);
                let p =
                    TypedPublisher::with_congestion(session, topics::features(v, n), congestion)
                        .await?
                        .with_counters(counters);
                frames.insert(n, p);
            }
        }
        Ok(Publishers { imu, truth, frames })
    }

    /// Waits for a subscriber on every key, `timeout` each at most.
    async fn wait(&self, timeout: Duration) -> Result<(), SimServiceError> {
        let mut keys: Vec<(&str, bool)> = Vec::new();
        if let Some(p) = &self.imu {
            keys.push((p.key(), p.wait_for_subscriber(timeout).await?));
        }
        if let Some(p) = &self.truth {
            keys.push((p.key(), p.wait_for_subscriber(timeout).await?));
        }
        for p in self.frames.values() {
            keys.push((p.key(), p.wait_for_subscriber(timeout).await?));
        }
        for (key, matched) in keys {
            if !matched {
                tracing::warn!(key, ?timeout, "no subscriber yet; publishing anyway");
            }
        }
        Ok(())
    }
}

/// Publishes `sim` as `config` says, until its end or `shutdown`;
/// publishes health about once a second and a last time before returning.
pub async fn publish(
    session: &isfm_bus::Session,
    sim: &SimOutput,
    config: PublishConfig,
    shutdown: Shutdown,
) -> Result<PublishReport, SimServiceError> {
    let counters = HealthCounters::new(SERVICE);
    let mut report = PublishReport {
        imu: 0,
        frames: 0,
        groundtruth: 0,
        interrupted: false,
        behind: Vec::new(),
        health: counters.snapshot(),
    };
    report.interrupted = isfm_bus::with_health(
        session,
        &config.vehicle,
        &counters,
        send(session, sim, &config, &counters, shutdown, &mut report),
        isfm_bus::finished_or_stopped,
    )
    .await?;
    report.health = counters.snapshot();
    Ok(report)
}

async fn send(
    session: &isfm_bus::Session,
    sim: &SimOutput,
    config: &PublishConfig,
    counters: &HealthCounters,
    mut shutdown: Shutdown,
    report: &mut PublishReport,
) -> Result<bool, SimServiceError> {
    let mut pubs = Publishers::new(session, sim, config, counters).await?;
    // Declared before waiting for subscribers, so that no IMU sample
    // published meanwhile is missed.
    let mut clock = match config.follow_imu {
        true => Some(
            TypedSubscriber::<ImuSample>::new(session, topics::imu(&config.vehicle), counters)
                .await?,
        ),
        false => None,
    };
    // From the start: a consumer's health says it takes input.
    let mut drain =
        isfm_bus::Drain::start(session, &config.vehicle, SERVICE, config.drain_timeout).await?;
    if let Some(t) = config.wait_for_subscriber {
        pubs.wait(t).await?;
    }
    counters.set_status("publishing");
    let mut last_stamp = i64::MIN;
    let mut pacer = Pacer::new(config.pacing);
    // Newest IMU stamp seen on the bus, and the first (frames before it
    // are skipped: a restarted source resumes at the IMU's time).
    let mut imu_now = i64::MIN;
    let mut first_imu: Option<i64> = None;
    for (stamp, _, msg) in merged(sim, config) {
        if shutdown.is_shutdown() {
            return Ok(true);
        }
        match &mut clock {
            Some(sub) => {
                while imu_now < stamp {
                    tokio::select! {
                        m = sub.recv() => match m {
                            Some(env) => {
                                imu_now = imu_now.max(env.payload.stamp_ns);
                                first_imu.get_or_insert(env.payload.stamp_ns);
                            }
                            None => return Ok(false),
                        },
                        _ = shutdown.wait() => {
                            return Ok(true);
                        }
                    }
                }
                if first_imu.is_some_and(|t0| stamp < t0) {
                    continue;
                }
            }
            None => {
                if !pacer.wait(stamp, &mut shutdown).await {
                    return Ok(true);
                }
            }
        }
        match msg {
            Out::Imu(m) => {
                if let Some(p) = &mut pubs.imu {
                    p.put(m).await?;
                    report.imu += 1;
                }
            }
            Out::Truth(g) => {
                if let Some(p) = &mut pubs.truth {
                    p.put(g).await?;
                    report.groundtruth += 1;
                }
            }
            Out::Frame(f) => {
                if let Some(p) = pubs.frames.get_mut(&f.camera) {
                    p.put(f).await?;
                    report.frames += 1;
                }
            }
        }
        counters.stamp(stamp);
        last_stamp = last_stamp.max(stamp);
        if let Some(p) = &config.progress {
            p.store(stamp, Ordering::Relaxed);
        }
    }
    counters.set_status("waiting for the consumers to drain");
    report.behind = drain.finish(last_stamp).await;
    Ok(false)
}

/// The bus half of `isfm sim`'s arguments (flattened into
/// [`crate::cli::SimArgs`]).
#[derive(Clone, Debug, clap::Args)]
pub struct PublishArgs {
    /// Publish the run on the bus (IMU, features per camera, ground truth)
    /// instead of, or as well as, writing it with --out.
    #[arg(long)]
    pub publish: bool,
    /// With --publish: how fast.
    #[command(flatten)]
    pub pacing: PacingArgs,
    /// With --publish: only these streams (repeatable; default all).
    #[arg(long, value_enum, value_name = "STREAM")]
    pub only: Vec<Stream>,
    /// With --publish: pace the frames by the IMU seen on the bus (a
    /// features-only source next to another IMU source).
    #[arg(long)]
    pub follow_imu: bool,
    /// How to reach the bus.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

impl PublishArgs {
    /// The service configuration these arguments describe.
    pub fn config(&self) -> anyhow::Result<PublishConfig> {
        Ok(PublishConfig {
            vehicle: self.zenoh.vehicle.clone(),
            pacing: self.pacing.pacing()?,
            streams: self.only.clone(),
            wait_for_subscriber: self.pacing.wait_for_subscriber()?,
            follow_imu: self.follow_imu,
            progress: None,
            drain_timeout: self.pacing.drain_timeout()?,
        })
    }
}

/// Publishes `sim` as `args` say, until its end or ctrl-c.
pub fn run_cli(sim: &SimOutput, args: &PublishArgs) -> anyhow::Result<PublishReport> {
    let config = args.config()?;
    isfm_bus::with_session(&args.zenoh, |session| async move {
        Ok(publish(&session, sim, config, Shutdown::ctrl_c()).await?)
    })
}
