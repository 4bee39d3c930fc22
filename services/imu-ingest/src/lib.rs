//! # isfm-imu-ingest: IMU samples onto the bus
//!
//! Reads IMU samples from a source (an EuRoC `imu0/data.csv`, real or
//! written by the simulator), checks each one with an [`ImuChecker`] and
//! publishes the good ones on `isfm/{vehicle}/imu`, paced at dataset time
//! × `rate` or flat out. Bad samples are dropped and counted on
//! `isfm/{vehicle}/health/imu-ingest`:
//!
//! | cause | counted as | what |
//! | --- | --- | --- |
//! | `malformed` | invalid | a csv row that does not parse |
//! | `non_finite` | invalid | a NaN or infinity |
//! | `implausible` | invalid | a reading beyond any sensor of the kind ([`isfm_proto::Validate`]'s limits) |
//! | `negative_stamp` | invalid | a time stamp before the epoch |
//! | `time_backwards` | invalid | a time stamp before the previous one |
//! | `duplicate_time` | invalid | a time stamp equal to the previous one |
//! | `gap` | dropped | more than `max_gap` since the previous sample: the sample is published, the gap (samples lost upstream) is counted |
//!
//! An optional time window ([`IngestConfig::start_ns`], `end_ns`) keeps
//! only the samples inside it; the others are simply not part of the run.
//!
//! A restart reads the source from its start again, unless a resume file
//! ([`IngestConfig::resume`], `--resume FILE`) says how far the killed
//! process had got: then it goes on from there ([`resume`]).
#![deny(missing_docs)]

mod check;
mod cli;
pub mod resume;

pub use check::{ImuChecker, Verdict};
pub use cli::{run_cli, ImuIngestArgs};

pub use isfm_bus::Pacing;

use isfm_bus::{HealthCounters, Pacer, Shutdown, TypedPublisher};
use isfm_proto::{ImuSample, VehicleId};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The service's name on its health topic.
pub const SERVICE: &str = "imu-ingest";

/// What `run` does.
#[derive(Clone, Debug)]
pub struct IngestConfig {
    /// The vehicle whose `imu` topic is written.
    pub vehicle: VehicleId,
    /// An EuRoC IMU csv, or a dataset folder holding `mav0/imu0/data.csv`.
    pub source: PathBuf,
    /// How fast.
    pub pacing: Pacing,
    /// A longer interval between two samples is counted as a `gap`.
    pub max_gap: Duration,
    /// Before the first sample, wait this long at most for a subscriber to
    /// the IMU topic (so a flat-out run is not lost to nobody); `None`
    /// starts at once.
    pub wait_for_subscriber: Option<Duration>,
    /// Publish only the samples stamped at or after this, ns (sensor
    /// clock); `None`: from the start of the source.
    pub start_ns: Option<i64>,
    /// Publish only the samples stamped at or before this, ns; `None`: to
    /// the end of the source.
    pub end_ns: Option<i64>,
    /// At the end, wait for every service that takes input to have
    /// handled the last sample, giving up on one that has not moved for
    /// this long ([`isfm_bus::Drain`]); `None` closes at once.
    pub drain_timeout: Option<Duration>,
    /// Where the ingest notes how far it has published, and, when the
    /// file is there at the start, after which stamp it goes on
    /// ([`resume`]); `None`: from the start of the source.
    pub resume: Option<PathBuf>,
}

impl IngestConfig {
    /// Whether a sample stamped `stamp_ns` is inside the time window.
    pub fn in_window(&self, stamp_ns: i64) -> bool {
        self.start_ns.is_none_or(|s| stamp_ns >= s) && self.end_ns.is_none_or(|e| stamp_ns <= e)
    }
}

/// What a run did.
#[derive(Clone, Debug, PartialEq)]
pub struct IngestReport {
    /// Samples published.
    pub published: u64,
    /// The final health counters.
    pub health: isfm_proto::Health,
    /// Whether the run stopped on shutdown before the source's end.
    pub interrupted: bool,
}

impl std::fmt::Display for IngestReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} samples published{}; {}",
            self.published,
            if self.interrupted {
                " (interrupted)"
            } else {
                ""
            },
            self.health.summary()
        )
    }
}

/// Why ingest failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum IngestError {
    /// The source could not be read.
    #[error(transparent)]
    Source(#[from] isfm_dataset::Error),
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] isfm_bus::BusError),
    /// The configuration is unusable.
    #[error("{0}")]
    Config(String),
}

/// The IMU csv that `source` names: the file itself, or the EuRoC layout's
/// `mav0/imu0/data.csv` (or `imu0/data.csv`) under a folder.
pub fn imu_csv(source: &Path) -> Result<PathBuf, IngestError> {
    if source.is_file() {
        return Ok(source.to_owned());
    }
    for rel in ["mav0/imu0/data.csv", "imu0/data.csv"] {
        let p = source.join(rel);
        if p.is_file() {
            return Ok(p);
        }
    }
    Err(IngestError::Config(format!(
        "{}: neither an IMU csv nor a folder with mav0/imu0/data.csv",
        source.display()
    )))
}

