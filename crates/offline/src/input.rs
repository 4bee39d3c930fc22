//! What a run reads: the IMU, the feature frames, the reference
//! calibration and, where there is one, the truth — from a dataset in the
//! EuRoC layout, a ROS 2 bag or a simulation in memory.

use anyhow::{bail, Context};
use isfm_dataset::euroc::WorldPoint;
use isfm_dataset::ros2::TopicChoice;
use isfm_dataset::{CameraSensor, Dataset, ImuNoise};
use isfm_proto::{FeatureFrame, GroundTruth, ImuSample};
use isfm_sim::SimOutput;
use std::collections::HashMap;

/// The true points of a simulation and which point each track follows
/// (`None`: a gross outlier track).
pub type TruePoints = (Vec<WorldPoint>, HashMap<u64, Option<u64>>);

/// What a run needs, in memory.
#[derive(Clone, Debug, Default)]
pub struct RunInput {
    /// IMU samples, time order.
    pub imu: Vec<ImuSample>,
    /// Feature frames of every camera, time order.
    pub frames: Vec<FeatureFrame>,
    /// Ground truth, if any.
    pub groundtruth: Vec<GroundTruth>,
    /// The reference calibration of each camera.
    pub cameras: Vec<(u8, CameraSensor)>,
    /// IMU noise, if known.
    pub noise: Option<ImuNoise>,
    /// True points and the track → point map (simulation only).
    pub points: Option<TruePoints>,
    /// The true camera-IMU time offset, s, where it is known (simulation).
    pub time_offset_s: Option<f64>,
}

impl RunInput {
    /// A simulation, with its truth: its IMU noise model, its cameras'
    /// true calibration, its points and which point each track follows.
    pub fn from_sim(sim: SimOutput) -> RunInput {
        RunInput {
            imu: sim.imu,
            frames: sim.frames,
            groundtruth: sim.groundtruth,
            cameras: sim
                .cameras
                .iter()
                .enumerate()
                .map(|(i, c)| (u8::try_from(i).unwrap_or(u8::MAX), c.clone()))
                .collect(),
            noise: Some(sim.noise),
            points: Some((sim.points, sim.track_points)),
            time_offset_s: Some(sim.config.time_offset_s),
        }
    }

    /// The indices of its cameras.
    pub fn camera_indices(&self) -> Vec<u8> {
        self.cameras.iter().map(|(c, _)| *c).collect()
    }
}

