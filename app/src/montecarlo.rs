//! `isfm montecarlo`: seeded simulations of a scenario through the
//! filter, and a table of their summaries.

use anyhow::Context;
use isfm_dataset::CalibPrior;
use isfm_offline::montecarlo::{sweep, MonteCarloOptions};
use isfm_offline::run::GravityStart;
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
    /// Fraction of gross outlier tracks.
    #[arg(long, default_value_t = 0.0)]
    pub outliers: f64,
    /// A vision dropout: START,LEN in seconds (repeatable).
    #[arg(long, value_parser = parse_dropout)]
    pub dropout: Vec<(f64, f64)>,
    /// Where the camera-IMU calibration starts: truth | perturbed:DEG,M.
    #[arg(long, default_value = "truth")]
    pub calib_prior: CalibPrior,
    /// How gravity starts.
    #[arg(long, default_value = "accel", value_name = "accel|truth")]
    pub gravity: GravityStart,
    /// Inertial only.
    #[arg(long)]
    pub no_vision: bool,
    /// Points in the state.
    #[arg(long, default_value_t = 45)]
    pub max_points: usize,
    /// A run counts as converged when its final calibration error is below
    /// ROT_DEG,TRANS_M.
    #[arg(long, default_value = "0.5,0.02", value_parser = parse_pair)]
    pub converged: (f64, f64),
    /// Write every run's summary and the statistics here as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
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

fn parse_dropout(s: &str) -> Result<(f64, f64), String> {
    let (a, b) = parse_pair(s)?;
    if a < 0.0 || b <= 0.0 {
        return Err(format!("{s:?}: need START ≥ 0 and LEN > 0"));
    }
    Ok((a, b))
}

/// `isfm montecarlo`.
pub fn run_cli(args: MonteCarloArgs) -> anyhow::Result<()> {
    let report = sweep(&args.options())?;
    println!(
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
    );
    println!(
        "{:<26} {:>5} {:>12} {:>12} {:>12}",
        "field", "runs", "mean", "median", "max"
    );
    for s in &report.stats {
        println!(
            "{:<26} {:>5} {:>12.5} {:>12.5} {:>12.5}",
            s.field, s.runs, s.mean, s.median, s.max
        );
    }
    println!(
        "converged (calibration within {}°, {} m): {:.0} %",
        args.converged.0,
        args.converged.1,
        100.0 * report.converged_fraction
    );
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
        println!("flagged at the end: {}", list.join(", "));
    }
    for f in &report.failures {
        println!("failed: {f}");
    }
    if let Some(p) = &args.json {
        std::fs::write(p, serde_json::to_string_pretty(&report)? + "\n")
            .with_context(|| format!("writing {}", p.display()))?;
    }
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
    pub fn options(&self) -> MonteCarloOptions {
        MonteCarloOptions {
            scenario: self.scenario.clone(),
            trajectory: self.trajectory.clone(),
            trials: self.trials,
            first_seed: self.first_seed,
            jobs: self.jobs,
            duration: self.duration,
            outliers: self.outliers,
            dropout: self.dropout.clone(),
            calib_prior: self.calib_prior.clone(),
            gravity: self.gravity,
            no_vision: self.no_vision,
            max_points: self.max_points,
            converged: self.converged,
        }
    }
}
