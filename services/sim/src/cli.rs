//! `isfm sim`: run a scenario and write it as an EuRoC dataset.

use crate::{simulate_with_progress, write_dataset, Scenario, SimConfig};
use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::Instant;

/// Simulate a rig (IMU + cameras) with ground truth and write it in the
/// EuRoC layout (`mav0/imu0`, `mav0/cam0/features.csv`, ground truth,
/// points, `groundtruth.tum`). The same seed gives the same bytes.
#[derive(Clone, Debug, clap::Args)]
pub struct SimArgs {
    /// Motion: circle (the paper's Fig. 1), generic (exciting, for
    /// calibration), or the degenerate planar, cruise, rotation, still.
    #[arg(long, default_value = "generic")]
    pub scenario: Scenario,
    /// A TUM trajectory (`t tx ty tz qx qy qz qw`, extra columns ignored)
    /// to follow through a C2 spline, instead of --scenario.
    #[arg(long, value_name = "FILE")]
    pub trajectory: Option<PathBuf>,
    /// Seconds to simulate [default: 60, or the whole trajectory file].
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Seed of every random choice.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder (required unless --publish).
    #[arg(long, value_name = "DIR", required_unless_present = "publish")]
    pub out: Option<PathBuf>,
    /// The rig, its noise and what it sees.
    #[command(flatten)]
    pub rig: SimKnobs,
    /// Do not draw a progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Publishing on the bus (--publish and its options).
    #[command(flatten)]
    pub bus: crate::service::PublishArgs,
}

/// Everything about the simulated rig but the motion: shared by `isfm
/// sim` and `isfm montecarlo`.
#[derive(Clone, Debug, clap::Args)]
pub struct SimKnobs {
    /// Fraction of tracks that are gross outliers, 0 to 1.
    #[arg(long, value_name = "F", default_value_t = 0.0)]
    pub outliers: f64,
    /// A window without any features, START,LEN in seconds (repeatable).
    #[arg(long, value_name = "START,LEN", value_parser = parse_dropout)]
    pub dropout: Vec<(f64, f64)>,
    /// Pixel noise σ, px.
    #[arg(long, value_name = "PX", default_value_t = 0.5)]
    pub pixel_sigma: f64,
    /// No IMU white noise, no bias random walk, no pixel noise (standing
    /// still, the IMU then repeats one reading, which the estimator refuses
    /// as a frozen stream unless `[filter.health] frozen_imu_repeats = 0`).
    #[arg(long)]
    pub noiseless: bool,
    /// Zero IMU biases (with --noiseless: perfect readings).
    #[arg(long)]
    pub no_bias: bool,
    /// IMU rate, Hz.
    #[arg(long, value_name = "HZ", default_value_t = 200.0)]
    pub imu_rate: f64,
    /// Camera rate, Hz.
    #[arg(long, value_name = "HZ", default_value_t = 20.0)]
    pub camera_rate: f64,
    /// Add a second camera (EuRoC's stereo pair, 11 cm baseline).
    #[arg(long)]
    pub stereo: bool,
    /// With `--stereo` (implied): the second camera sees what the first
    /// tracks, under the first's track ids, as a stereo tracker matches
    /// them; the estimator takes them as one point with
    /// `[filter.window] stereo = true`.
    #[arg(long)]
    pub stereo_matched: bool,
    /// Use this EuRoC camera `sensor.yaml` (intrinsics, T_BS) instead of
    /// the scenario's camera; repeat for several cameras.
    #[arg(long, value_name = "YAML")]
    pub camera: Vec<PathBuf>,
    /// Most features per image.
    #[arg(long, value_name = "N", default_value_t = 150)]
    pub max_features: usize,
    /// Start this many seconds into the motion (a trajectory file: into
    /// the file), so that the run begins in motion rather than at rest.
    #[arg(long, value_name = "S", default_value_t = 0.0)]
    pub start: f64,
    /// The cameras' clock behind the IMU's, ms: an image taken at IMU time
    /// t is stamped t − MS (Kalibr's timeshift_cam_imu).
    #[arg(
        long,
        value_name = "MS",
        default_value_t = 0.0,
        allow_negative_numbers = true
    )]
    pub time_offset: f64,
    /// 1σ per axis of the gyro's bias, rad/s, drawn once per seed (real
    /// MEMS gyros' are many times the default).
    #[arg(long, value_name = "RAD_S", default_value_t = crate::GYRO_BIAS_SIGMA_RAD_S, value_parser = parse_sigma)]
    pub gyro_bias: f64,
    /// 1σ per axis of the accelerometer's bias, m/s², drawn once per seed.
    #[arg(long, value_name = "M_S2", default_value_t = crate::ACCEL_BIAS_SIGMA_M_S2, value_parser = parse_sigma)]
    pub accel_bias: f64,
    /// Low-pass a recorded trajectory's positions at this frequency, Hz,
    /// before the spline (0: through the recorded poses). The recording's
    /// own noise, differenced twice, otherwise makes an accelerometer
    /// rougher than a real IMU's on the same flight.
    #[arg(long, value_name = "HZ", default_value_t = crate::TRAJECTORY_LOWPASS_HZ, value_parser = parse_sigma)]
    pub trajectory_lowpass: f64,
    /// Rotor vibration on the IMU, RMS per axis, high frequency only:
    /// ACCEL_M_S2,GYRO_RAD_S (a real MAV's: `docs/experiments.md`).
    #[arg(long, value_name = "ACCEL,GYRO", value_parser = parse_vibration)]
    pub vibration: Option<(f64, f64)>,
}

