//! A dataset's images turned into feature frames when it has no
//! `features.csv`: OpenCV's KLT through `isfm-tracker`, in a build with
//! the `opencv` feature (the default). Without it (a base station, or a
//! vehicle that receives features), such a dataset is refused with a
//! message that says what to do, rather than run inertial-only.

use isfm_dataset::Dataset;
use isfm_proto::FeatureFrame;

/// Cameras 0 and 1 tracked as a stereo pair (camera 1's features under
/// camera 0's ids): the frames of each.
#[cfg(feature = "opencv")]
pub fn stereo(ds: &Dataset) -> anyhow::Result<[Vec<FeatureFrame>; 2]> {
    use anyhow::Context;
    tracing::info!("no features.csv: tracking cameras 0 and 1 as a stereo pair");
    let [a, b] =
        isfm_tracker::track_dataset_stereo(ds, &isfm_tracker::KltConfig::default(), &mut |_| {})
            .context("stereo tracking")?;
    log_tracked(0, &a.summary);
    log_tracked(1, &b.summary);
    Ok([a.frames, b.frames])
}

/// Camera `c` tracked alone.
#[cfg(feature = "opencv")]
pub fn mono(ds: &Dataset, c: u8) -> anyhow::Result<Vec<FeatureFrame>> {
    use anyhow::Context;
    tracing::info!(camera = c, "no features.csv: tracking the images");
    let tracked =
        isfm_tracker::track_dataset(ds, c, &isfm_tracker::KltConfig::default(), &mut |_| {})
            .with_context(|| format!("camera {c}: tracking"))?;
    log_tracked(usize::from(c), &tracked.summary);
    Ok(tracked.frames)
}

/// One line per tracked camera: how many images became frames and why the
/// others did not.
#[cfg(feature = "opencv")]
fn log_tracked(camera: usize, s: &isfm_tracker::TrackSummary) {
    tracing::info!(
        camera,
        images = s.images,
        tracked = s.tracked,
        unreadable = s.unreadable,
        wrong_size = s.wrong_size,
        failed = s.failed,
        listing_rejected = s.listing_rejected,
        "tracked"
    );
}

/// Without OpenCV: refused, naming the way out.
#[cfg(not(feature = "opencv"))]
pub fn stereo(ds: &Dataset) -> anyhow::Result<[Vec<FeatureFrame>; 2]> {
    Err(without_opencv(ds, 0))
}

/// Without OpenCV: refused, naming the way out.
#[cfg(not(feature = "opencv"))]
pub fn mono(ds: &Dataset, c: u8) -> anyhow::Result<Vec<FeatureFrame>> {
    Err(without_opencv(ds, c))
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
