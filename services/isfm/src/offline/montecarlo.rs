//! `isfm montecarlo`: N seeded simulations, each run through the filter,
//! and the mean / median / max of every summary figure.

use super::run::{run, GravityStart, RunInput, RunOptions, Summary};
use anyhow::Context;
use isfm_estimator::prior::CalibPrior;
use isfm_sim::{simulate, Scenario, SimConfig};
use serde::Serialize;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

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
    #[arg(long, value_enum, default_value = "accel")]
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

/// Mean, median and max of one figure over the runs that have it.
#[derive(Clone, Debug, Serialize)]
pub struct FieldStats {
    /// The summary field.
    pub field: String,
    /// Runs with the field.
    pub runs: usize,
    /// Mean.
    pub mean: f64,
    /// Median.
    pub median: f64,
    /// Maximum.
    pub max: f64,
}

/// Everything a sweep produced.
#[derive(Clone, Debug, Serialize)]
pub struct MonteCarloReport {
    /// Scenario name.
    pub scenario: String,
    /// Seeds, in order.
    pub seeds: Vec<u64>,
    /// Each run's summary (`None`: the run failed; see `failures`).
    pub runs: Vec<Option<Summary>>,
    /// Why runs failed.
    pub failures: Vec<String>,
    /// Statistics per field.
    pub stats: Vec<FieldStats>,
    /// Fraction of runs whose final calibration error is within
    /// `--converged`.
    pub converged_fraction: f64,
}

/// Runs one seed.
pub fn trial(args: &MonteCarloArgs, seed: u64) -> anyhow::Result<Summary> {
    let scenario = match &args.trajectory {
        Some(p) => Scenario::Trajectory(p.clone()),
        None => args.scenario.parse().map_err(anyhow::Error::msg)?,
    };
    let mut sc = SimConfig::new(scenario, args.duration, seed);
    sc.outlier_fraction = args.outliers;
    sc.dropouts = args.dropout.clone();
    let sim = simulate(&sc).with_context(|| format!("simulating seed {seed}"))?;
    let input = RunInput {
        imu: sim.imu,
        frames: sim.frames,
        groundtruth: sim.groundtruth,
        cameras: sim
            .cameras
            .iter()
            .enumerate()
            .map(|(i, c)| (i as u8, c.clone()))
            .collect(),
        noise: Some(sim.noise),
        points: Some((sim.points, sim.track_points)),
    };
    let opts = RunOptions {
        cams: (0..input.cameras.len() as u8).collect(),
        calib_prior: args.calib_prior.clone(),
        seed,
        no_vision: args.no_vision,
        gravity: args.gravity,
        max_points: args.max_points,
        progress: false,
    };
    Ok(run(&input, &opts)?.summary)
}

/// Runs the sweep.
pub fn sweep(args: &MonteCarloArgs) -> anyhow::Result<MonteCarloReport> {
    let seeds: Vec<u64> = (0..args.trials as u64)
        .map(|i| args.first_seed + i)
        .collect();
    let results: Mutex<Vec<Option<anyhow::Result<Summary>>>> =
        Mutex::new((0..seeds.len()).map(|_| None).collect());
    let next = AtomicUsize::new(0);
    let bar = indicatif::ProgressBar::new(seeds.len() as u64);
    std::thread::scope(|s| {
        for _ in 0..args.jobs.max(1) {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(&seed) = seeds.get(i) else { break };
                let r = trial(args, seed);
                if let Ok(mut all) = results.lock() {
                    all[i] = Some(r);
                }
                bar.inc(1);
            });
        }
    });
    bar.finish_and_clear();
    let results = results
        .into_inner()
        .map_err(|_| anyhow::anyhow!("a worker panicked"))?;
    let mut runs = Vec::new();
    let mut failures = Vec::new();
    for (seed, r) in seeds.iter().zip(results) {
        match r {
            Some(Ok(s)) => runs.push(Some(s)),
            Some(Err(e)) => {
                failures.push(format!("seed {seed}: {e:#}"));
                runs.push(None);
            }
            None => {
                failures.push(format!("seed {seed}: not run"));
                runs.push(None);
            }
        }
    }
    let stats = statistics(&runs);
    let ok: Vec<&Summary> = runs.iter().flatten().collect();
    let converged = ok
        .iter()
        .filter(|s| {
            s.calib_rot_err_deg.is_some_and(|r| r <= args.converged.0)
                && s.calib_trans_err_m.is_some_and(|t| t <= args.converged.1)
        })
        .count();
    Ok(MonteCarloReport {
        scenario: args
            .trajectory
            .as_ref()
            .map_or(args.scenario.clone(), |p| p.display().to_string()),
        seeds,
        converged_fraction: converged as f64 / ok.len().max(1) as f64,
        runs,
        failures,
        stats,
    })
}

fn statistics(runs: &[Option<Summary>]) -> Vec<FieldStats> {
    let values: Vec<serde_json::Value> = runs
        .iter()
        .flatten()
        .filter_map(|s| serde_json::to_value(s).ok())
        .collect();
    let Some(first) = values.first().and_then(|v| v.as_object()) else {
        return Vec::new();
    };
    let mut fields: Vec<String> = first.keys().cloned().collect();
    // Fields missing from the first run may be in others.
    for v in &values {
        if let Some(o) = v.as_object() {
            for k in o.keys() {
                if !fields.contains(k) {
                    fields.push(k.clone());
                }
            }
        }
    }
    let mut out = Vec::new();
    for f in fields {
        let mut xs: Vec<f64> = values
            .iter()
            .filter_map(|v| v.get(&f).and_then(|x| x.as_f64()))
            .filter(|x| x.is_finite())
            .collect();
        if xs.is_empty() {
            continue;
        }
        xs.sort_by(f64::total_cmp);
        let n = xs.len();
        let median = if n % 2 == 1 {
            xs[n / 2]
        } else {
            0.5 * (xs[n / 2 - 1] + xs[n / 2])
        };
        out.push(FieldStats {
            field: f,
            runs: n,
            mean: xs.iter().sum::<f64>() / n as f64,
            median,
            max: xs[n - 1],
        });
    }
    out
}

/// `isfm montecarlo`.
pub fn run_cli(args: MonteCarloArgs) -> anyhow::Result<()> {
    let report = sweep(&args)?;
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
