//! `isfm run`: the filter over a dataset, its outputs and its summary.

use anyhow::bail;
use isfm_dataset::ros2::TopicChoice;
use isfm_dataset::CalibPrior;
use isfm_estimator::ConfigArgs;
use isfm_offline::input::{load_input, Source};
use isfm_offline::outputs;
use isfm_offline::run::{run, run_observed, GravityStart, Observed, RunOptions, RunResult};
use isfm_offline::RunInput;
use std::path::PathBuf;
use std::time::{Duration, Instant};

/// `isfm run` arguments.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// A dataset in the EuRoC layout (the folder holding `mav0`, or
    /// `mav0`), or a ROS 2 bag in MCAP storage (an `.mcap` file, or the
    /// folder `ros2 bag record` writes), which needs --camchain.
    #[arg(long)]
    pub dataset: PathBuf,
    /// A ROS 2 bag's sensor_msgs/msg/Imu topic [default: its only one].
    #[arg(long, value_name = "TOPIC")]
    pub imu_topic: Option<String>,
    /// A ROS 2 bag's image topic (sensor_msgs/msg/Image or
    /// CompressedImage) of camera 0, then 1, … (repeat the flag or separate
    /// by commas) [default: its only one, for camera 0].
    #[arg(long, value_name = "TOPIC", value_delimiter = ',')]
    pub image_topic: Vec<String>,
    /// Cameras to use, by index.
    #[arg(long, value_delimiter = ',', default_value = "0")]
    pub cams: Vec<u8>,
    /// Every camera's intrinsics and mounting from this Kalibr or OpenVINS
    /// camchain (or isfm's own calibration.yaml) instead of the dataset's
    /// `mav0/cam<N>/sensor.yaml` (TUM-VI ships its calibration so).
    #[arg(long, value_name = "FILE")]
    pub camchain: Option<PathBuf>,
    /// Where the camera-IMU calibration starts, relative to the dataset's
    /// `sensor.yaml`: truth | identity | perturbed:DEG,M | file:PATH. A
    /// rotation prior wider than 5° is first refined by hand-eye
    /// calibration over the first 8 s.
    #[arg(long, default_value = "truth")]
    pub calib_prior: CalibPrior,
    /// Seed of the calibration perturbation and the RANSAC.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Ignore the cameras: inertial only.
    #[arg(long)]
    pub no_vision: bool,
    /// How gravity starts.
    #[arg(long, default_value = "accel", value_name = "accel|truth")]
    pub gravity: GravityStart,
    /// Points carried in the state [default: the configuration's, 45].
    #[arg(long)]
    pub max_points: Option<usize>,
    /// The filter's configuration.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Use the whole IMU file even where no camera frame is: by default the
    /// IMU is cut to the span of the frames (±0.1 s), since a dataset's IMU
    /// often runs far longer than its images (EuRoC's micro set: 145 s of
    /// IMU, 4.7 s of images) and inertial-only navigation beyond is
    /// meaningless.
    #[arg(long)]
    pub all_imu: bool,
    /// Output folder (trajectory.tum, calibration.yaml, states.csv,
    /// summary.json, config.toml; groundtruth.tum and consistency.csv
    /// where there is ground truth).
    #[arg(long)]
    pub out: PathBuf,
    /// The live view (--live IP:PORT), on vehicle `run`'s topics. A run
    /// with it is paced at the data's real time, so that it can be
    /// watched, unless --flat-out.
    #[command(flatten)]
    pub live: isfm_live::LiveArgs,
    /// With --live: run as fast as the filter goes; a client sees it
    /// fast (and the slower channels as often per data second).
    #[arg(long, requires = "live")]
    pub flat_out: bool,
}

/// The vehicle name of `isfm run`'s live view.
const LIVE_VEHICLE: &str = "run";