/// Reads a dataset into memory, tracking images where a camera has no
/// `features.csv`. With `stereo`, cameras 0 and 1 without one are tracked
/// as a stereo pair (camera 1's features under camera 0's ids, for the
/// filter's `window.stereo`); otherwise each camera alone.
///
/// `camchain` (a Kalibr or OpenVINS camchain, or isfm's own
/// `calibration.yaml`) gives every camera's intrinsics and mounting
/// instead of the dataset's `mav0/cam<N>/sensor.yaml`: TUM-VI ships its
/// calibration that way, and it is what a user's Kalibr run gives.
/// Images are tracked as `config`'s `[tracker]` section says.
pub fn load_dataset(
    dir: &std::path::Path,
    cams: &[u8],
    vision: bool,
    stereo: bool,
    camchain: Option<&std::path::Path>,
    config: &isfm_dataset::ConfigFile,
) -> anyhow::Result<RunInput> {
    let mut ds = Dataset::open(dir).with_context(|| format!("opening {}", dir.display()))?;
    if let Some(path) = camchain {
        let read = isfm_dataset::calibration::read_cameras(path, 0.0)
            .with_context(|| format!("reading the camchain {}", path.display()))?;
        // A camchain has no rate; the dataset's sensor.yaml may.
        let rate = |c: u8| ds.camera(c).map_or(0.0, |s| s.rate_hz);
        ds.cameras = read
            .into_iter()
            .map(|c| {
                let rate_hz = rate(c.camera);
                (
                    c.camera,
                    CameraSensor {
                        rate_hz,
                        ..c.sensor
                    },
                )
            })
            .collect();
    }
    let imu = ds.read_imu().context("reading the IMU")?;
    let imu_skipped = imu.rejected_report(&ds.imu_csv());
    if imu.rows.len() < 2 {
        match imu_skipped {
            Some(r) => bail!("fewer than two usable IMU samples: {r}"),
            None => bail!("{}: fewer than two IMU samples", ds.imu_csv().display()),
        }
    }
    if let Some(r) = imu_skipped {
        tracing::warn!("{r}");
    }
    let mut cameras = Vec::new();
    let mut frames = Vec::new();
    let pair = vision
        && stereo
        && cams.contains(&0)
        && cams.contains(&1)
        && !ds.has_features(0)
        && !ds.has_features(1);
    if pair {
        for frames_of in crate::tracking::stereo(&ds, config)? {
            frames.extend(frames_of);
        }
    }
    for &c in cams {
        let sensor = ds.camera(c).with_context(|| {
            format!(
                "camera {c}: no {}",
                ds.camera_dir(c).join("sensor.yaml").display()
            )
        })?;
        cameras.push((c, sensor.clone()));
        if !vision || (pair && c <= 1) {
            continue;
        }
        if ds.has_features(c) {
            let f = ds
                .read_features(c)
                .with_context(|| format!("camera {c}: features"))?;
            let skipped = f.rejected_report(&ds.features_csv(c));
            // A file whose every row is refused (a wrong column count, a
            // foreign format) must not turn into an inertial-only run that
            // looks like a result.
            if f.rows.is_empty() {
                match skipped {
                    Some(r) => bail!("camera {c}: no usable feature row: {r}"),
                    None => bail!(
                        "camera {c}: no feature row in {}",
                        ds.features_csv(c).display()
                    ),
                }
            }
            if let Some(r) = skipped {
                tracing::warn!(camera = c, "{r}");
            }
            frames.extend(f.rows);
        } else {
            frames.extend(crate::tracking::mono(&ds, c, config)?);
        }
    }
    frames.sort_by_key(|f| (f.stamp_ns, f.camera));
    let groundtruth = match ds.read_groundtruth().context("reading ground truth")? {
        Some(l) => {
            if let Some(r) = l.rejected_report(&ds.groundtruth_csv()) {
                tracing::warn!("{r}");
            }
            l.rows
        }
        None => Vec::new(),
    };
    let points = if ds.points_csv().is_file() {
        let pts = isfm_dataset::euroc::read_points(&ds.points_csv())?.rows;
        let mut map = HashMap::new();
        for &c in cams {
            let p = ds.camera_dir(c).join("tracks.csv");
            if p.is_file() {
                map.extend(
                    isfm_dataset::euroc::read_tracks(&p)?
                        .rows
                        .into_iter()
                        .map(|t| (t.track_id, t.point_id)),
                );
            }
        }
        Some((pts, map))
    } else {
        None
    };
    Ok(RunInput {
        imu: imu.rows,
        frames,
        groundtruth,
        cameras,
        noise: ds.imu_noise,
        points,
        time_offset_s: None,
    })
}

/// What of a run's input to read, and with which calibration.
#[derive(Clone, Copy, Debug)]
pub struct Source<'a> {
    /// A ROS 2 bag or a dataset in the EuRoC layout.
    pub path: &'a std::path::Path,
    /// The cameras to read.
    pub cams: &'a [u8],
    /// Whether to read (and track) the images.
    pub vision: bool,
    /// Cameras 0 and 1 tracked as a stereo pair (the filter's
    /// `window.stereo`).
    pub stereo: bool,
    /// The cameras' calibration from this file instead of the dataset's.
    pub camchain: Option<&'a std::path::Path>,
    /// A bag's topics.
    pub topics: &'a TopicChoice,
    /// The configuration file: its `[tracker]` section tunes the tracking
    /// of images.
    pub config: &'a isfm_dataset::ConfigFile,
}

/// Reads a run's input: a ROS 2 bag ([`load_bag`]) or a dataset in the
/// EuRoC layout ([`load_dataset`]), told by its content rather than by a
/// flag of its own, since both are where a run's sensor data comes from.
/// Topics named for a dataset that is not a bag are an error, not
/// ignored.
pub fn load_input(src: &Source<'_>) -> anyhow::Result<RunInput> {
    if isfm_dataset::ros2::is_bag(src.path) {
        return load_bag(src);
    }
    if src.topics.imu.is_some() || !src.topics.images.is_empty() {
        bail!(
            "--imu-topic and --image-topic are for a ROS 2 bag; {} is not one",
            src.path.display()
        );
    }
    load_dataset(
        src.path,
        src.cams,
        src.vision,
        src.stereo,
        src.camchain,
        src.config,
    )
}

