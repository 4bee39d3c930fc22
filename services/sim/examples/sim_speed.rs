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
        println!(
            "{scenario:>8}: {duration} s in {:.3} s; visible/frame mean {:.0} min {}; \
             features/frame mean {:.0} min {}; {} tracks, mean length {:.1} frames",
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
