//! How long a run takes: `cargo run --release -p isfm-sim --example
//! sim_speed [SECONDS [FILE.tum ...]]` simulates every analytic scenario
//! and each trajectory file (the whole file), writes nothing, and prints
//! the time and what the cameras saw.

use isfm_sim::{simulate, Scenario, SimConfig};
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let duration: f64 = match std::env::args().nth(1) {
        Some(s) => s.parse()?,
        None => 60.0,
    };
    let files = std::env::args().skip(2).map(|f| {
        let s = Scenario::Trajectory(f.into());
        let d = isfm_sim::motion(&SimConfig::new(s.clone(), 0.0, 1))?
            .max_duration_s()
            .unwrap_or(duration);
        anyhow::Ok((s, d))
    });
    let analytic = [
        Scenario::Generic,
        Scenario::Circle,
        Scenario::Planar,
        Scenario::Cruise,
        Scenario::Rotation,
        Scenario::Still,
    ]
    .map(|s| Ok((s, duration)));
    for run in analytic.into_iter().chain(files) {
        let (scenario, duration) = run?;
        let config = SimConfig::new(scenario.clone(), duration, 1);
        let t = Instant::now();
        let sim = simulate(&config)?;
        let s = &sim.stats;
        let norm = |v: [f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let max_w = sim
            .imu
            .iter()
            .map(|m| norm(m.gyro_rad_s))
            .fold(0.0, f64::max);
        let max_f = sim
            .imu
            .iter()
            .map(|m| norm(m.accel_m_s2))
            .fold(0.0, f64::max);
        println!(
            "{scenario:>8}: {duration} s in {:.3} s; visible/frame mean {:.0} min {}; \
             features/frame mean {:.0} min {}; {} tracks, mean length {:.1} frames; \
             max |gyro| {max_w:.2} rad/s, max |accel| {max_f:.1} m/s²",
            t.elapsed().as_secs_f64(),
            s.visible_mean,
            s.visible_min,
            s.features_mean,
            s.features_min,
            s.tracks,
            s.mean_track_len
        );
    }
    Ok(())
}