/// An `ACCEL,GYRO` pair of RMS values.
fn parse_vibration(s: &str) -> std::result::Result<(f64, f64), String> {
    let (a, g) = s
        .split_once(',')
        .ok_or_else(|| format!("{s:?}: expected ACCEL_M_S2,GYRO_RAD_S"))?;
    Ok((parse_sigma(a)?, parse_sigma(g)?))
}

/// A σ: finite and not negative.
fn parse_sigma(s: &str) -> std::result::Result<f64, String> {
    s.trim()
        .parse::<f64>()
        .ok()
        .filter(|v| v.is_finite() && *v >= 0.0)
        .ok_or_else(|| format!("{s:?} is not a non-negative number"))
}

impl Default for SimKnobs {
    fn default() -> Self {
        SimKnobs {
            outliers: 0.0,
            dropout: Vec::new(),
            pixel_sigma: 0.5,
            noiseless: false,
            no_bias: false,
            imu_rate: 200.0,
            camera_rate: 20.0,
            stereo: false,
            stereo_matched: false,
            camera: Vec::new(),
            max_features: 150,
            start: 0.0,
            time_offset: 0.0,
            gyro_bias: crate::GYRO_BIAS_SIGMA_RAD_S,
            accel_bias: crate::ACCEL_BIAS_SIGMA_M_S2,
            trajectory_lowpass: crate::TRAJECTORY_LOWPASS_HZ,
            vibration: None,
        }
    }
}

impl SimKnobs {
    /// Applies these to a scenario's configuration.
    pub fn apply(&self, mut c: SimConfig) -> Result<SimConfig> {
        if !self.camera.is_empty() {
            c.cameras = self
                .camera
                .iter()
                .map(|p| {
                    isfm_dataset::yaml::read_camera_sensor(p)
                        .with_context(|| format!("camera {}", p.display()))
                })
                .collect::<Result<_>>()?;
        }
        if self.stereo || self.stereo_matched {
            c = c.with_stereo();
        }
        c.matched_cameras = self.stereo_matched;
        // The same draw as the default's, scaled: a seed's bias keeps its
        // direction whatever its size.
        let scale = |b: [f64; 3], sigma: f64, default: f64| b.map(|x| x * sigma / default);
        c.gyro_bias_rad_s = scale(
            c.gyro_bias_rad_s,
            self.gyro_bias,
            crate::GYRO_BIAS_SIGMA_RAD_S,
        );
        c.accel_bias_m_s2 = scale(
            c.accel_bias_m_s2,
            self.accel_bias,
            crate::ACCEL_BIAS_SIGMA_M_S2,
        );
        if self.no_bias {
            c = c.without_bias();
        }
        c.outlier_fraction = self.outliers;
        c.dropouts = self.dropout.clone();
        c.pixel_sigma_px = self.pixel_sigma;
        c.noiseless = self.noiseless;
        c.imu_rate_hz = self.imu_rate;
        c.camera_rate_hz = self.camera_rate;
        c.max_features = self.max_features;
        c.start_s = self.start;
        c.time_offset_s = self.time_offset * 1e-3;
        c.trajectory_lowpass_hz = self.trajectory_lowpass;
        if let Some((accel, gyro)) = self.vibration {
            c.vibration_accel_m_s2 = accel;
            c.vibration_gyro_rad_s = gyro;
        }
        Ok(c)
    }
}

/// A `START,LEN` pair of seconds.
pub fn parse_dropout(s: &str) -> std::result::Result<(f64, f64), String> {
    let (a, b) = s
        .split_once(',')
        .ok_or_else(|| format!("{s:?}: expected START,LEN in seconds"))?;
    let parse = |x: &str| {
        x.trim()
            .parse::<f64>()
            .ok()
            .filter(|v| v.is_finite() && *v >= 0.0)
            .ok_or_else(|| format!("{x:?} is not a non-negative number of seconds"))
    };
    Ok((parse(a)?, parse(b)?))
}

/// The configuration the arguments describe.
pub fn config_from_args(args: &SimArgs) -> Result<SimConfig> {
    let (scenario, duration) = match &args.trajectory {
        Some(path) => {
            let span = crate::spline::Se3Spline::from_tum(path)?.duration_s() - args.rig.start;
            let d = args.duration.unwrap_or(span);
            if d > span + 1e-9 {
                bail!(
                    "{} lasts {span:.3} s; --duration {d} is longer",
                    path.display()
                );
            }
            (Scenario::Trajectory(path.clone()), d)
        }
        None => (args.scenario.clone(), args.duration.unwrap_or(60.0)),
    };
    args.rig
        .apply(SimConfig::new(scenario, duration, args.seed))
}

