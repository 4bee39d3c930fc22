//! Seeded simulations through the harness, the way `isfm montecarlo` runs
//! one seed, with the options these tests vary.
#![allow(dead_code)]

use isfm_dataset::CalibPrior;
use isfm_filter::FilterConfig;
use isfm_offline::run::{run, GravityStart, RunOptions, RunResult};
use isfm_offline::RunInput;
use isfm_proto::StatusFlags;
use isfm_sim::{simulate, Scenario, SimConfig};

/// `duration_s` of `scenario`, seed `seed`, with the defaults.
pub fn sim(scenario: Scenario, duration_s: f64, seed: u64) -> RunInput {
    simulated(&SimConfig::new(scenario, duration_s, seed))
}

/// A simulation as configured.
pub fn simulated(config: &SimConfig) -> RunInput {
    RunInput::from_sim(simulate(config).expect("simulation"))
}

/// Known calibration and gravity, the filter as `filter` says.
pub fn known(input: &RunInput, filter: FilterConfig) -> RunOptions {
    RunOptions {
        cams: input.camera_indices(),
        calib_prior: CalibPrior::Truth,
        gravity: GravityStart::Truth,
        filter,
        ..RunOptions::default()
    }
}

/// Runs, and prints the figures a failure would want.
pub fn go(name: &str, input: &RunInput, opts: &RunOptions) -> RunResult {
    let r = run(input, opts).expect("run");
    let s = &r.summary;
    eprintln!(
        "{name}: ATE {:?} m, final {:?} m, NEES pos {:?} rot {:?}, calib {:?}° {:?} m, gravity {:?}°, stats {:?}",
        s.ate_rmse_m,
        s.final_position_error_m,
        s.nees_pos,
        s.nees_rot,
        s.calib_rot_err_deg,
        s.calib_trans_err_m,
        s.gravity_dir_err_deg,
        r.stats
    );
    r
}

/// The state's flags over the run: (seconds from the start, flags).
pub fn flags_over_time(r: &RunResult) -> Vec<(f64, StatusFlags)> {
    let t0 = r.states.first().map_or(0, |s| s.stamp_ns);
    r.states
        .iter()
        .map(|s| ((s.stamp_ns - t0) as f64 * 1e-9, s.flags))
        .collect()
}

/// A figure the run must have.
pub fn fig(x: Option<f64>, what: &str) -> f64 {
    x.unwrap_or_else(|| panic!("the run has no {what}"))
}
