//! `isfm eval`: ATE and RPE of an estimated TUM trajectory against ground
//! truth, with evo's association and alignment, printed as a table or as
//! JSON.

use crate::align::Alignment;
use crate::stats::ErrorStats;
use crate::trajectory::{ate, rpe, Associated, AteResult, RpeDelta, RpeResult};
use anyhow::{bail, Context};
use isfm_dataset::tum::{self, StampedPose};
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Arguments of `isfm eval`.
#[derive(clap::Args, Debug, Clone)]
pub struct EvalArgs {
    /// Reference (ground-truth) trajectory: TUM, or EuRoC csv when the name
    /// ends in `.csv` (a dataset's `state_groundtruth_estimate0/data.csv`
    /// as it is). Like evo's first file, it is the one the estimate is
    /// aligned to.
    #[arg(long)]
    pub gt: PathBuf,
    /// Estimated trajectory: TUM, or EuRoC csv when the name ends in
    /// `.csv`.
    #[arg(long)]
    pub est: PathBuf,
    /// How the estimate is aligned before the errors are taken: se3 is
    /// `evo_ape -a`, sim3 `-a -s`, scale `-s`, posyaw yaw and translation
    /// only (gravity-aligned worlds), none no alignment.
    #[arg(long, value_enum, default_value = "se3")]
    pub align: Alignment,
    /// Largest time difference for pairing poses, seconds (evo's
    /// `--t_max_diff`).
    #[arg(long, default_value_t = 0.01)]
    pub max_diff: f64,
    /// Added to the estimate's stamps before pairing, seconds (evo's
    /// `--t_offset`).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub offset: f64,
    /// RPE spacing in poses (evo's `--delta N --delta_unit f`).
    #[arg(long, default_value_t = 1, conflicts_with = "delta_m")]
    pub delta: usize,
    /// RPE spacing in metres of path instead (evo's `--delta_unit m`).
    #[arg(long)]
    pub delta_m: Option<f64>,
    /// `--json`: the report as JSON on stdout instead of the table;
    /// `--json FILE`: into FILE as well as the table.
    #[command(flatten)]
    pub json: isfm_bus::JsonArgs,
    /// Exit with an error (after the report) when the ATE's translation
    /// RMSE is larger than this, m: a gate for scripts and CI.
    #[arg(long, value_name = "M")]
    pub max_ate: Option<f64>,
}

/// Everything `isfm eval` computes, as its JSON output.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Reference file.
    pub reference: PathBuf,
    /// Its usable poses.
    pub reference_poses: usize,
    /// Estimate file.
    pub estimate: PathBuf,
    /// Its usable poses.
    pub estimate_poses: usize,
    /// Pairing tolerance, s.
    pub max_diff_s: f64,
    /// Offset added to the estimate's stamps, s.
    pub offset_s: f64,
    /// Absolute trajectory error.
    pub ate: AteResult,
    /// Relative pose error.
    pub rpe: RpeResult,
}

fn load(path: &Path, what: &str) -> anyhow::Result<Vec<StampedPose>> {
    let loaded = tum::read_any(path)
        .with_context(|| format!("reading the {what} trajectory {}", path.display()))?;
    if let Some(report) = loaded.rejected_report(path) {
        eprintln!("warning: {report}");
    }
    Ok(loaded.rows)
}

/// Computes the report for `args` (reads the two files).
pub fn evaluate(args: &EvalArgs) -> anyhow::Result<EvalReport> {
    if args.max_diff.is_nan() || args.max_diff < 0.0 || !args.offset.is_finite() {
        bail!("--max-diff must be a non-negative number and --offset finite");
    }
    let delta = match args.delta_m {
        Some(m) if m > 0.0 && m.is_finite() => RpeDelta::Meters(m),
        Some(m) => bail!("--delta-m must be a positive number of metres, not {m}"),
        None if args.delta == 0 => bail!("--delta must be at least 1"),
        None => RpeDelta::Frames(args.delta),
    };
    let reference = load(&args.gt, "reference")?;
    let estimate = load(&args.est, "estimated")?;
    let assoc = Associated::new(&reference, &estimate, args.max_diff, args.offset)
        .context("associating the trajectories by time")?;
    let ate = ate(&assoc.reference, &assoc.estimate, args.align).context("computing the ATE")?;
    let rpe =
        rpe(&assoc.reference, &assoc.estimate, delta, args.align).context("computing the RPE")?;
    Ok(EvalReport {
        reference: args.gt.clone(),
        reference_poses: reference.len(),
        estimate: args.est.clone(),
        estimate_poses: estimate.len(),
        max_diff_s: args.max_diff,
        offset_s: args.offset,
        ate,
        rpe,
    })
}

fn alignment_title(a: Alignment) -> &'static str {
    match a {
        Alignment::None => "not aligned",
        Alignment::Se3 => "with SE(3) Umeyama alignment",
        Alignment::Sim3 => "with Sim(3) Umeyama alignment",
        Alignment::Scale => "scale corrected",
        Alignment::PosYaw => "with position and yaw alignment",
    }
}