/// Publishes the source's samples as `config` says, until its end or
/// `shutdown`; publishes health about once a second and a last time before
/// returning.
pub async fn run(
    session: &isfm_bus::Session,
    config: IngestConfig,
    shutdown: Shutdown,
) -> Result<IngestReport, IngestError> {
    let counters = HealthCounters::new(SERVICE);
    let path = imu_csv(&config.source)?;
    // Reading the whole file first keeps pacing free of disk stalls; an
    // EuRoC sequence's IMU is a few MB.
    let loaded = isfm_dataset::euroc::read_imu(&path)?;
    for r in &loaded.rejected {
        counters.received();
        if counters.invalid(r.cause) {
            tracing::warn!(file = %path.display(), line = r.line, cause = r.cause, detail = %r.detail,
                "dropping IMU row (logged once per cause)");
        }
    }
    tracing::info!(file = %path.display(), samples = loaded.rows.len(),
        rejected = loaded.rejected.len(), "IMU source read");
    // A time window cuts the source to the span of another stream (the
    // images of a short EuRoC excerpt whose IMU file is the whole flight).
    // Samples outside it are not part of the run: not received, not
    // counted as bad.
    let resumed_ns = match &config.resume {
        Some(p) => resume::read(p).map_err(IngestError::Config)?,
        None => None,
    };
    let samples: Vec<ImuSample> = loaded
        .rows
        .into_iter()
        .filter(|s| config.in_window(s.stamp_ns))
        .filter(|s| resumed_ns.is_none_or(|r| s.stamp_ns > r))
        .collect();
    if let (Some(p), Some(r)) = (&config.resume, resumed_ns) {
        if samples.is_empty() {
            // A finished run's file, or another source's: say so rather
            // than end as if a run had been published.
            tracing::warn!(file = %p.display(), after_ns = r,
                "nothing in the source after the stamp in the resume file: nothing to \
                 publish (delete the file to publish the source from its start)");
        } else {
            tracing::info!(file = %p.display(), after_ns = r, kept = samples.len(),
                "resuming after the stamp in the resume file");
        }
    }
    if config.start_ns.is_some() || config.end_ns.is_some() {
        tracing::info!(
            start_ns = ?config.start_ns,
            end_ns = ?config.end_ns,
            kept = samples.len(),
            "IMU time window"
        );
    }

    // The health task stops when the run does or on shutdown, whichever
    // comes first, and sends the final counts before it ends.
    let interrupted = isfm_bus::with_health(
        session,
        &config.vehicle,
        &counters,
        publish(session, &config, &samples, &counters, shutdown),
        isfm_bus::finished_or_stopped,
    )
    .await?;
    let health = counters.snapshot();
    Ok(IngestReport {
        published: health.published,
        health,
        interrupted,
    })
}

/// The publishing loop; `Ok(true)` when shutdown cut it short.
async fn publish(
    session: &isfm_bus::Session,
    config: &IngestConfig,
    samples: &[ImuSample],
    counters: &HealthCounters,
    mut shutdown: Shutdown,
) -> Result<bool, IngestError> {
    let mut publisher = TypedPublisher::<ImuSample>::with_congestion(
        session,
        isfm_proto::topics::imu(&config.vehicle),
        config.pacing.congestion(),
    )
    .await?
    .with_counters(counters);
    let mut drain =
        isfm_bus::Drain::start(session, &config.vehicle, SERVICE, config.drain_timeout).await?;
    publisher
        .wait_for_subscriber_or_warn(config.wait_for_subscriber)
        .await?;
    counters.set_status("publishing");
    let mut last_stamp = i64::MIN;
    let mut checker = ImuChecker::new(config.max_gap);
    let mut pacer = Pacer::new(config.pacing);
    let mut progress = config.resume.clone().map(resume::Progress::new);
    for sample in samples {
        if shutdown.is_shutdown() {
            return Ok(true);
        }
        counters.received();
        match checker.check(sample) {
            Verdict::Invalid(cause) => {
                if counters.invalid(cause) {
                    tracing::warn!(
                        stamp_ns = sample.stamp_ns,
                        cause,
                        "dropping IMU sample (logged once per cause)"
                    );
                }
                continue;
            }
            Verdict::Gap(gap_ns) => {
                if counters.dropped("time_gap") {
                    tracing::warn!(
                        stamp_ns = sample.stamp_ns,
                        gap_ms = gap_ns as f64 * 1e-6,
                        "gap in the IMU stream (logged once)"
                    );
                }
            }
            Verdict::Ok => {}
        }
        if !pacer.wait(sample.stamp_ns, &mut shutdown).await {
            return Ok(true);
        }
        publisher.put(sample).await?;
        counters.stamp(sample.stamp_ns);
        last_stamp = last_stamp.max(sample.stamp_ns);
        if let Some(p) = &mut progress {
            p.published(sample.stamp_ns);
        }
    }
    counters.set_status("waiting for the consumers to drain");
    drain.finish(last_stamp).await;
    if let (Some(p), Some(last)) = (&mut progress, samples.last()) {
        p.finished(last.stamp_ns);
    }
    Ok(false)
}
