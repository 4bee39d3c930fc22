//! A dataset's images (or a ROS 2 bag's) turned into feature frames
//! when it has no `features.csv`: OpenCV's KLT through `isfm-tracker`, in a build with
//! the `opencv` feature (the default). Without it (a base station, or a
//! vehicle that receives features), such a dataset is refused with a
//! message that says what to do, rather than run inertial-only.

use isfm_dataset::ros2::Bag;
use isfm_dataset::{CameraSensor, ConfigFile, Dataset};
use isfm_proto::FeatureFrame;

/// Cameras 0 and 1 tracked as a stereo pair (camera 1's features under
/// camera 0's ids): the frames of each.
#[cfg(feature = "opencv")]
pub fn stereo(ds: &Dataset, config: &ConfigFile) -> anyhow::Result<[Vec<FeatureFrame>; 2]> {
    use anyhow::Context;
    tracing::info!("no features.csv: tracking cameras 0 and 1 as a stereo pair");
    let [a, b] = isfm_tracker::track_dataset_stereo(ds, &klt(config)?, &mut |_| {})
        .context("stereo tracking")?;
    log_tracked(0, &a.summary);
    log_tracked(1, &b.summary);
    Ok([a.frames, b.frames])
}

/// Camera `c` tracked alone.
#[cfg(feature = "opencv")]
pub fn mono(ds: &Dataset, c: u8, config: &ConfigFile) -> anyhow::Result<Vec<FeatureFrame>> {
    use anyhow::Context;
    tracing::info!(camera = c, "no features.csv: tracking the images");
    let tracked = isfm_tracker::track_dataset(ds, c, &klt(config)?, &mut |_| {})
        .with_context(|| format!("camera {c}: tracking"))?;
    log_tracked(usize::from(c), &tracked.summary);
    Ok(tracked.frames)
}

/// A ROS 2 bag's cameras 0 and 1 tracked as a stereo pair, with the
/// calibrations `sensors`: the frames of each.
#[cfg(feature = "opencv")]
pub fn bag_stereo(
    bag: &Bag,
    sensors: [&CameraSensor; 2],
    config: &ConfigFile,
) -> anyhow::Result<[Vec<FeatureFrame>; 2]> {
    use anyhow::Context;
    let (Some((_, l0)), Some((_, l1))) = (bag.cameras.first(), bag.cameras.get(1)) else {
        anyhow::bail!("stereo tracking needs the images of cameras 0 and 1");
    };
    tracing::info!("tracking the bag's cameras 0 and 1 as a stereo pair");
    let [a, b] = isfm_tracker::track_stereo(
        sensors,
        [l0.as_slice(), l1.as_slice()],
        &bag.imu,
        &klt(config)?,
        &mut |_| {},
    )
    .context("stereo tracking")?;
    log_tracked(0, &a.summary);
    log_tracked(1, &b.summary);
    Ok([a.frames, b.frames])
}

/// A ROS 2 bag's camera `c` tracked alone, with the calibration `sensor`.
#[cfg(feature = "opencv")]
pub fn bag_mono(
    bag: &Bag,
    c: u8,
    sensor: &CameraSensor,
    config: &ConfigFile,
) -> anyhow::Result<Vec<FeatureFrame>> {
    use anyhow::Context;
    let Some((topic, images)) = bag.cameras.get(usize::from(c)) else {
        anyhow::bail!("camera {c}: no image topic read from the bag");
    };
    tracing::info!(camera = c, topic, "tracking the bag's images");
    let tracked =
        isfm_tracker::track_camera(images, c, sensor, &bag.imu, &klt(config)?, &mut |_| {})
            .with_context(|| format!("camera {c} ({topic}): tracking"))?;
    log_tracked(usize::from(c), &tracked.summary);
    Ok(tracked.frames)
}

/// The tracker's tuning: the defaults where `config`'s `[tracker]` section
/// is silent; an error naming the key when a value is unknown or out of
/// its range.
#[cfg(feature = "opencv")]
pub fn klt(config: &ConfigFile) -> anyhow::Result<isfm_tracker::KltConfig> {
    use anyhow::Context;
    isfm_tracker::KltConfig::from_config(config)
        .context("the [tracker] section of the configuration")
}

/// One line per tracked camera: how many images became frames and why the
/// others did not.
#[cfg(feature = "opencv")]
fn log_tracked(camera: usize, s: &isfm_tracker::TrackSummary) {
    let (decode_ms, track_ms) = s.ms_per_image();
    tracing::info!(
        camera,
        decode_ms_per_image = format!("{decode_ms:.2}"),
        track_ms_per_image = format!("{track_ms:.2}"),
        images = s.images,
        tracked = s.tracked,
        unreadable = s.unreadable,
        wrong_size = s.wrong_size,
        failed = s.failed,
        listing_rejected = s.listing_rejected,
        "tracked"
    );
    if let Some(share) = s.klt.prediction_hurts() {
        let cam = u8::try_from(camera).unwrap_or(u8::MAX);
        tracing::warn!("{}", isfm_tracker::cli::prediction_warning(cam, share));
    }
}

/// Without OpenCV: refused, naming the way out.
#[cfg(not(feature = "opencv"))]
pub fn stereo(ds: &Dataset, _: &ConfigFile) -> anyhow::Result<[Vec<FeatureFrame>; 2]> {
    Err(without_opencv(ds, 0))
}

/// Without OpenCV: refused, naming the way out.
#[cfg(not(feature = "opencv"))]
pub fn mono(ds: &Dataset, c: u8, _: &ConfigFile) -> anyhow::Result<Vec<FeatureFrame>> {
    Err(without_opencv(ds, c))
}

/// Without OpenCV: refused, naming the way out.
#[cfg(not(feature = "opencv"))]
pub fn bag_stereo(
    _: &Bag,
    _: [&CameraSensor; 2],
    _: &ConfigFile,
) -> anyhow::Result<[Vec<FeatureFrame>; 2]> {
    Err(bag_without_opencv())
}

/// Without OpenCV: refused, naming the way out.
#[cfg(not(feature = "opencv"))]
pub fn bag_mono(
    _: &Bag,
    _: u8,
    _: &CameraSensor,
    _: &ConfigFile,
) -> anyhow::Result<Vec<FeatureFrame>> {
    Err(bag_without_opencv())
}

#[cfg(not(feature = "opencv"))]
fn bag_without_opencv() -> anyhow::Error {
    anyhow::anyhow!(
        "a ROS 2 bag's images need the tracker, and this isfm is built without OpenCV (the \
         `opencv` feature): run with an isfm built with it, or with --no-vision"
    )
}

#[cfg(not(feature = "opencv"))]
fn without_opencv(ds: &Dataset, c: u8) -> anyhow::Error {
    anyhow::anyhow!(
        "camera {c} has images but no {}, and this isfm is built without OpenCV (the `opencv` \
         feature): track the images with an isfm built with it (`isfm track`), or run with \
         --no-vision",
        ds.features_csv(c).display()
    )
}