/// The report as the tables `isfm eval` prints.
pub fn format_report(r: &EvalReport) -> String {
    let mut out = String::new();
    out += &format!(
        "reference {} ({} poses), estimate {} ({} poses)\n",
        r.reference.display(),
        r.reference_poses,
        r.estimate.display(),
        r.estimate_poses
    );
    let t = &r.ate.transform;
    out += &format!(
        "{} pairs (max. time diff {} s, offset {} s); {}, scale {:.9}\n\n",
        r.ate.pairs,
        r.max_diff_s,
        r.offset_s,
        alignment_title(r.ate.alignment),
        t.scale
    );
    out += &format!(
        "{:>8}  {:>14}  {:>14}  {:>14}  {:>14}\n",
        "", "APE trans (m)", "APE rot (deg)", "RPE trans (m)", "RPE rot (deg)"
    );
    let cols: [&ErrorStats; 4] = [
        &r.ate.translation_m,
        &r.ate.rotation_deg,
        &r.rpe.translation_m,
        &r.rpe.rotation_deg,
    ];
    type Row = (&'static str, fn(&ErrorStats) -> f64);
    // evo's order (alphabetical), so the tables read side by side.
    let rows: [Row; 7] = [
        ("max", |s| s.max),
        ("mean", |s| s.mean),
        ("median", |s| s.median),
        ("min", |s| s.min),
        ("rmse", |s| s.rmse),
        ("sse", |s| s.sse),
        ("std", |s| s.std),
    ];
    for (name, f) in rows {
        out += &format!("{name:>8}");
        for c in cols {
            out += &format!("  {:>14.6}", f(c));
        }
        out += "\n";
    }
    out += &format!(
        "\nRPE: {} consecutive pairs, delta {}\n",
        r.rpe.pairs, r.rpe.delta
    );
    out
}

/// Runs `isfm eval`.
pub fn run_cli(args: EvalArgs) -> anyhow::Result<()> {
    use std::io::Write;
    let report = evaluate(&args)?;
    match args
        .json
        .table()
        .write_all(format_report(&report).as_bytes())
    {
        // `isfm eval … | head` closing the pipe early is not an error.
        Err(e) if e.kind() == std::io::ErrorKind::BrokenPipe => {}
        r => r.context("writing the report")?,
    }
    args.json.write(&report)?;
    if let Some(max) = args.max_ate {
        let rmse = report.ate.translation_m.rmse;
        // A NaN RMSE fails the gate too.
        anyhow::ensure!(
            rmse <= max,
            "ATE {rmse:.4} m is over --max-ate {max} m ({} pose pairs)",
            report.ate.pairs
        );
    }
    Ok(())
}

/// Arguments of `isfm validator`.
#[derive(clap::Args, Debug, Clone)]
pub struct ValidatorArgs {
    /// Reference camera mounting: a calibration file (an EuRoC
    /// `sensor.yaml`, a Kalibr or OpenVINS camchain with all its cameras,
    /// or isfm's own `calibration.yaml`); repeat for more, camera 0 first.
    /// Without it no calibration error is given.
    #[arg(long = "reference-calib", value_name = "FILE")]
    pub reference_calib: Vec<PathBuf>,
    /// Shortest interval between two metrics messages, seconds.
    #[arg(long, default_value_t = 0.2, value_name = "S")]
    pub period: f64,
    /// Largest ground-truth gap interpolated across, ms.
    #[arg(long, default_value_t = 100.0, value_name = "MS")]
    pub max_gt_gap_ms: f64,
    /// Keep the running sums of the metrics in FILE (replaced with each
    /// metrics message), and go on from the ones in it when it is there: a
    /// restarted validator goes on with the run's metrics, in the relation
    /// of the two worlds taken at the run's start, instead of starting
    /// them over from its own first pair (which hides the drift so far).
    /// Not with `--live` (yet): refused there rather than ignored.
    #[arg(long, value_name = "FILE", conflicts_with = "live")]
    pub resume: Option<PathBuf>,
    /// How to reach the bus.
    #[command(flatten)]
    pub zenoh: isfm_bus::ZenohArgs,
}

impl ValidatorArgs {
    /// The service configuration these arguments describe (reads the
    /// reference calibration files).
    pub fn config(&self) -> anyhow::Result<crate::service::ValidatorConfig> {
        // Any calibration file isfm reads (a EuRoC sensor.yaml, a Kalibr
        // or OpenVINS camchain, isfm's own calibration.yaml), its cameras
        // in order, file after file.
        let mut reference_body_from_camera = Vec::new();
        for p in &self.reference_calib {
            let cams = isfm_dataset::calibration::read_cameras(p, 0.0)
                .with_context(|| format!("reading the reference calibration {}", p.display()))?;
            reference_body_from_camera.extend(cams.into_iter().map(|c| c.sensor.body_from_camera));
        }
        let period = std::time::Duration::try_from_secs_f64(self.period)
            .with_context(|| format!("--period {} is not a duration", self.period))?;
        if period.is_zero() {
            bail!("--period must be positive");
        }
        if !(self.max_gt_gap_ms.is_finite() && self.max_gt_gap_ms > 0.0) {
            bail!("--max-gt-gap-ms must be a positive number");
        }
        Ok(crate::service::ValidatorConfig {
            vehicle: self.zenoh.vehicle.clone(),
            running: crate::running::RunningConfig {
                reference_body_from_camera,
                max_gt_gap_ns: (self.max_gt_gap_ms * 1e6).round() as i64,
                ..Default::default()
            },
            period,
        })
    }
}

/// `isfm validator`: compares state and ground truth on the bus until
/// ctrl-c.
pub fn run_validator(args: ValidatorArgs) -> anyhow::Result<()> {
    let config = args.config()?;
    let resume = args.resume.clone();
    isfm_bus::run_cli(&args.zenoh, "validator", |session, shutdown| async move {
        crate::service::run_with_resume(&session, config, resume, shutdown).await
    })
}
