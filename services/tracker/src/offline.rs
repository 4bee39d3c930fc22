//! Tracking a whole dataset offline (`isfm track`, and `isfm run` when a
//! camera has images but no `features.csv`).
//!
//! A bad image never stops the run: an unreadable file, a wrong size or a
//! failed frame is counted in the [`TrackSummary`], logged, and the next
//! image is tracked against the last good one.

use crate::Tracker as _;
use crate::{GrayImage, ImageInput, KltConfig, KltStats, KltTracker, Mask, Result, TrackError};
use isfm_dataset::euroc::ImageEntry;
use isfm_dataset::Dataset;
use isfm_proto::{CameraIntrinsics, FeatureFrame};
use opencv::core::Mat;
use opencv::imgcodecs;
use opencv::prelude::*;
use std::path::Path;

/// How far a run has got, for a progress bar.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Progress {
    /// Images handled so far (tracked or counted as failed).
    pub done: usize,
    /// Images listed in `data.csv`.
    pub total: usize,
}

/// What a run did, image by image.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TrackSummary {
    /// Images listed in `cam{n}/data.csv`.
    pub images: usize,
    /// Rows of `data.csv` the reader skipped (malformed, time going
    /// backwards).
    pub listing_rejected: usize,
    /// Images tracked (one output frame each).
    pub tracked: usize,
    /// Images that are missing or could not be decoded.
    pub unreadable: usize,
    /// Images whose size differs from the calibration.
    pub wrong_size: usize,
    /// Images the tracker failed on for another reason.
    pub failed: usize,
    /// The tracker's own counters at the end.
    pub klt: KltStats,
}

/// The result of tracking a camera of a dataset.
#[derive(Clone, Debug, PartialEq)]
pub struct Tracked {
    /// One frame per tracked image, in time order.
    pub frames: Vec<FeatureFrame>,
    /// Counts of what happened.
    pub summary: TrackSummary,
}

impl Tracked {
    /// Mean features per output frame (0 with no frames).
    pub fn mean_features(&self) -> f64 {
        if self.frames.is_empty() {
            return 0.0;
        }
        let n: usize = self.frames.iter().map(|f| f.features.len()).sum();
        n as f64 / self.frames.len() as f64
    }
}

/// Tracks camera `cam` of `dataset` with the calibration of its
/// `sensor.yaml`. `progress` is called after every image.
pub fn track_dataset(
    dataset: &Dataset,
    cam: u8,
    config: &KltConfig,
    progress: &mut dyn FnMut(Progress),
) -> Result<Tracked> {
    let sensor = dataset.camera(cam).ok_or_else(|| {
        TrackError::Dataset(isfm_dataset::Error::Missing {
            path: dataset.camera_dir(cam).join("sensor.yaml"),
            what: "camera calibration",
        })
    })?;
    let intrinsics = sensor.intrinsics;
    let listing = dataset.read_images(cam)?;
    let tracker = KltTracker::new(cam, intrinsics, config.clone())?;
    let mut tracked = track_images(&listing.rows, tracker, progress)?;
    tracked.summary.listing_rejected = listing.rejected.len();
    Ok(tracked)
}

/// Tracks the listed images with `tracker` (whose camera, calibration and
/// mask are already set). The lower-level form of [`track_dataset`], for a
/// calibration from elsewhere (a Kalibr camchain) or a mask.
pub fn track_images(
    images: &[ImageEntry],
    mut tracker: KltTracker,
    progress: &mut dyn FnMut(Progress),
) -> Result<Tracked> {
    let camera = tracker.camera();
    let mut frames = Vec::with_capacity(images.len());
    let mut summary = TrackSummary {
        images: images.len(),
        ..TrackSummary::default()
    };
    for (i, entry) in images.iter().enumerate() {
        match read_gray(&entry.path) {
            Ok(mat) => match gray_view(&mat) {
                Some(image) => {
                    let input = ImageInput {
                        stamp_ns: entry.stamp_ns,
                        camera,
                        image: Some(image),
                    };
                    match tracker.track(&input) {
                        Ok(frame) => {
                            frames.push(frame);
                            summary.tracked += 1;
                        }
                        Err(e @ (TrackError::ImageSize { .. } | TrackError::ImageData { .. })) => {
                            tracing::warn!(path = %entry.path.display(), cause = %e, "image skipped");
                            summary.wrong_size += 1;
                        }
                        Err(e) => {
                            tracing::warn!(path = %entry.path.display(), cause = %e, "frame not tracked");
                            summary.failed += 1;
                        }
                    }
                }
                None => {
                    tracing::warn!(path = %entry.path.display(), "image has an unexpected layout");
                    summary.unreadable += 1;
                }
            },
            Err(cause) => {
                tracing::warn!(path = %entry.path.display(), %cause, "image skipped");
                summary.unreadable += 1;
            }
        }
        progress(Progress {
            done: i + 1,
            total: images.len(),
        });
    }
    summary.klt = tracker.stats();
    Ok(Tracked { frames, summary })
}

/// Reads an image file as 8-bit grey. A missing or undecodable file is an
/// error with the reason, not a panic.
pub fn read_gray(path: &Path) -> std::result::Result<Mat, String> {
    if !path.is_file() {
        return Err("no such file".into());
    }
    let mat = imgcodecs::imread(path, imgcodecs::IMREAD_GRAYSCALE).map_err(|e| e.to_string())?;
    if mat.empty() {
        return Err("not a decodable image".into());
    }
    Ok(mat)
}

/// Borrows a grey `Mat`'s pixels; `None` unless it is continuous 8-bit
/// single-channel.
pub fn gray_view(mat: &Mat) -> Option<GrayImage<'_>> {
    if mat.typ() != opencv::core::CV_8UC1 || !mat.is_continuous() {
        return None;
    }
    let data = mat.data_bytes().ok()?;
    Some(GrayImage {
        width: mat.cols() as u32,
        height: mat.rows() as u32,
        data,
    })
}

/// Makes the tracker for camera `cam`: `intrinsics` and an optional mask
/// file.
pub fn make_tracker(
    cam: u8,
    intrinsics: CameraIntrinsics,
    config: &KltConfig,
    mask: Option<&Path>,
) -> Result<KltTracker> {
    let tracker = KltTracker::new(cam, intrinsics, config.clone())?;
    match mask {
        Some(path) => tracker.with_mask(Mask::from_image_file(path)?),
        None => Ok(tracker),
    }
}
