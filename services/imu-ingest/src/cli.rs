//! `isfm imu-ingest`.

use crate::{IngestConfig, Pacing};
use anyhow::Context;
use isfm_bus::{Shutdown, ZenohArgs};
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `isfm imu-ingest`.
#[derive(Clone, Debug, clap::Args)]
pub struct ImuIngestArgs {
    /// An EuRoC IMU csv (`#timestamp [ns],w_RS_S_x …`) or a dataset folder
    /// holding `mav0/imu0/data.csv`.
    #[arg(value_name = "SOURCE")]
    pub source: PathBuf,
    /// Publish at the dataset's timing times this factor (1 = real time).
    #[arg(long, default_value_t = 1.0, conflicts_with = "flat_out")]
    pub rate: f64,
    /// Publish as fast as the bus takes the samples.
    #[arg(long)]
    pub flat_out: bool,
    /// An interval between samples longer than this, ms, is counted as a
    /// gap on the health topic.
    #[arg(long, default_value_t = 50.0, value_name = "MS")]
    pub max_gap_ms: f64,
    /// Wait up to this many seconds for a subscriber before the first
    /// sample (0: start at once).
    #[arg(long, default_value_t = 0.0, value_name = "S")]
    pub wait_for_subscriber: f64,
    /// Publish only the samples stamped at or after this time, ns (the
    /// sensor clock, as in the csv).
    #[arg(long, value_name = "NS", allow_negative_numbers = true)]
    pub start_ns: Option<i64>,
    /// Publish only the samples stamped at or before this time, ns.
    #[arg(long, value_name = "NS", allow_negative_numbers = true)]
    pub end_ns: Option<i64>,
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
            pacing: Pacing::new(self.rate, self.flat_out).map_err(anyhow::Error::msg)?,
            max_gap: secs("--max-gap-ms", self.max_gap_ms * 1e-3)?,
            wait_for_subscriber: match self.wait_for_subscriber {
                0.0 => None,
                s => Some(secs("--wait-for-subscriber", s)?),
            },
            start_ns: self.start_ns,
            end_ns: self.end_ns,
        })
    }
}

/// `isfm imu-ingest`: publishes the source until its end or ctrl-c.
pub fn run_cli(args: ImuIngestArgs) -> anyhow::Result<()> {
    let config = args.config()?;
    isfm_bus::with_session(&args.zenoh, |session| async move {
        let report = crate::run(&session, config, Shutdown::ctrl_c())
            .await
            .with_context(|| format!("imu-ingest from {}", args.source.display()))?;
        tracing::info!(published = report.published, invalid = ?report.health.invalid,
            dropped = ?report.health.dropped, interrupted = report.interrupted, "imu-ingest done");
        Ok(())
    })
}
