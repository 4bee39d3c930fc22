//! # isfm-tracker: point tracks from camera images
//!
//! Every tracker turns the images of one camera into [`FeatureFrame`]s:
//! stable track ids, raw pixels and undistorted normalised coordinates, so
//! the estimator never needs the lens model. The estimator cannot tell the
//! implementations apart; they are swapped behind the [`Tracker`] trait:
//!
//! - [`KltTracker`]: OpenCV pyramidal Lucas–Kanade with grid-bucketed
//!   detection, a forward–backward check and RANSAC on the epipolar
//!   geometry (see [`klt`] for the pipeline and why each stage is there).
//! - [`stereo::StereoKltTracker`]: camera 0 tracked by a [`KltTracker`],
//!   its features matched into camera 1 under the same ids.
//! - [`reference::ReferenceTracker`]: the plain OpenCV pipeline the KLT
//!   tracker is compared with ([`eval`] holds the measures).
//! - [`CsvReplay`]: a pre-tracked `features.csv` played back through the
//!   same trait.
//!
//! [`track_dataset`] runs a tracker over an EuRoC dataset (what
//! `isfm track` and the offline runner call); [`cli`] holds the
//! `isfm track` arguments; [`service`] is the tracker on the bus
//! (`isfm tracker`: images from a dataset or the image topic, features out).
#![deny(missing_docs)]

pub mod cli;
pub mod eval;
pub mod klt;
pub mod offline;
pub mod reference;
pub mod replay;
pub mod service;
pub mod stereo;

pub use klt::{Detection, Equalize, GeometricCheck, KltConfig, KltStats, KltTracker, Mask};
pub use offline::{
    track_camera, track_dataset, track_dataset_stereo, track_images, track_stereo, ImageSource,
    Progress, TrackSummary, Tracked,
};
pub use replay::CsvReplay;

use isfm_proto::{CameraImage, FeatureFrame, PixelFormat};

/// An 8-bit grey image borrowed from its owner: rows top to bottom, no
/// padding (`data.len() == width * height`).
#[derive(Clone, Copy, Debug)]
pub struct GrayImage<'a> {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// The pixels, row-major.
    pub data: &'a [u8],
}

impl<'a> GrayImage<'a> {
    /// Borrows the pixels of a bus image; `None` unless it is `Mono8` with
    /// exactly `width × height` bytes (a colour image must be converted by
    /// its producer: the tracker does not guess a conversion).
    pub fn from_camera_image(image: &'a CameraImage) -> Option<GrayImage<'a>> {
        let n = image.width as usize * image.height as usize;
        (image.format == PixelFormat::Mono8 && image.data.len() == n).then_some(GrayImage {
            width: image.width,
            height: image.height,
            data: &image.data,
        })
    }
}

/// What a tracker is given at one instant of one camera.
#[derive(Clone, Copy, Debug)]
pub struct ImageInput<'a> {
    /// Sensor-clock time of the exposure, ns; copied to the output frame.
    pub stamp_ns: i64,
    /// Camera index `n` (`cam{n}`).
    pub camera: u8,
    /// The raw (distorted) image; `None` for sources that need none (a
    /// replay driven by time stamps only).
    pub image: Option<GrayImage<'a>>,
}

/// Why a frame could not be tracked. None of these is fatal to a tracker:
/// after an error, the next frame is tracked against the last good one.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrackError {
    /// The input belongs to another camera than the tracker's.
    #[error("image of camera {got} given to the tracker of camera {expected}")]
    WrongCamera {
        /// The tracker's camera.
        expected: u8,
        /// The input's camera.
        got: u8,
    },
    /// An image-based tracker was given no image.
    #[error("no image in the input")]
    NoImage,
    /// The image size differs from the calibration's.
    #[error("image is {got_width}×{got_height}, the calibration says {width}×{height}")]
    ImageSize {
        /// Calibrated width, pixels.
        width: u32,
        /// Calibrated height, pixels.
        height: u32,
        /// Width of the image given.
        got_width: u32,
        /// Height of the image given.
        got_height: u32,
    },
    /// The pixel buffer does not hold `width × height` bytes.
    #[error("image buffer holds {got} bytes, {expected} expected")]
    ImageData {
        /// `width × height`.
        expected: usize,
        /// The buffer length.
        got: usize,
    },
    /// A configuration value is out of range.
    #[error("invalid tracker configuration: {0}")]
    Config(String),
    /// An OpenCV call failed.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
    /// A dataset file could not be used.
    #[error(transparent)]
    Dataset(#[from] isfm_dataset::Error),
}

/// Results of this crate.
pub type Result<T> = std::result::Result<T, TrackError>;

/// A source of feature tracks for one or more cameras.
///
/// A tracker keeps state between calls (the previous image, the live
/// tracks), so inputs must come in time order. Track ids are unique within
/// one camera's stream and never reused, even after [`Tracker::reset`].
pub trait Tracker {
    /// Tracks one image and returns the features seen in it. The frame
    /// carries the input's stamp and camera.
    fn track(&mut self, input: &ImageInput<'_>) -> Result<FeatureFrame>;

    /// Tracks images taken at the same instant by several cameras (stereo),
    /// one output frame per input, in input order. A multi-camera tracker
    /// overrides this to match features across the cameras and give a point
    /// seen by both the same id; the default tracks each image on its own,
    /// which is right for a single-camera tracker given one image.
    fn track_synchronized(&mut self, inputs: &[ImageInput<'_>]) -> Result<Vec<FeatureFrame>> {
        inputs.iter().map(|i| self.track(i)).collect()
    }

    /// Forgets every live track (after a gap, a seek or a relocalisation):
    /// the next frame starts new tracks with new ids.
    fn reset(&mut self);
}
