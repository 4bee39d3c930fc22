//! Tracking a whole dataset offline (`isfm track`, and `isfm run` when a
//! camera has images but no `features.csv`).
//!
//! A bad image never stops the run: an unreadable file, a wrong size or a
//! failed frame is counted in the [`TrackSummary`], logged, and the next
//! image is tracked against the last good one.

use crate::stereo::StereoKltTracker;
use crate::Tracker as _;
use crate::{GrayImage, ImageInput, KltConfig, KltStats, KltTracker, Mask, Result, TrackError};
use isfm_dataset::euroc::ImageEntry;
pub use isfm_dataset::gray::{decode_gray_bytes, decode_gray_scaled_bytes, reduce};
use isfm_dataset::ros2::BagImage;
use isfm_dataset::Dataset;
use isfm_proto::{CameraIntrinsics, FeatureFrame, ImuSample};
use nalgebra::{UnitQuaternion, Vector3};
use opencv::core::{Mat, Scalar, CV_8UC1};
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
    /// Wall time spent reading and decoding images, s.
    pub decode_s: f64,
    /// Wall time spent tracking decoded images, s.
    pub track_s: f64,
}

impl TrackSummary {
    /// Mean decoding and tracking time per image read, ms (0 with none).
    pub fn ms_per_image(&self) -> (f64, f64) {
        let n = (self.tracked + self.wrong_size + self.failed) as f64;
        if n == 0.0 {
            return (0.0, 0.0);
        }
        (1e3 * self.decode_s / n, 1e3 * self.track_s / n)
    }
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
    /// Nothing tracked yet of `images` listed.
    fn empty(images: usize) -> Tracked {
        Tracked {
            frames: Vec::new(),
            summary: TrackSummary {
                images,
                ..TrackSummary::default()
            },
        }
    }

    /// Mean features per output frame (0 with no frames).
    pub fn mean_features(&self) -> f64 {
        if self.frames.is_empty() {
            return 0.0;
        }
        let n: usize = self.frames.iter().map(|f| f.features.len()).sum();
        n as f64 / self.frames.len() as f64
    }
}

/// Camera `cam`'s calibration (`sensor.yaml`), or the error naming it.
fn camera_sensor(dataset: &Dataset, cam: u8) -> Result<&isfm_dataset::CameraSensor> {
    dataset.camera(cam).ok_or_else(|| {
        TrackError::Dataset(isfm_dataset::Error::Missing {
            path: dataset.camera_dir(cam).join("sensor.yaml"),
            what: "camera calibration",
        })
    })
}

/// Counts and logs why the image `label` gave no frame.
fn count_failure(summary: &mut TrackSummary, label: &str, e: &TrackError) {
    if matches!(
        e,
        TrackError::ImageSize { .. } | TrackError::ImageData { .. }
    ) {
        tracing::warn!(image = label, cause = %e, "image skipped");
        summary.wrong_size += 1;
    } else {
        tracing::warn!(image = label, cause = %e, "frame not tracked");
        summary.failed += 1;
    }
}

/// An image to track, wherever it is kept: a file of a EuRoC folder
/// ([`ImageEntry`]) or a message of a ROS 2 bag ([`BagImage`]).
pub trait ImageSource {
    /// When it was taken, ns.
    fn stamp_ns(&self) -> i64;
    /// What to call it in a log line (its file, or its bag topic and
    /// index).
    fn label(&self) -> String;
    /// Its pixels as 8-bit grey at 1/`factor` of its size, as
    /// [`decode_gray_scaled`] gives them; an error with the reason when it
    /// cannot be decoded.
    fn gray_scaled(&self, factor: u32) -> std::result::Result<(u32, u32, Vec<u8>), String>;
}

impl ImageSource for ImageEntry {
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }

    fn label(&self) -> String {
        self.path.display().to_string()
    }

    fn gray_scaled(&self, factor: u32) -> std::result::Result<(u32, u32, Vec<u8>), String> {
        decode_gray_scaled(&self.path, factor)
    }
}

