//! `isfm montecarlo`: seeded simulations of a scenario through the
//! filter, and a table of their summaries.

use isfm_dataset::CalibPrior;
use isfm_estimator::ConfigArgs;
use isfm_offline::montecarlo::{
    run_sweep, standard_sweep, sweep, MonteCarloOptions, MonteCarloReport,
};
use isfm_offline::run::GravityStart;
use isfm_sim::cli::SimKnobs;
use std::io::Write;
use std::path::PathBuf;

/// `isfm montecarlo` arguments.
#[derive(Debug, clap::Args)]
pub struct MonteCarloArgs {
    /// Scenario: circle, generic, planar, cruise, rotation, still.
    #[arg(long, default_value = "generic")]
    pub scenario: String,
    /// A TUM trajectory instead of a scenario.
    #[arg(long)]
    pub trajectory: Option<PathBuf>,
    /// Number of seeded runs (seeds `--first-seed`, `--first-seed + 1`, …).
    #[arg(long, default_value_t = 20)]
    pub trials: usize,
    /// First seed.
    #[arg(long, default_value_t = 1)]
    pub first_seed: u64,
    /// Runs in parallel.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Simulated time per run, s.
    #[arg(long, default_value_t = 60.0)]
    pub duration: f64,
    /// The simulated rig: rates, noise, features, outliers, dropouts,
    /// start, time offset (as `isfm sim` takes them).
    #[command(flatten)]
    pub rig: SimKnobs,
    /// Where the camera-IMU calibration starts: truth | perturbed:DEG,M.
    #[arg(long, default_value = "truth")]
    pub calib_prior: CalibPrior,
    /// How gravity starts.
    #[arg(long, default_value = "accel", value_name = "accel|truth")]
    pub gravity: GravityStart,
    /// Inertial only.
    #[arg(long)]
    pub no_vision: bool,
    /// Points in the state [default: the configuration's, 45].
    #[arg(long)]
    pub max_points: Option<usize>,
    /// The filter's configuration.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// A run counts as converged when its final calibration error is below
    /// ROT_DEG,TRANS_M.
    #[arg(long, default_value = "0.5,0.02", value_parser = parse_pair)]
    pub converged: (f64, f64),
    /// Every run's summary and the statistics as JSON: `--json` on stdout
    /// instead of the table, `--json FILE` into FILE as well.
    #[command(flatten)]
    pub json: isfm_bus::JsonArgs,
    /// Sweep one factor at a time around these options: camera rate 10 /
    /// 20 / 30 Hz, IMU rate 100 / 200 / 400 / 800 Hz, pixel noise 0.3 /
    /// 1.0 / 1.5 px, and a start --sweep-start seconds into the motion;
    /// prints one table of ATE and NEES per cell.
    #[arg(long)]
    pub sweep: bool,
    /// With --sweep: how far into the motion its "in motion" cell starts, s.
    #[arg(long, value_name = "S", default_value_t = 20.0)]
    pub sweep_start: f64,
}

fn parse_pair(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("{s:?}: expected A,B"))?;
    let a: f64 = a
        .trim()
        .parse()
        .map_err(|_| format!("{a:?} is not a number"))?;
    let b: f64 = b
        .trim()
        .parse()
        .map_err(|_| format!("{b:?} is not a number"))?;
    if !(a.is_finite() && b.is_finite()) {
        return Err(format!("{s:?}: not finite"));
    }
    Ok((a, b))
}

