//! `isfm estimator`'s command line and the `[estimator]` section of the
//! configuration file, turned into an [`EstimatorConfig`].

use crate::service::{run, EstimatorConfig, SlowReaders, SERVICE};
use anyhow::Context;
use isfm_bus::ZenohArgs;
use isfm_dataset::CalibPrior;
use isfm_filter::FilterConfig;
use std::path::PathBuf;
use std::time::Duration;

/// Arguments of `isfm estimator`.
#[derive(Clone, Debug, clap::Args)]
pub struct EstimatorArgs {
    /// An EuRoC dataset (real or simulated) whose `mav0/cam*/sensor.yaml`
    /// give the reference calibration of every camera, and whose
    /// `imu0/sensor.yaml` (when present) the IMU noise.
    #[arg(long, value_name = "DIR", conflicts_with = "calib")]
    pub dataset: Option<PathBuf>,
    /// A calibration file instead of --dataset: a EuRoC camera
    /// `sensor.yaml`, a Kalibr or OpenVINS camchain (all its cameras), or
    /// isfm's own `calibration.yaml`; repeat for more cameras, in order.
    #[arg(long, value_name = "FILE")]
    pub calib: Vec<PathBuf>,
    /// Where the camera-IMU calibration starts, relative to the reference:
    /// truth (held nearly fixed), identity (no idea of the mounting),
    /// perturbed:DEG,M (rotated DEG degrees and moved M metres, seeded), or
    /// file:PATH (another calibration file). A rotation prior wider than
    /// 5° starts with a hand-eye warm-up: nothing is published until the
    /// gyro against the frames' visual rotations gives the mounting
    /// rotation (about 8 s of turning), then the filter catches up from the
    /// first sample.
    #[arg(long, default_value = "truth", value_name = "PRIOR")]
    pub calib_prior: CalibPrior,
    /// Seed of the perturbation and of the filter's RANSAC.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// How long, in sensor time, an input may wait for older ones of the
    /// other stream before it is used; older inputs are then dropped as
    /// late [default: the configuration's, 100].
    #[arg(long, value_name = "MS")]
    pub reorder_window_ms: Option<f64>,
    /// Publish the state after every N-th IMU sample (1: at IMU rate)
    /// [default: the configuration's, 1].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub state_decimation: Option<u32>,
    /// The IMU's rate, Hz (sets the filter's discrete measurement noise)
    /// [default: the IMU noise file's, else 200].
    #[arg(long, value_name = "HZ")]
    pub imu_rate: Option<f64>,
    /// The filter's configuration (--config FILE, --imu FILE).
    #[command(flatten)]
    pub settings: crate::ConfigArgs,
    /// Do not publish `state/fast` (the IMU-rate prediction sent as each
    /// sample arrives): a recording then holds only what a replay
    /// reproduces.
    #[arg(long)]
    pub no_fast_state: bool,
    /// Checkpoint the latest state to FILE every 50 ms of sensor time,
    /// and start from it when it is there: a restarted estimator goes on
    /// from its last pose, calibration, biases and time offset instead of
    /// from nothing (gravity is found again from the accelerometer).
    #[arg(long, value_name = "FILE")]
    pub resume: Option<PathBuf>,
    /// How to reach the bus.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// The estimator service's own options (the `[estimator]` section of a
/// configuration file).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServiceOptions {
    /// How long, in sensor time, an input may wait for older ones of the
    /// other stream before it is used, ms.
    pub reorder_window_ms: f64,
    /// Publish the state after every N-th IMU sample (1: at IMU rate).
    pub state_decimation: u32,
    /// Publish `state/fast`.
    pub fast_state: bool,
    /// Sensor time between two calibration messages, s.
    pub calibration_period_s: f64,
    /// Sensor time between two messages of the points in the state, s
    /// (after the frame that ends the period); 0 publishes none.
    pub points_period_s: f64,
    /// A reader of the state and calibration that cannot keep up:
    /// `wait` for it (it loses nothing, and holds the estimator back),
    /// `drop` its messages (it counts them as sequence gaps; a stalled
    /// logger cannot stall the vehicle's estimate), or `auto`: wait while
    /// the inputs come faster than real time (a flat-out replay, whose
    /// recording should be whole), drop while they come at their clock's
    /// pace (a vehicle).
    pub slow_readers: SlowReaders,
    /// State messages kept for a reader that missed them (a base station
    /// across a partition asks for them back by sequence number); 0
    /// keeps none.
    pub state_cache: usize,
}

impl Default for ServiceOptions {
    fn default() -> Self {
        ServiceOptions {
            reorder_window_ms: 100.0,
            state_decimation: 1,
            fast_state: true,
            calibration_period_s: 1.0,
            points_period_s: crate::service::DEFAULT_POINTS_PERIOD.as_secs_f64(),
            slow_readers: SlowReaders::Auto,
            state_cache: crate::service::DEFAULT_STATE_CACHE,
        }
    }
}

impl ServiceOptions {
    /// Sets these options in `config`, checked.
    pub fn apply(&self, config: &mut EstimatorConfig) -> anyhow::Result<()> {
        // The key and the value as the file has them, whatever the unit.
        let duration = |key: &str, value: f64, seconds_per_unit: f64| {
            Duration::try_from_secs_f64(value * seconds_per_unit)
                .with_context(|| format!("[estimator] {key} = {value} is not a duration"))
        };
        anyhow::ensure!(
            self.state_decimation >= 1,
            "state_decimation must be 1 or more"
        );
        config.reorder_window = duration("reorder_window_ms", self.reorder_window_ms, 1e-3)?;
        config.calibration_period =
            duration("calibration_period_s", self.calibration_period_s, 1.0)?;
        let points = duration("points_period_s", self.points_period_s, 1.0)?;
        config.points_period = (!points.is_zero()).then_some(points);
        config.state_decimation = self.state_decimation;
        config.fast_state = self.fast_state;
        config.slow_readers = self.slow_readers;
        config.state_cache = self.state_cache;
        Ok(())
    }
}