/// Runs `isfm sim`.
pub fn run_cli(args: SimArgs) -> Result<()> {
    let config = config_from_args(&args)?;
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        let b = ProgressBar::new(1000);
        b.set_style(
            ProgressStyle::with_template("sim {bar:40} {percent:>3}% {elapsed} (eta {eta})")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        b
    };
    let started = Instant::now();
    let sim = simulate_with_progress(&config, &mut |f| bar.set_position((f * 1000.0) as u64))?;
    if let Some(out) = &args.out {
        bar.set_message("writing");
        write_dataset(out, &sim)
            .with_context(|| format!("writing the dataset to {}", out.display()))?;
    }
    bar.finish_and_clear();
    if args.bus.publish {
        let r = crate::service::run_cli(&sim, &args.bus).context("publishing the run")?;
        let behind: Vec<String> = r
            .behind
            .iter()
            .map(|b| format!("{} (at {})", b.service, b.stamp_ns))
            .collect();
        eprintln!(
            "published {} IMU samples, {} frames, {} ground truth{}{}",
            r.imu,
            r.frames,
            r.groundtruth,
            if r.interrupted { " (interrupted)" } else { "" },
            if behind.is_empty() {
                String::new()
            } else {
                format!(
                    "; not yet handled by {} when the drain timeout ended",
                    behind.join(", ")
                )
            }
        );
    }
    let s = &sim.stats;
    eprintln!(
        "{}: {:.1} s, {} IMU samples, {} camera frames, {} tracks ({} outliers), \
         {:.0} points visible per frame (min {}), {:.0} features (min {}), {} points \
         ({} scattered on demand); {:.2} s; wrote {}",
        config.scenario,
        config.duration_s,
        sim.imu.len(),
        sim.frames.len(),
        s.tracks,
        s.outlier_tracks,
        s.visible_mean,
        s.visible_min,
        s.features_mean,
        s.features_min,
        sim.points.len(),
        s.spawned_points,
        started.elapsed().as_secs_f64(),
        args.out
            .as_ref()
            .map_or("nothing".to_owned(), |p| p.display().to_string())
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        sim: SimArgs,
    }

    fn parse(args: &[&str]) -> std::result::Result<SimArgs, clap::Error> {
        Cli::try_parse_from(std::iter::once("sim").chain(args.iter().copied())).map(|c| c.sim)
    }

    #[test]
    fn arguments_become_the_configuration() {
        let a = parse(&[
            "--scenario",
            "circle",
            "--duration",
            "2.5",
            "--seed",
            "7",
            "--out",
            "x",
            "--outliers",
            "0.2",
            "--dropout",
            "1,0.5",
            "--dropout",
            "2,0.25",
            "--pixel-sigma",
            "1.5",
            "--noiseless",
            "--stereo",
            "--imu-rate",
            "400",
        ])
        .unwrap();
        let c = config_from_args(&a).unwrap();
        assert_eq!(c.scenario, Scenario::Circle);
        assert_eq!((c.duration_s, c.seed, c.imu_rate_hz), (2.5, 7, 400.0));
        assert_eq!(c.dropouts, vec![(1.0, 0.5), (2.0, 0.25)]);
        assert_eq!((c.outlier_fraction, c.pixel_sigma_px), (0.2, 1.5));
        assert!(c.noiseless);
        assert_eq!(c.cameras.len(), 2);
        assert!(parse(&["--scenario", "loop", "--out", "x"]).is_err());
        assert!(parse(&["--dropout", "1", "--out", "x"]).is_err());
        assert!(parse(&["--dropout", "1,-2", "--out", "x"]).is_err());
    }

    #[test]
    fn a_trajectory_longer_than_its_file_is_refused_with_the_span() {
        let dir = tempfile::tempdir().unwrap();
        let tum = dir.path().join("t.tum");
        std::fs::write(
            &tum,
            "0 0 0 0 0 0 0 1\n0.5 1 0 0 0 0 0 1\n1.0 2 0 0 0 0 0 1\n",
        )
        .unwrap();
        let t = tum.to_str().unwrap();
        let a = parse(&["--trajectory", t, "--duration", "5", "--out", "x"]).unwrap();
        let e = config_from_args(&a).unwrap_err().to_string();
        assert!(e.contains("lasts 1.000 s"), "{e}");
        let a = parse(&["--trajectory", t, "--out", "x"]).unwrap();
        assert_eq!(config_from_args(&a).unwrap().duration_s, 1.0);
    }

    #[test]
    fn run_writes_the_dataset() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("run");
        let a = parse(&[
            "--scenario",
            "generic",
            "--duration",
            "1",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ])
        .unwrap();
        run_cli(a).unwrap();
        for f in [
            "mav0/imu0/data.csv",
            "mav0/imu0/sensor.yaml",
            "mav0/cam0/sensor.yaml",
            "mav0/cam0/features.csv",
            "mav0/cam0/tracks.csv",
            "mav0/state_groundtruth_estimate0/data.csv",
            "mav0/points0/data.csv",
            "groundtruth.tum",
        ] {
            assert!(out.join(f).is_file(), "{f}");
        }
    }
}
