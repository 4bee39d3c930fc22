//! `isfm track`: the arguments and what the command does. The `isfm`
//! binary only flattens [`TrackArgs`] into its subcommand and calls
//! [`run_cli`].

use crate::offline::{make_tracker, read_gyro, track_images_with_gyro};
use crate::{KltConfig, Progress};
use anyhow::{bail, Context as _};
use isfm_dataset::{calibration, euroc, Dataset};
use isfm_proto::CameraIntrinsics;
use std::path::{Path, PathBuf};

/// Track the features of one camera of an EuRoC dataset and write them as
/// `features.csv` (`#timestamp [ns],feature_id,u [px],v [px]`).
#[derive(clap::Args, Clone, Debug)]
pub struct TrackArgs {
    /// EuRoC dataset folder (the one holding `mav0`, or `mav0` itself).
    #[arg(long, value_name = "DIR")]
    pub dataset: PathBuf,
    /// Camera index: images from `mav0/cam<N>`.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub cam: u8,
    /// Output file [default: DIR/mav0/camN/features.csv, which later runs
    /// use instead of the images].
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,
    /// The tracker's options.
    #[command(flatten)]
    pub klt: KltArgs,
}

/// The KLT tracker's options, shared by `isfm track` and `isfm tracker`.
#[derive(clap::Args, Clone, Debug)]
pub struct KltArgs {
    /// Take the camera model (and the mounting the gyro's prediction
    /// needs) from this file instead of `mav0/cam<N>/sensor.yaml`: a
    /// Kalibr or OpenVINS camchain, isfm's calibration.yaml, a EuRoC
    /// sensor.yaml.
    #[arg(long, value_name = "FILE")]
    pub camchain: Option<PathBuf>,
    /// Mask image of the camera's size: features are never tracked where
    /// it is black.
    #[arg(long, value_name = "FILE")]
    pub mask: Option<PathBuf>,
    /// The tracker's tuning from the `[tracker]` section of this
    /// configuration file (TOML; every key in `deploy/isfm.toml`, all
    /// optional); other sections are checked and left to the commands
    /// that use them.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Features to keep alive per frame [default: the configuration's,
    /// 200].
    #[arg(long, value_name = "N")]
    pub features: Option<usize>,
    /// Do not predict features from the gyro (`imu0`) between frames
    /// (`isfm track`; the bus service takes no IMU).
    #[arg(long)]
    pub no_gyro: bool,
}

impl KltArgs {
    /// The tracker's tuning: the defaults, then the configuration file's
    /// `[tracker]` section, then `--features`; an error naming the file and
    /// the key when a value is unknown or out of its range.
    pub fn config(&self) -> anyhow::Result<KltConfig> {
        let context = || match &self.config {
            Some(p) => format!("the tracker's configuration ({})", p.display()),
            None => "the tracker's configuration".to_owned(),
        };
        let file = isfm_dataset::ConfigFile::read_optional(self.config.as_deref())?;
        let mut config = KltConfig::from_config(&file).with_context(context)?;
        if let Some(n) = self.features {
            config.target_features = n;
            config.validate().with_context(context)?;
        }
        Ok(config)
    }
}

