//! The validator on the bus: subscribes to a vehicle's `state` and
//! `groundtruth`, feeds them to [`RunningMetrics`] and publishes
//! [`Metrics`] on its `metrics` topic, plus health.
//!
//! Metrics go out at most once per [`ValidatorConfig::period`] and only
//! when a new pair was made since the last message (a stalled estimator
//! must show up as stale metrics, not as fresh copies of old ones), and a
//! last time on shutdown.

use crate::running::{RunningConfig, RunningMetrics};
use isfm_bus::{Event, Events, HealthCounters, Shutdown, TypedPublisher, TypedSubscriber};
use isfm_proto::{GroundTruth, Metrics, StateEstimate, VehicleId};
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
    let counters = HealthCounters::new(SERVICE);
    let metrics = isfm_bus::with_health(
        session,
        &config.vehicle,
        &counters,
        compare(session, &config, &counters, shutdown),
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

async fn compare(
    session: &isfm_bus::Session,
    config: &ValidatorConfig,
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
    let mut running = RunningMetrics::new(config.running.clone());
    let mut events = Events::new(shutdown)
        .input(states, |e| Input::State(e.payload))
        .input(truth, |e| Input::Truth(e.payload))
        .every(config.period);
    let mut published_pairs = 0;
    counters.set_status("comparing");
    while let Some(event) = events.next().await {
        match event {
            Event::Input(Input::State(s)) => running.push_state(&s),
            Event::Input(Input::Truth(g)) => running.push_ground_truth(&g),
            Event::Tick => {
                let pairs = running.counters().pairs;
                if pairs > published_pairs {
                    published_pairs = pairs;
                    publisher.put(&running.metrics()).await?;
                }
            }
            Event::Stop => break,
        }
    }
    if running.counters().pairs > 0 {
        publisher.put(&running.metrics()).await?;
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