/// Reads a ROS 2 bag (an `.mcap` file, or the folder `ros2 bag record`
/// writes) into memory, tracking its images as [`load_dataset`] tracks a
/// dataset's. A bag carries no calibration: `camchain` must give every
/// camera's, and the IMU noise comes from the configuration (`--imu`).
/// Stamps are the messages' sensor stamps. Messages that do not decode
/// are skipped and reported with their file, topic and index; a bag left
/// with fewer than two IMU samples, or a camera without a usable image, is
/// an error.
pub fn load_bag(src: &Source<'_>) -> anyhow::Result<RunInput> {
    let Source {
        path,
        cams,
        vision,
        stereo,
        camchain,
        topics,
        config,
    } = *src;
    let Some(camchain) = camchain else {
        bail!(
            "{}: a ROS 2 bag carries no calibration: give the cameras' with --camchain FILE \
             (Kalibr, OpenVINS, isfm's calibration.yaml or a EuRoC sensor.yaml)",
            path.display()
        );
    };
    let calibrated = isfm_dataset::calibration::read_cameras(camchain, 0.0)
        .with_context(|| format!("reading the camchain {}", camchain.display()))?;
    let needed = if vision {
        cams.iter().max().map_or(0, |&c| usize::from(c) + 1)
    } else {
        0
    };
    let bag = isfm_dataset::ros2::read_bag(path, topics, needed)
        .with_context(|| format!("reading the ROS 2 bag {}", path.display()))?;
    for d in &bag.damage {
        tracing::warn!("{d}; using the messages before it");
    }
    let skipped = bag.bad_report();
    if let Some(r) = &skipped {
        tracing::warn!("{r}");
    }
    if bag.imu.len() < 2 {
        bail!(
            "{}: fewer than two usable IMU samples on {} ({} message(s) in the bag){}",
            path.display(),
            bag.imu_topic,
            bag.messages,
            skipped.map_or(String::new(), |r| format!("; {r}"))
        );
    }
    let mut cameras = Vec::new();
    for &c in cams {
        let Some(found) = calibrated.iter().find(|k| k.camera == c) else {
            bail!("camera {c}: not in the camchain {}", camchain.display());
        };
        let images = bag
            .cameras
            .get(usize::from(c))
            .map(|(t, i)| (t, i.as_slice()));
        if let Some((topic, [])) = images {
            bail!(
                "camera {c}: no usable image on {topic}{}",
                skipped.as_ref().map_or(String::new(), |r| format!("; {r}"))
            );
        }
        // A camchain has no rate; the images' stamps give it.
        let rate_hz = images.map_or(0.0, |(_, i)| match (i.first(), i.last()) {
            (Some(a), Some(b)) if i.len() > 1 && b.stamp_ns > a.stamp_ns => {
                (i.len() - 1) as f64 * 1e9 / (b.stamp_ns - a.stamp_ns) as f64
            }
            _ => 0.0,
        });
        cameras.push((
            c,
            CameraSensor {
                rate_hz,
                ..found.sensor.clone()
            },
        ));
    }
    tracing::info!(
        imu = bag.imu.len(),
        imu_topic = bag.imu_topic,
        cameras = ?bag.cameras.iter().map(|(t, i)| (t.as_str(), i.len())).collect::<Vec<_>>(),
        skipped = bag.bad.len(),
        "ROS 2 bag read"
    );
    let mut frames = Vec::new();
    if vision {
        let sensor = |c: u8| cameras.iter().find(|(i, _)| *i == c).map(|(_, s)| s);
        let pair = match (stereo, sensor(0), sensor(1)) {
            (true, Some(s0), Some(s1)) => Some([s0, s1]),
            _ => None,
        };
        if let Some(sensors) = pair {
            for frames_of in crate::tracking::bag_stereo(&bag, sensors, config)? {
                frames.extend(frames_of);
            }
        }
        for (c, s) in &cameras {
            if pair.is_none() || *c > 1 {
                frames.extend(crate::tracking::bag_mono(&bag, *c, s, config)?);
            }
        }
        frames.sort_by_key(|f| (f.stamp_ns, f.camera));
    }
    Ok(RunInput {
        imu: bag.imu,
        frames,
        cameras,
        ..RunInput::default()
    })
}