/// Runs `isfm track`: tracks, writes the file and prints a one-line
/// summary. Fails when nothing could be tracked; individual bad images are
/// counted in the summary.
pub fn run_cli(args: TrackArgs) -> anyhow::Result<()> {
    let dataset = Dataset::open(&args.dataset)
        .with_context(|| format!("opening dataset {}", args.dataset.display()))?;
    let cam = args.cam;
    let intrinsics = camera_intrinsics(Some(&dataset), args.klt.camchain.as_deref(), cam)?;
    let mut tracker = make_tracker(
        cam,
        intrinsics,
        &args.klt.config()?,
        args.klt.mask.as_deref(),
    )
    .context("setting up the tracker")?;
    // The gyro's prediction needs the camera's mounting and the IMU.
    let mount = match args.klt.camchain.as_deref() {
        // Read (and checked) by `camera_intrinsics` above.
        Some(path) => calibration::read_camera(path, cam, 20.0)
            .ok()
            .map(|c| c.sensor.body_from_camera.rotation),
        None => dataset.camera(cam).map(|s| s.body_from_camera.rotation),
    };
    let imu = match (args.klt.no_gyro, mount) {
        (false, Some(m)) => {
            tracker = tracker.with_body_from_camera(m);
            read_gyro(&dataset)
        }
        _ => Vec::new(),
    };
    let listing = dataset
        .read_images(cam)
        .with_context(|| format!("listing the images of cam{cam}"))?;
    let mut progress = |p: Progress| {
        if p.done.is_multiple_of(200) || p.done == p.total {
            tracing::info!(done = p.done, total = p.total, "tracking");
        }
    };
    let mut tracked = track_images_with_gyro(&listing.rows, tracker, &imu, &mut progress)?;
    tracked.summary.listing_rejected = listing.rejected.len();
    let s = &tracked.summary;
    if s.tracked == 0 {
        bail!(
            "no image of cam{cam} could be tracked ({} listed, {} unreadable, {} of the wrong size, {} failed)",
            s.images, s.unreadable, s.wrong_size, s.failed
        );
    }
    let out = args.out.unwrap_or_else(|| dataset.features_csv(cam));
    euroc::write_features(&out, &tracked.frames)
        .with_context(|| format!("writing {}", out.display()))?;
    let (decode_ms, track_ms) = s.ms_per_image();
    let q = crate::eval::track_quality(&tracked.frames);
    println!(
        "cam{cam}: {} of {} images tracked, {:.0} features per frame, {} tracks \
         (median frame-to-frame survival {:.3}, mean length {:.1} frames), \
         {decode_ms:.2} ms decoding + {track_ms:.2} ms tracking per image; \
         skipped: {} unreadable, {} wrong size, {} failed, {} bad rows in data.csv; wrote {}",
        s.tracked,
        s.images,
        tracked.mean_features(),
        s.klt.detected,
        q.median_survival,
        q.mean_track_length,
        s.unreadable,
        s.wrong_size,
        s.failed,
        s.listing_rejected,
        out.display()
    );
    if let Some(share) = s.klt.prediction_hurts() {
        println!("{}", prediction_warning(cam, share));
    }
    Ok(())
}

/// What `isfm track` and `isfm run` say when the gyro's prediction
/// put most tracks farther off than no prediction
/// ([`crate::KltStats::prediction_hurts`]).
pub fn prediction_warning(cam: u8, share: f64) -> String {
    format!(
        "cam{cam}: warning: the gyro's prediction put {:.0} % of the tracks farther off than \
         no prediction: check the IMU's axes, the camera-IMU rotation and the time stamps; \
         at rest, the gyro's bias alone does it (the tracker does not estimate it)",
        100.0 * share
    )
}

/// The lens model of camera `cam`: from the `camchain` when given,
/// else from the dataset's `mav0/cam<N>/sensor.yaml`. Shared by `isfm
/// track` and `isfm tracker`.
pub fn camera_intrinsics(
    dataset: Option<&Dataset>,
    camchain: Option<&Path>,
    cam: u8,
) -> anyhow::Result<CameraIntrinsics> {
    let from_yaml = dataset.and_then(|d| d.camera(cam));
    match camchain {
        Some(path) => {
            // A camchain has no rate; it does not matter for tracking.
            let rate = from_yaml.map_or(20.0, |s| s.rate_hz);
            // Any calibration isfm reads: Kalibr's or OpenVINS's camchain,
            // isfm's own calibration.yaml, a EuRoC sensor.yaml.
            let c = calibration::read_camera(path, cam, rate)
                .with_context(|| format!("reading camchain {}", path.display()))?;
            Ok(c.sensor.intrinsics)
        }
        None => match (from_yaml, dataset) {
            (Some(s), _) => Ok(s.intrinsics),
            (None, Some(d)) => bail!(
                "{}: missing (camera calibration); pass --camchain",
                d.camera_dir(cam).join("sensor.yaml").display()
            ),
            (None, None) => bail!("no camera calibration: pass --dataset or --camchain"),
        },
    }
}