impl ImageSource for BagImage {
    fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }

    fn label(&self) -> String {
        format!("{} message {}", self.topic, self.index)
    }

    fn gray_scaled(&self, factor: u32) -> std::result::Result<(u32, u32, Vec<u8>), String> {
        BagImage::gray_scaled(self, factor)
    }
}

/// Tracks camera `cam` of `dataset` with the calibration of its
/// `sensor.yaml`, each frame predicted from the gyro of `imu0` where the
/// dataset has one (see [`track_images_with_gyro`]). `progress` is called
/// after every image.
pub fn track_dataset(
    dataset: &Dataset,
    cam: u8,
    config: &KltConfig,
    progress: &mut dyn FnMut(Progress),
) -> Result<Tracked> {
    let sensor = camera_sensor(dataset, cam)?;
    let listing = dataset.read_images(cam)?;
    let imu = read_gyro(dataset);
    let mut tracked = track_camera(&listing.rows, cam, sensor, &imu, config, progress)?;
    tracked.summary.listing_rejected = listing.rejected.len();
    Ok(tracked)
}

/// Tracks camera `cam`'s `images` (time order) with the calibration
/// `sensor`, each frame predicted from the gyro of `imu` (time order;
/// see [`track_images_with_gyro`]): [`track_dataset`] for images from
/// elsewhere, a ROS 2 bag's.
pub fn track_camera<S: ImageSource>(
    images: &[S],
    cam: u8,
    sensor: &isfm_dataset::CameraSensor,
    imu: &[ImuSample],
    config: &KltConfig,
    progress: &mut dyn FnMut(Progress),
) -> Result<Tracked> {
    let tracker = KltTracker::new(cam, sensor.intrinsics, config.clone())?
        .with_body_from_camera(sensor.body_from_camera.rotation);
    track_images_with_gyro(images, tracker, imu, progress)
}

/// Tracks cameras 0 and 1 of `dataset` as a stereo pair
/// ([`StereoKltTracker`], the epipolar check under their `sensor.yaml`
/// calibrations): camera 1's features are camera 0's matched across the
/// pair, under camera 0's track ids. Images of camera 0 without a camera-1
/// image of the same stamp are tracked alone; camera 1's without a partner
/// are counted as failed. `progress` counts camera 0's images.
pub fn track_dataset_stereo(
    dataset: &Dataset,
    config: &KltConfig,
    progress: &mut dyn FnMut(Progress),
) -> Result<[Tracked; 2]> {
    let (c0, c1) = (camera_sensor(dataset, 0)?, camera_sensor(dataset, 1)?);
    let (l0, l1) = (dataset.read_images(0)?, dataset.read_images(1)?);
    let imu = read_gyro(dataset);
    let mut out = track_stereo([c0, c1], [&l0.rows, &l1.rows], &imu, config, progress)?;
    out[0].summary.listing_rejected = l0.rejected.len();
    out[1].summary.listing_rejected = l1.rejected.len();
    Ok(out)
}

