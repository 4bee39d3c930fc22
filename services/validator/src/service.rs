//! The validator on the bus: subscribes to a vehicle's `state` and
//! `groundtruth`, feeds them to [`RunningMetrics`] and publishes
//! [`Metrics`] on its `metrics` topic, plus health.
//!
//! Metrics go out at most once per [`ValidatorConfig::period`] and only
//! when a new pair was made since the last message (a stalled estimator
//! must show up as stale metrics, not as fresh copies of old ones), and a
//! last time on shutdown.
//!
//! With a resume file ([`run_with_resume`], `isfm validator --resume
//! FILE`) each metrics message is followed by a [`Checkpoint`] of the
//! running sums in the file, replaced atomically (a new file beside it,
//! renamed over it), so that a kill at any instant leaves the previous
//! one whole. A validator started on that file goes on with the run's
//! metrics instead of starting them over (see [`crate::running`]): its
//! pairs go on counting, its errors are in the run's relation of the two
//! worlds. The first state it hears decides: one not after the
//! checkpoint's newest means the file is of another run (or the run
//! started over), and the validator starts afresh, as it does on a file
//! it cannot read.

use crate::running::{Checkpoint, RunningConfig, RunningMetrics};
use isfm_bus::{
    Event, Events, HealthCounters, Shutdown, StateFile, TypedPublisher, TypedSubscriber,
};
use isfm_proto::{GroundTruth, Metrics, StateEstimate, VehicleId};
use std::path::PathBuf;
use std::time::Duration;

/// The service's name on its health topic.
pub const SERVICE: &str = "validator";

/// What [`run`] does.
#[derive(Clone, Debug)]
pub struct ValidatorConfig {
    /// The vehicle whose topics are compared.
    pub vehicle: VehicleId,
    /// Pairing, reference calibration and memory bounds.
    pub running: RunningConfig,
    /// The shortest interval between two metrics messages.
    pub period: Duration,
}

/// What a run ended with.
#[derive(Clone, Debug)]
pub struct ValidatorReport {
    /// The last metrics (also published).
    pub metrics: Metrics,
    /// What could not be used.
    pub counters: crate::running::RunningCounters,
    /// The final health counters.
    pub health: isfm_proto::Health,
}

impl std::fmt::Display for ValidatorReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let m = &self.metrics;
        let or_none = |x: Option<f64>| x.map_or("-".to_owned(), |v| format!("{v:.4}"));
        write!(
            f,
            "{} pairs, ATE {} m, NEES position {} rotation {}; {}",
            m.pairs,
            or_none(m.ate_rmse_m),
            or_none(m.nees_pos),
            or_none(m.nees_rot),
            self.health.summary()
        )
    }
}

/// Why the validator failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ValidatorError {
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] isfm_bus::BusError),
}

/// Compares state against ground truth until `shutdown` (or the session
/// closing), publishing metrics as it goes.
pub async fn run(
    session: &isfm_bus::Session,
    config: ValidatorConfig,
    shutdown: Shutdown,
) -> Result<ValidatorReport, ValidatorError> {
    run_with_resume(session, config, None, shutdown).await
}

/// As [`run`], keeping a checkpoint of the metrics in `resume` and going
/// on from the one there at the start (see the module documentation).
pub async fn run_with_resume(
    session: &isfm_bus::Session,
    config: ValidatorConfig,
    resume: Option<PathBuf>,
    shutdown: Shutdown,
) -> Result<ValidatorReport, ValidatorError> {
    let counters = HealthCounters::new(SERVICE);
    let resume = resume.map(ResumeFile::new);
    let metrics = isfm_bus::with_health(
        session,
        &config.vehicle,
        &counters,
        compare(session, &config, resume, &counters, shutdown),
        |r| match r {
            Ok(_) => "stopped".to_owned(),
            Err(e) => format!("failed: {e}"),
        },
    )
    .await?;
    Ok(ValidatorReport {
        counters: metrics.counters(),
        metrics: metrics.metrics(),
        health: counters.snapshot(),
    })
}

/// What the validator compares.
enum Input {
    State(StateEstimate),
    Truth(GroundTruth),
}

/// The validator's resume file.
struct ResumeFile(StateFile);

impl ResumeFile {
    fn new(path: PathBuf) -> ResumeFile {
        ResumeFile(StateFile::new(path))
    }