/// Runs the filter with a live view on `addr`: every state to the view,
/// and the loop held to the data's clock unless `flat_out`.
fn run_live(
    input: &RunInput,
    opts: &RunOptions,
    addr: std::net::SocketAddr,
    flat_out: bool,
) -> anyhow::Result<RunResult> {
    let live = isfm_live::BlockingLive::start(addr, LIVE_VEHICLE)?;
    let reference = isfm_live::Reference {
        body_from_camera: input
            .cameras
            .iter()
            .filter(|(c, _)| opts.cams.contains(c))
            .map(|(c, s)| (*c, s.body_from_camera))
            .collect(),
        time_offset_s: input.time_offset_s,
    };
    let mut view = isfm_live::LiveView::new(live.handle(), LIVE_VEHICLE, reference);
    // The data's clock: its first state at the wall time it came.
    let mut clock: Option<(Instant, i64)> = None;
    let result = run_observed(input, opts, &mut |o: Observed<'_>| {
        match o.estimate {
            Some(e) => {
                view.state(e);
                let points: Vec<([f64; 3], f64)> = o
                    .filter
                    .points()
                    .into_iter()
                    .map(|(_, _, p, sigma)| (p.into(), sigma))
                    .collect();
                view.points(o.stamp_ns, &points);
            }
            None => view.pose(o.stamp_ns, o.world_from_body),
        }
        if let Some(g) = o.truth_world_from_body {
            view.groundtruth(o.stamp_ns, &g, true);
        }
        if flat_out {
            return;
        }
        let (wall0, data0) = *clock.get_or_insert((Instant::now(), o.stamp_ns));
        let due = wall0 + Duration::from_nanos(u64::try_from(o.stamp_ns - data0).unwrap_or(0));
        if let Some(wait) = due.checked_duration_since(Instant::now()) {
            std::thread::sleep(wait);
        }
    });
    live.close();
    result
}

/// `isfm run`.
pub fn run_cli(args: RunArgs) -> anyhow::Result<()> {
    let settings = args.config.settings()?;
    let mut input = load_input(&Source {
        path: &args.dataset,
        cams: &args.cams,
        vision: !args.no_vision,
        stereo: settings.filter.window.stereo,
        camchain: args.camchain.as_deref(),
        topics: &TopicChoice {
            imu: args.imu_topic.clone(),
            images: args.image_topic.clone(),
        },
        config: &settings.file,
    })?;
    if !args.all_imu {
        if let (Some(a), Some(b)) = (input.frames.first(), input.frames.last()) {
            let (lo, hi) = (a.stamp_ns - 100_000_000, b.stamp_ns + 100_000_000);
            let before = input.imu.len();
            input.imu.retain(|m| (lo..=hi).contains(&m.stamp_ns));
            if input.imu.len() < before {
                tracing::info!(
                    kept = input.imu.len(),
                    of = before,
                    "IMU cut to the span of the camera frames (--all-imu keeps it all)"
                );
            }
            if input.imu.len() < 2 {
                bail!("no IMU samples within the span of the camera frames");
            }
        }
    }
    let mut opts = RunOptions {
        cams: args.cams.clone(),
        calib_prior: args.calib_prior.clone(),
        seed: args.seed,
        no_vision: args.no_vision,
        gravity: args.gravity,
        progress: true,
        filter: settings.filter.clone(),
        startup: settings.startup.clone(),
        keep_imu_noise: settings.imu_given,
    };
    if let Some(n) = args.max_points {
        opts.filter.points.max_points = n;
    }
    let result = match args.live.live {
        Some(addr) => run_live(&input, &opts, addr, args.flat_out)?,
        None => run(&input, &opts)?,
    };
    outputs::write_all(&args.out, &result)?;
    // The tracker's section too, when this build can track images: what
    // it used if the dataset had no features.csv, what it would use.
    #[cfg(feature = "opencv")]
    let tracker = isfm_offline::tracking::klt(&settings.file)?;
    #[cfg(feature = "opencv")]
    let extra: &[(&str, &dyn isfm_dataset::config::ErasedSection)] = &[("tracker", &tracker)];
    #[cfg(not(feature = "opencv"))]
    let extra: &[(&str, &dyn isfm_dataset::config::ErasedSection)] = &[];
    settings.write_effective(&args.out, &result.config, extra)?;
    println!("{}", serde_json::to_string_pretty(&result.summary)?);
    if !args.no_vision && result.summary.camera_updates == 0 {
        bail!(
            "no camera frame updated the filter ({} features refused, {} inputs refused): \
             the outputs in {} are inertial only; --no-vision asks for that on purpose",
            result.summary.features_rejected,
            result.summary.inputs_refused,
            args.out.display()
        );
    }
    Ok(())
}
