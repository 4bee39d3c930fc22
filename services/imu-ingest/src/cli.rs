//! `isfm imu-ingest`.

use crate::IngestConfig;
use anyhow::Context;
use isfm_bus::{PacingArgs, ZenohArgs};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `isfm imu-ingest`.
#[derive(Clone, Debug, clap::Args)]
pub struct ImuIngestArgs {
    /// An EuRoC IMU csv (`#timestamp [ns],w_RS_S_x …`) or a dataset folder
    /// holding `mav0/imu0/data.csv`.
    #[arg(value_name = "SOURCE")]
    pub source: PathBuf,
    /// How fast to publish.
    #[command(flatten)]
    pub pacing: PacingArgs,
    /// An interval between samples longer than this, ms, is counted as a
    /// gap on the health topic.
    #[arg(long, default_value_t = 50.0, value_name = "MS")]
    pub max_gap_ms: f64,
    /// Publish only the samples stamped at or after this time, ns (the
    /// sensor clock, as in the csv).
    #[arg(long, value_name = "NS", allow_negative_numbers = true)]
    pub start_ns: Option<i64>,
    /// Publish only the samples stamped at or before this time, ns.
    #[arg(long, value_name = "NS", allow_negative_numbers = true)]
    pub end_ns: Option<i64>,
    /// Note in FILE how far the ingest has published (every 50 ms of
    /// sensor time), and go on after the stamp in it when it is there: a
    /// restarted ingest resumes where the killed one stopped instead of
    /// sending the estimator the source from its start again.
    #[arg(long, value_name = "FILE")]
    pub resume: Option<PathBuf>,
    /// How to reach the bus.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

impl ImuIngestArgs {
    /// The service configuration these arguments describe.
    pub fn config(&self) -> anyhow::Result<IngestConfig> {
        let secs = |what: &str, s: f64| {
            Duration::try_from_secs_f64(s).with_context(|| format!("{what} {s} is not a duration"))
        };
        if let (Some(s), Some(e)) = (self.start_ns, self.end_ns) {
            anyhow::ensure!(s <= e, "--start-ns {s} is after --end-ns {e}");
        }
        Ok(IngestConfig {
            vehicle: self.zenoh.vehicle.clone(),
            source: self.source.clone(),
            pacing: self.pacing.pacing()?,
            max_gap: secs("--max-gap-ms", self.max_gap_ms * 1e-3)?,
            wait_for_subscriber: self.pacing.wait_for_subscriber()?,
            drain_timeout: self.pacing.drain_timeout()?,
            start_ns: self.start_ns,
            end_ns: self.end_ns,
            resume: self.resume.clone(),
        })
    }
}

/// `isfm imu-ingest`: publishes the source until its end or ctrl-c.
pub fn run_cli(args: ImuIngestArgs) -> anyhow::Result<()> {
    let config = args.config()?;
    let what = format!("imu-ingest from {}", args.source.display());
    isfm_bus::run_cli(&args.zenoh, &what, |session, shutdown| async move {
        crate::run(&session, config, shutdown).await
    })
}