    /// The checkpoint in the file; `None` (said in the log) when there is
    /// none or it cannot be used: the metrics then start afresh, which is
    /// what a validator without the file does.
    fn read(&self) -> Option<Checkpoint> {
        let file = self.0.path().display();
        let bytes = match self.0.read() {
            Ok(Some(b)) => b,
            Ok(None) => {
                tracing::info!(%file, "no validator checkpoint yet: starting afresh");
                return None;
            }
            Err(e) => {
                tracing::warn!(%file, error = %e, "cannot read the validator checkpoint: starting afresh");
                return None;
            }
        };
        match serde_json::from_slice::<Checkpoint>(&bytes) {
            Ok(c) if c.is_plausible() => Some(c),
            Ok(_) => {
                tracing::warn!(%file, "the validator checkpoint holds impossible figures: starting afresh");
                None
            }
            Err(e) => {
                tracing::warn!(%file, error = %e,
                    "the validator checkpoint is unusable (not one?): starting afresh");
                None
            }
        }
    }

    /// Replaces the file with `checkpoint`; a failure is logged by
    /// [`StateFile`] and the validator goes on.
    fn write(&mut self, checkpoint: &Checkpoint) {
        match serde_json::to_vec(checkpoint) {
            Ok(bytes) => {
                let _ = self.0.replace(&bytes);
            }
            // Finite figures always encode; say so if one day they do not.
            Err(e) => tracing::warn!(error = %e, "cannot encode the validator checkpoint"),
        }
    }
}

async fn compare(
    session: &isfm_bus::Session,
    config: &ValidatorConfig,
    mut resume: Option<ResumeFile>,
    counters: &HealthCounters,
    shutdown: Shutdown,
) -> Result<RunningMetrics, ValidatorError> {
    let v = &config.vehicle;
    let states =
        TypedSubscriber::<StateEstimate>::new(session, isfm_proto::topics::state(v), counters)
            .await?;
    let truth =
        TypedSubscriber::<GroundTruth>::new(session, isfm_proto::topics::groundtruth(v), counters)
            .await?
            .validated();
    let mut publisher = TypedPublisher::<Metrics>::new(session, isfm_proto::topics::metrics(v))
        .await?
        .with_counters(counters);
    let resumed = resume.as_ref().and_then(ResumeFile::read);
    let mut running = match &resumed {
        Some(c) => {
            tracing::info!(
                pairs = c.pairs(),
                newest_ns = c.newest_stamp_ns,
                "going on with the metrics of the validator checkpoint"
            );
            RunningMetrics::resume(config.running.clone(), c)
        }
        None => RunningMetrics::new(config.running.clone()),
    };
    // Until the first state: the newest stamp the checkpoint had paired.
    let mut resumed_after = resumed.map(|c| c.newest_stamp_ns);
    let mut events = Events::new(shutdown)
        .input(states, |e| Input::State(e.payload))
        .input(truth, |e| Input::Truth(e.payload))
        .every(config.period);
    let mut published_pairs = running.counters().pairs;
    counters.set_status("comparing");
    while let Some(event) = events.next().await {
        match event {
            Event::Input(Input::State(s)) => {
                if let Some(after) = resumed_after.take() {
                    if s.stamp_ns <= after {
                        tracing::warn!(
                            stamp_ns = s.stamp_ns,
                            checkpoint_ns = after,
                            "a state not after the validator checkpoint's newest: the file is \
                             of another run, or the run started over; starting afresh"
                        );
                        running = RunningMetrics::new(config.running.clone());
                        published_pairs = 0;
                    }
                }
                running.push_state(&s)
            }
            Event::Input(Input::Truth(g)) => running.push_ground_truth(&g),
            Event::Tick => {
                let pairs = running.counters().pairs;
                if pairs > published_pairs {
                    published_pairs = pairs;
                    publisher.put(&running.metrics()).await?;
                    save(&mut resume, &running);
                }
            }
            Event::Stop => break,
        }
    }
    if running.counters().pairs > 0 {
        publisher.put(&running.metrics()).await?;
        save(&mut resume, &running);
    }
    let c = running.counters();
    tracing::info!(
        pairs = c.pairs,
        unpaired = c.unpaired_states,
        invalid = c.invalid,
        "validator stopped"
    );
    Ok(running)
}

/// Writes the checkpoint of `running`, if there is a file to keep it in
/// and a pair to keep.
fn save(resume: &mut Option<ResumeFile>, running: &RunningMetrics) {
    if let (Some(file), Some(c)) = (resume, running.checkpoint()) {
        file.write(&c);
    }
}