impl EstimatorArgs {
    /// The service configuration these arguments describe.
    pub fn config(&self) -> anyhow::Result<EstimatorConfig> {
        let settings = self.settings.settings()?;
        let mut service: ServiceOptions = settings.file.section("estimator")?;
        if let Some(ms) = self.reorder_window_ms {
            service.reorder_window_ms = ms;
        }
        if let Some(n) = self.state_decimation {
            service.state_decimation = n;
        }
        service.fast_state &= !self.no_fast_state;
        let (sensors, noise) = match &self.dataset {
            Some(dir) => {
                let d = isfm_dataset::euroc::Dataset::open(dir)
                    .with_context(|| format!("opening the dataset {}", dir.display()))?;
                (d.cameras, d.imu_noise)
            }
            None => {
                let mut cams = Vec::new();
                for path in &self.calib {
                    let read = isfm_dataset::calibration::read_cameras(path, 0.0)
                        .with_context(|| format!("reading the calibration {}", path.display()))?;
                    for c in read {
                        let n = u8::try_from(cams.len()).context("too many cameras")?;
                        cams.push((n, c.sensor));
                    }
                }
                (cams, None)
            }
        };
        if sensors.is_empty() {
            tracing::warn!("no camera calibration (--dataset or --calib): inertial only");
        }
        let mut cameras = crate::camera_priors(&sensors, &self.calib_prior, self.seed)?;
        let mut filter = FilterConfig {
            seed: self.seed,
            ..settings.filter.clone()
        };
        if let Some(n) = noise.filter(|_| !settings.imu_given) {
            filter.imu = n;
        }
        if let Some(hz) = self.imu_rate {
            anyhow::ensure!(
                hz.is_finite() && hz > 0.0,
                "--imu-rate {hz} must be a positive number"
            );
            filter.imu.rate_hz = hz;
        }
        let mut resumed_gravity = None;
        let old_from_new = match &self.resume {
            None => None,
            Some(path) => match crate::resume::read(path) {
                Ok(Some(last)) => {
                    let (t, g) = crate::resume::resume_from(&last, &mut filter, &mut cameras);
                    resumed_gravity = Some(g);
                    tracing::info!(file = %path.display(), stamp_ns = last.stamp_ns,
                        position_m = %format!(
                            "{:.3} {:.3} {:.3}",
                            t.translation.x, t.translation.y, t.translation.z
                        ),
                        "resuming from the checkpoint");
                    Some(t)
                }
                Ok(None) => {
                    tracing::info!(file = %path.display(), "no checkpoint yet: starting afresh");
                    None
                }
                Err(e) => {
                    tracing::warn!(error = %e, "the checkpoint is unusable: starting afresh");
                    None
                }
            },
        };
        let mut config = EstimatorConfig::new(self.zenoh.vehicle.clone(), filter, cameras);
        config.checkpoint = self.resume.clone();
        config.old_from_new = old_from_new;
        config.resumed_gravity = resumed_gravity;
        config.intrinsics = sensors.iter().map(|(n, s)| (*n, s.intrinsics)).collect();
        service.apply(&mut config)?;
        config.startup = settings.startup;
        Ok(config)
    }
}

/// `isfm estimator`: estimates until ctrl-c.
pub fn run_cli(args: EstimatorArgs) -> anyhow::Result<()> {
    let config = args.config()?;
    isfm_bus::run_cli(&args.zenoh, SERVICE, |session, shutdown| async move {
        run(&session, config, shutdown).await
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use isfm_proto::VehicleId;

    fn config() -> EstimatorConfig {
        let v = VehicleId::new("t").expect("a vehicle name");
        EstimatorConfig::new(v, FilterConfig::default(), Vec::new())
    }

    #[test]
    fn the_options_set_the_periods_and_zero_turns_the_points_off() {
        let mut c = config();
        let o = ServiceOptions {
            reorder_window_ms: 50.0,
            points_period_s: 0.25,
            ..ServiceOptions::default()
        };
        o.apply(&mut c).expect("valid options");
        assert_eq!(c.reorder_window, Duration::from_millis(50));
        assert_eq!(c.points_period, Some(Duration::from_millis(250)));
        let off = ServiceOptions {
            points_period_s: 0.0,
            ..ServiceOptions::default()
        };
        off.apply(&mut c).expect("valid options");
        assert_eq!(c.points_period, None);
    }

    #[test]
    fn a_bad_option_is_refused_with_its_key() {
        for (o, key) in [
            (
                ServiceOptions {
                    reorder_window_ms: -5.0,
                    ..ServiceOptions::default()
                },
                "reorder_window_ms = -5",
            ),
            (
                ServiceOptions {
                    points_period_s: f64::NAN,
                    ..ServiceOptions::default()
                },
                "points_period_s = NaN",
            ),
            (
                ServiceOptions {
                    state_decimation: 0,
                    ..ServiceOptions::default()
                },
                "state_decimation",
            ),
        ] {
            let e = o.apply(&mut config()).expect_err("refused");
            assert!(format!("{e:#}").contains(key), "{e:#}");
        }
    }
}
