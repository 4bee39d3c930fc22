//! `isfm montecarlo`: N seeded simulations, each run through the filter,
//! and the mean / median / max of every summary figure.

use crate::input::RunInput;
use crate::run::{run, GravityStart, RunOptions, Summary};
use anyhow::Context;
use isfm_dataset::CalibPrior;
use isfm_filter::startup::HandEyeOptions;
use isfm_filter::FilterConfig;
use isfm_sim::cli::SimKnobs;
use isfm_sim::{simulate, Scenario, SimConfig};
use serde::Serialize;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// What a sweep runs: the scenario, how many seeds, and the options of
/// every run.
#[derive(Clone, Debug)]
pub struct MonteCarloOptions {
    /// Scenario: circle, generic, planar, cruise, rotation, still.
    pub scenario: String,
    /// A TUM trajectory instead of a scenario.
    pub trajectory: Option<PathBuf>,
    /// Number of seeded runs (seeds `first_seed`, `first_seed + 1`, …).
    pub trials: usize,
    /// First seed.
    pub first_seed: u64,
    /// Runs in parallel.
    pub jobs: usize,
    /// Simulated time per run, s.
    pub duration: f64,
    /// The simulated rig (rates, noise, features, outliers, dropouts,
    /// start, time offset).
    pub rig: SimKnobs,
    /// Where the camera-IMU calibration starts.
    pub calib_prior: CalibPrior,
    /// How gravity starts.
    pub gravity: GravityStart,
    /// Inertial only.
    pub no_vision: bool,
    /// The filter's tuning (each run's seed and gravity start set from the
    /// rest; the simulation's IMU noise unless `keep_imu_noise`).
    pub filter: FilterConfig,
    /// The hand-eye start-up.
    pub startup: HandEyeOptions,
    /// Keep `filter`'s IMU noise rather than take the simulation's.
    pub keep_imu_noise: bool,
    /// A run counts as converged when its final calibration error is below
    /// (degrees, metres).
    pub converged: (f64, f64),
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
    /// The filter's tuning the runs started from.
    pub filter: FilterConfig,
}

/// Runs one seed.
pub fn trial(args: &MonteCarloOptions, seed: u64) -> anyhow::Result<Summary> {
    let scenario = match &args.trajectory {
        Some(p) => Scenario::Trajectory(p.clone()),
        None => args.scenario.parse().map_err(anyhow::Error::msg)?,
    };
    let sc = args
        .rig
        .apply(SimConfig::new(scenario, args.duration, seed))?;
    let sim = simulate(&sc).with_context(|| format!("simulating seed {seed}"))?;
    let input = RunInput::from_sim(sim);
    let opts = RunOptions {
        cams: input.camera_indices(),
        calib_prior: args.calib_prior.clone(),
        seed,
        no_vision: args.no_vision,
        gravity: args.gravity,
        filter: args.filter.clone(),
        startup: args.startup.clone(),
        keep_imu_noise: args.keep_imu_noise,
        progress: false,
    };
    Ok(run(&input, &opts)?.summary)
}

/// Runs the sweep.
pub fn sweep(args: &MonteCarloOptions) -> anyhow::Result<MonteCarloReport> {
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
        filter: args.filter.clone(),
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

/// One cell of a sweep: which factor it varies, and its options.
#[derive(Clone, Debug)]
pub struct SweepCell {
    /// What the cell changes from the base, e.g. `camera 10 Hz`.
    pub name: String,
    /// The cell's options.
    pub options: MonteCarloOptions,
}

/// The standard sweep around `base`, one factor at a time: the camera
/// rate (10, 20, 30 Hz), the IMU rate (100, 200, 400, 800 Hz), the pixel
/// noise (0.3, 0.7, 1.0, 1.5 px) and the start (at rest, or `start_s`
/// into the motion). The base cell keeps `base` as it is.
pub fn standard_sweep(base: &MonteCarloOptions, start_s: f64) -> Vec<SweepCell> {
    let mut cells = vec![SweepCell {
        name: "base".to_owned(),
        options: base.clone(),
    }];
    let mut vary = |name: String, f: &dyn Fn(&mut SimKnobs)| {
        let mut options = base.clone();
        f(&mut options.rig);
        cells.push(SweepCell { name, options });
    };
    for hz in [10.0, 30.0] {
        vary(format!("camera {hz} Hz"), &|r| r.camera_rate = hz);
    }
    for hz in [100.0, 400.0, 800.0] {
        vary(format!("IMU {hz} Hz"), &|r| r.imu_rate = hz);
    }
    for px in [0.3, 1.0, 1.5] {
        vary(format!("pixel noise {px} px"), &|r| r.pixel_sigma = px);
    }
    vary(format!("start {start_s} s in"), &|r| r.start = start_s);
    cells
}

/// A sweep's cell with its report.
#[derive(Clone, Debug, Serialize)]
pub struct SweepResult {
    /// The cell.
    pub name: String,
    /// Its Monte Carlo.
    pub report: MonteCarloReport,
}

impl MonteCarloReport {
    /// The statistics of one summary field, if any run has it.
    pub fn field(&self, name: &str) -> Option<&FieldStats> {
        self.stats.iter().find(|s| s.field == name)
    }
}

/// Runs every cell.
pub fn run_sweep(cells: &[SweepCell]) -> anyhow::Result<Vec<SweepResult>> {
    cells
        .iter()
        .map(|c| {
            Ok(SweepResult {
                name: c.name.clone(),
                report: sweep(&c.options).with_context(|| format!("sweep cell {}", c.name))?,
            })
        })
        .collect()
}