/// [`track_dataset_stereo`] for images from elsewhere (a ROS 2 bag's):
/// cameras 0 and 1 with calibrations `sensors` and images `images` (each
/// in time order), predicted from the gyro of `imu`.
pub fn track_stereo<S: ImageSource>(
    sensors: [&isfm_dataset::CameraSensor; 2],
    images: [&[S]; 2],
    imu: &[ImuSample],
    config: &KltConfig,
    progress: &mut dyn FnMut(Progress),
) -> Result<[Tracked; 2]> {
    let mut tracker = StereoKltTracker::new(sensors[0], sensors[1], config.clone())?;
    let [l0, l1] = images;
    let right: std::collections::HashMap<i64, &S> = l1.iter().map(|e| (e.stamp_ns(), e)).collect();
    let mut gyro = GyroIntegrator::new(imu);
    let mut last_stamp: Option<i64> = None;
    let mut out = [Tracked::empty(l0.len()), Tracked::empty(l1.len())];
    let reduction = tracker.left_mut().reduction();
    for (i, e0) in l0.iter().enumerate() {
        let started = std::time::Instant::now();
        let decoded0 = e0.gray_scaled(reduction);
        out[0].summary.decode_s += started.elapsed().as_secs_f64();
        let started = std::time::Instant::now();
        let partner = right.get(&e0.stamp_ns()).copied();
        let decoded1 = partner.map(|e1| (e1, e1.gray_scaled(reduction)));
        out[1].summary.decode_s += started.elapsed().as_secs_f64();
        progress(Progress {
            done: i + 1,
            total: l0.len(),
        });
        let (w0, h0, px0) = match decoded0 {
            Ok(d) => d,
            Err(cause) => {
                tracing::warn!(image = e0.label(), %cause, "image skipped");
                out[0].summary.unreadable += 1;
                continue;
            }
        };
        if let Some(r) = last_stamp.and_then(|t0| gyro.body_rotation(t0, e0.stamp_ns())) {
            tracker.left_mut().predict_body_rotation(r);
        }
        last_stamp = Some(e0.stamp_ns());
        let i0 = ImageInput {
            stamp_ns: e0.stamp_ns(),
            camera: 0,
            image: Some(GrayImage {
                width: w0,
                height: h0,
                data: &px0,
            }),
        };
        let started = std::time::Instant::now();
        let result = match &decoded1 {
            Some((e1, Ok((w1, h1, px1)))) => {
                let i1 = ImageInput {
                    stamp_ns: e1.stamp_ns(),
                    camera: 1,
                    image: Some(GrayImage {
                        width: *w1,
                        height: *h1,
                        data: px1,
                    }),
                };
                tracker.track_synchronized(&[i0, i1])
            }
            Some((e1, Err(cause))) => {
                tracing::warn!(image = e1.label(), %cause, "image skipped");
                out[1].summary.unreadable += 1;
                tracker.track(&i0).map(|f| vec![f])
            }
            None => tracker.track(&i0).map(|f| vec![f]),
        };
        // Both cameras' tracking is one call: it goes to camera 0.
        out[0].summary.track_s += started.elapsed().as_secs_f64();
        match result {
            Ok(frames) => {
                for f in frames {
                    let k = usize::from(f.camera.min(1));
                    out[k].frames.push(f);
                    out[k].summary.tracked += 1;
                }
            }
            Err(e) => count_failure(&mut out[0].summary, &e0.label(), &e),
        }
    }
    let stamps0: std::collections::HashSet<i64> = l0.iter().map(|e| e.stamp_ns()).collect();
    out[1].summary.failed += l1
        .iter()
        .filter(|e| !stamps0.contains(&e.stamp_ns()))
        .count();
    out[0].summary.klt = tracker.left_mut().stats();
    let st = tracker.stats();
    tracing::info!(
        offered = st.offered,
        matched = st.matched,
        lost_flow = st.lost_flow,
        lost_forward_backward = st.lost_forward_backward,
        lost_epipolar = st.lost_epipolar,
        "stereo matching"
    );
    Ok(out)
}

/// Tracks the listed images with `tracker` (whose camera, calibration and
/// mask are already set). The lower-level form of [`track_dataset`], for a
/// calibration from elsewhere (a Kalibr camchain) or a mask.
pub fn track_images(
    images: &[ImageEntry],
    tracker: KltTracker,
    progress: &mut dyn FnMut(Progress),
) -> Result<Tracked> {
    track_images_with_gyro(images, tracker, &[], progress)
}