/// `isfm montecarlo`.
pub fn run_cli(args: MonteCarloArgs) -> anyhow::Result<()> {
    if args.sweep {
        return sweep_cli(&args);
    }
    let report = sweep(&args.options()?)?;
    let mut out = args.json.table();
    writeln!(
        out,
        "{} runs of {} ({} s each), calibration prior {:?}, gravity {:?}{}",
        report.seeds.len(),
        report.scenario,
        args.duration,
        args.calib_prior,
        args.gravity,
        if args.no_vision {
            ", inertial only"
        } else {
            ""
        }
    )?;
    writeln!(
        out,
        "{:<26} {:>5} {:>12} {:>12} {:>12}",
        "field", "runs", "mean", "median", "max"
    )?;
    for s in &report.stats {
        writeln!(
            out,
            "{:<26} {:>5} {:>12.5} {:>12.5} {:>12.5}",
            s.field, s.runs, s.mean, s.median, s.max
        )?;
    }
    writeln!(
        out,
        "converged (calibration within {}°, {} m): {:.0} %",
        args.converged.0,
        args.converged.1,
        100.0 * report.converged_fraction
    )?;
    // The flags the runs ended with, from the state: what a user would
    // have been told not to trust.
    let mut flagged: std::collections::BTreeMap<&str, usize> = Default::default();
    let finished: Vec<_> = report.runs.iter().flatten().collect();
    for r in &finished {
        for name in &r.unconverged {
            *flagged.entry(name.as_str()).or_default() += 1;
        }
    }
    if !flagged.is_empty() {
        let list: Vec<String> = flagged
            .iter()
            .map(|(name, n)| format!("{name} {n}/{}", finished.len()))
            .collect();
        writeln!(out, "flagged at the end: {}", list.join(", "))?;
    }
    for f in &report.failures {
        writeln!(out, "failed: {f}")?;
    }
    args.json.write(&report)?;
    if !report.failures.is_empty() {
        anyhow::bail!(
            "{} of {} runs failed",
            report.failures.len(),
            report.seeds.len()
        );
    }
    Ok(())
}

impl MonteCarloArgs {
    /// The sweep these arguments describe.
    pub fn options(&self) -> anyhow::Result<MonteCarloOptions> {
        let settings = self.config.settings()?;
        let mut filter = settings.filter;
        if let Some(n) = self.max_points {
            filter.points.max_points = n;
        }
        Ok(MonteCarloOptions {
            scenario: self.scenario.clone(),
            trajectory: self.trajectory.clone(),
            trials: self.trials,
            first_seed: self.first_seed,
            jobs: self.jobs,
            duration: self.duration,
            rig: self.rig.clone(),
            calib_prior: self.calib_prior.clone(),
            gravity: self.gravity,
            no_vision: self.no_vision,
            filter,
            startup: settings.startup,
            keep_imu_noise: settings.imu_given,
            converged: self.converged,
        })
    }
}

/// `isfm montecarlo --sweep`: one table, a row per cell.
fn sweep_cli(args: &MonteCarloArgs) -> anyhow::Result<()> {
    let cells = standard_sweep(&args.options()?, args.sweep_start);
    let results = run_sweep(&cells)?;
    let base = &cells[0].options;
    let mut out = args.json.table();
    writeln!(
        out,

        "sweep of {} around: camera {} Hz, IMU {} Hz, pixel noise {} px, {} features, {} runs of {} s per cell, prior {}",
        base.trajectory
            .as_ref()
            .map_or(base.scenario.clone(), |p| p.display().to_string()),
        base.rig.camera_rate,
        base.rig.imu_rate,
        base.rig.pixel_sigma,
        base.rig.max_features,
        base.trials,
        base.duration,
        base.calib_prior
    )?;
    writeln!(
        out,
        "{:<22} {:>10} {:>10} {:>9} {:>9} {:>10} {:>8}",
        "cell", "ATE med m", "ATE max m", "NEES pos", "NEES rot", "pixel σ px", "failed"
    )?;
    let get = |r: &MonteCarloReport, f: &str, median: bool| {
        r.field(f)
            .map_or(f64::NAN, |s| if median { s.median } else { s.mean })
    };
    for r in &results {
        let rep = &r.report;
        writeln!(
            out,
            "{:<22} {:>10.4} {:>10.4} {:>9.2} {:>9.2} {:>10.2} {:>8}",
            r.name,
            get(rep, "ate_rmse_m", true),
            rep.field("ate_rmse_m").map_or(f64::NAN, |s| s.max),
            get(rep, "nees_pos", false),
            get(rep, "nees_rot", false),
            get(rep, "pixel_sigma_px", true),
            rep.failures.len()
        )?;
    }
    args.json.write(&results)?;
    Ok(())
}