/// [`track_images`], each frame's features predicted from the gyro's
/// rotation since the last image ([`KltTracker::predict_body_rotation`];
/// the tracker needs its mounting, [`KltTracker::with_body_from_camera`]).
/// `imu` in time order; frames it does not cover are tracked without a
/// prediction.
pub fn track_images_with_gyro<S: ImageSource>(
    images: &[S],
    mut tracker: KltTracker,
    imu: &[ImuSample],
    progress: &mut dyn FnMut(Progress),
) -> Result<Tracked> {
    let camera = tracker.camera();
    let mut gyro = GyroIntegrator::new(imu);
    let mut last_stamp: Option<i64> = None;
    let mut frames = Vec::with_capacity(images.len());
    let mut summary = TrackSummary {
        images: images.len(),
        ..TrackSummary::default()
    };
    for (i, entry) in images.iter().enumerate() {
        // Decoded straight at the size the tracker works at: a JPEG's DCT
        // scaling skips most of the decoder's work for a reduced tracker.
        let started = std::time::Instant::now();
        let decoded = entry.gray_scaled(tracker.reduction());
        summary.decode_s += started.elapsed().as_secs_f64();
        match decoded {
            Ok((width, height, pixels)) => {
                let input = ImageInput {
                    stamp_ns: entry.stamp_ns(),
                    camera,
                    image: Some(GrayImage {
                        width,
                        height,
                        data: &pixels,
                    }),
                };
                if let Some(r) = last_stamp.and_then(|t0| gyro.body_rotation(t0, entry.stamp_ns()))
                {
                    tracker.predict_body_rotation(r);
                }
                last_stamp = Some(entry.stamp_ns());
                let started = std::time::Instant::now();
                let result = tracker.track(&input);
                summary.track_s += started.elapsed().as_secs_f64();
                match result {
                    Ok(frame) => {
                        frames.push(frame);
                        summary.tracked += 1;
                    }
                    Err(e) => count_failure(&mut summary, &entry.label(), &e),
                }
            }
            Err(cause) => {
                tracing::warn!(image = entry.label(), %cause, "image skipped");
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

/// The dataset's IMU samples for a gyro prediction; none (tracking goes on
/// without a prediction, with a warning) when `imu0/data.csv` is missing
/// or unreadable.
pub fn read_gyro(dataset: &Dataset) -> Vec<ImuSample> {
    if !dataset.imu_csv().is_file() {
        return Vec::new();
    }
    match dataset.read_imu() {
        Ok(l) => l.rows,
        Err(e) => {
            tracing::warn!(cause = %e, "IMU unreadable: tracking without the gyro's prediction");
            Vec::new()
        }
    }
}

/// Reads an image file as 8-bit grey. A missing or undecodable file is an
/// error with the reason, not a panic.
pub fn read_gray(path: &Path) -> std::result::Result<Mat, String> {
    let (width, height, pixels) = decode_gray(path)?;
    let (w, h) = (
        i32::try_from(width).map_err(|_| "too wide")?,
        i32::try_from(height).map_err(|_| "too tall")?,
    );
    let mut mat = Mat::new_rows_cols_with_default(h, w, CV_8UC1, Scalar::all(0.0))
        .map_err(|e| e.to_string())?;
    mat.data_bytes_mut()
        .map_err(|e| e.to_string())?
        .copy_from_slice(&pixels);
    Ok(mat)
}

/// Decodes a PNG, JPEG or BMP file (told by its content, not its name) to
/// 8-bit grey, row-major: width, height, pixels (see
/// [`isfm_dataset::gray`] for why these decoders and conversions).
pub fn decode_gray(path: &Path) -> std::result::Result<(u32, u32, Vec<u8>), String> {
    if !path.is_file() {
        return Err("no such file".into());
    }
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    decode_gray_bytes(&bytes)
}

/// Decodes an image file to 8-bit grey at 1/`factor` of its size
/// (`factor` 1, 2, 4 or 8), as [`decode_gray_scaled_bytes`] does its
/// bytes.
pub fn decode_gray_scaled(
    path: &Path,
    factor: u32,
) -> std::result::Result<(u32, u32, Vec<u8>), String> {
    if !matches!(factor, 1 | 2 | 4 | 8) {
        return Err(format!("reduction factor {factor} is not 1, 2, 4 or 8"));
    }
    let bytes = std::fs::read(path).map_err(|e| e.to_string())?;
    decode_gray_scaled_bytes(&bytes, factor)
}

/// The body's rotation between two instants from the gyro: the product of
/// the increments `Exp(ω dt)` of the samples between them, each sample's
/// rate held until the next one. Samples must be in time order (as the
/// dataset reader gives them); lookups must come in time order too, since
/// the search resumes where the last one ended.
pub struct GyroIntegrator<'a> {
    samples: &'a [ImuSample],
    cursor: usize,
}

impl<'a> GyroIntegrator<'a> {
    /// Integrates over `samples` (time order).
    pub fn new(samples: &'a [ImuSample]) -> GyroIntegrator<'a> {
        GyroIntegrator { samples, cursor: 0 }
    }

    /// `before_from_now`: vectors in the body frame at `t1_ns` to the body
    /// frame at `t0_ns` (what [`crate::KltTracker::predict_body_rotation`]
    /// takes). `None` unless the samples cover `[t0_ns, t1_ns]`, or when
    /// `t1_ns < t0_ns`.
    pub fn body_rotation(&mut self, t0_ns: i64, t1_ns: i64) -> Option<UnitQuaternion<f64>> {
        let s = self.samples;
        if t1_ns < t0_ns || s.is_empty() || s[0].stamp_ns > t0_ns {
            return None;
        }
        if s.last().is_none_or(|l| l.stamp_ns < t1_ns) {
            return None;
        }
        // The last sample at or before t0.
        while self.cursor + 1 < s.len() && s[self.cursor + 1].stamp_ns <= t0_ns {
            self.cursor += 1;
        }
        while self.cursor > 0 && s[self.cursor].stamp_ns > t0_ns {
            self.cursor -= 1;
        }
        let mut q = UnitQuaternion::identity();
        let mut i = self.cursor;
        let mut t = t0_ns;
        while t < t1_ns && i < s.len() {
            let end = s.get(i + 1).map_or(t1_ns, |n| n.stamp_ns.min(t1_ns));
            if end > t {
                let w = Vector3::from(s[i].gyro_rad_s);
                if w.iter().all(|v| v.is_finite()) {
                    let dt = (end - t) as f64 * 1e-9;
                    q *= UnitQuaternion::from_scaled_axis(w * dt);
                }
                t = end;
            }
            i += 1;
        }
        Some(q)
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn images_decode_to_grey_as_opencv_reads_them() {
        let dir = tempfile::tempdir().expect("temp dir");
        let at = |name: &str| dir.path().join(name);
        // 8-bit grey: the bytes as they are, in a file whose name says
        // nothing of its format.
        let grey = image::GrayImage::from_fn(7, 3, |x, y| image::Luma([(x * 30 + y) as u8]));
        grey.save_with_format(at("grey.img"), image::ImageFormat::Png)
            .expect("write");
        let (w, h, px) = decode_gray(&at("grey.img")).expect("decodes");
        assert_eq!((w, h), (7, 3));
        assert_eq!(px, grey.into_raw());
        // 16-bit grey keeps its high byte.
        let deep = image::ImageBuffer::<image::Luma<u16>, Vec<u16>>::from_pixel(
            2,
            2,
            image::Luma([0x8fff]),
        );
        deep.save(at("deep.png")).expect("write");
        assert_eq!(
            decode_gray(&at("deep.png")).expect("decodes").2,
            vec![0x8f; 4]
        );
        // Colour: BT.601 weights, as cv::cvtColor.
        let rgb = image::RgbImage::from_pixel(1, 1, image::Rgb([200, 100, 50]));
        rgb.save(at("rgb.png")).expect("write");
        let expect = (0.299f64 * 200.0 + 0.587 * 100.0 + 0.114 * 50.0).round() as u8;
        assert_eq!(
            decode_gray(&at("rgb.png")).expect("decodes").2,
            vec![expect]
        );
        // What is not an image is an error, not a panic.
        std::fs::write(at("bad.png"), b"\x89PNG but not really").expect("write");
        assert!(decode_gray(&at("bad.png")).is_err());
        assert!(decode_gray(&at("missing.png")).is_err());
        // And the Mat holds the same pixels.
        let mat = read_gray(&at("grey.img")).expect("decodes");
        let view = gray_view(&mat).expect("8-bit grey");
        assert_eq!((view.width, view.height), (7, 3));
        assert_eq!(view.data[7 * 2 + 3], 3 * 30 + 2);
    }

    #[test]
    fn a_reduced_decode_is_the_block_average_of_the_full_one() {
        let dir = tempfile::tempdir().expect("temp dir");
        // A smooth grey ramp: JPEG's loss is small on it, so the DCT-scaled
        // decode and the block average of the full decode must agree.
        let img = image::GrayImage::from_fn(64, 48, |x, y| image::Luma([(2 * x + y) as u8]));
        let jpg = dir.path().join("ramp.jpg");
        img.save_with_format(&jpg, image::ImageFormat::Jpeg)
            .expect("write");
        let png = dir.path().join("ramp.png");
        img.save_with_format(&png, image::ImageFormat::Png)
            .expect("write");
        let (w, h, full) = decode_gray_scaled(&jpg, 1).expect("decodes");
        assert_eq!((w, h), (64, 48));
        for path in [&jpg, &png] {
            let (rw, rh, half) = decode_gray_scaled(path, 2).expect("decodes");
            assert_eq!((rw, rh), (32, 24));
            for y in 1..rh - 1 {
                for x in 1..rw - 1 {
                    let (fx, fy) = (2 * x as usize, 2 * y as usize);
                    let avg = (u32::from(full[fy * 64 + fx])
                        + u32::from(full[fy * 64 + fx + 1])
                        + u32::from(full[(fy + 1) * 64 + fx])
                        + u32::from(full[(fy + 1) * 64 + fx + 1]))
                        / 4;
                    let got = u32::from(half[(y * rw + x) as usize]);
                    assert!(got.abs_diff(avg) <= 3, "({x}, {y}): {got} vs {avg}");
                }
            }
        }
        assert!(decode_gray_scaled(&jpg, 3).is_err());
        assert!(decode_gray_scaled(&dir.path().join("missing.jpg"), 2).is_err());
    }

    #[test]
    fn the_gyro_integrates_to_the_rotation_between_two_stamps() {
        // 0.5 rad/s about z, sampled every 5 ms.
        let samples: Vec<ImuSample> = (0..100)
            .map(|i| ImuSample {
                stamp_ns: i * 5_000_000,
                gyro_rad_s: [0.0, 0.0, 0.5],
                accel_m_s2: [0.0, 0.0, 9.81],
            })
            .collect();
        let mut g = GyroIntegrator::new(&samples);
        // Between samples at both ends: 0.1 s.
        let q = g.body_rotation(12_000_000, 112_000_000).expect("covered");
        let angle = q.scaled_axis();
        assert!((angle.z - 0.05).abs() < 1e-9, "{angle:?}");
        assert!(angle.x.abs() < 1e-12 && angle.y.abs() < 1e-12);
        // Later lookups resume; earlier ones are still answered.
        assert!(g.body_rotation(200_000_000, 300_000_000).is_some());
        assert!(g.body_rotation(0, 10_000_000).is_some());
        // Outside the samples, or backwards: nothing.
        assert!(g.body_rotation(400_000_000, 600_000_000).is_none());
        assert!(g.body_rotation(-1, 10).is_none());
        assert!(g.body_rotation(20, 10).is_none());
    }
}
