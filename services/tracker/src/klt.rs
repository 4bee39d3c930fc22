//! The OpenCV KLT tracker.
//!
//! Before stage 1 the image may be reduced ([`KltConfig::max_width_px`]),
//! equalised ([`KltConfig::equalize`]) or gain-compensated; before stage 2
//! a gyro rotation, when given ([`KltTracker::predict_body_rotation`]),
//! moves each track's starting point to where the rotation puts it.
//!
//! Each frame goes through these stages, in this order:
//!
//! 1. **Pyramid**: one image pyramid with Scharr derivatives per frame
//!    (`buildOpticalFlowPyramid`). It serves the forward flow of this frame,
//!    the backward check and the forward flow of the next frame, so no level
//!    is computed twice.
//! 2. **Pyramidal Lucas–Kanade** from the previous pyramid to this one.
//! 3. **Forward–backward check**: every point is tracked back to the
//!    previous image and dropped when it does not land within
//!    [`KltConfig::fb_threshold_px`] of where it started. This catches the
//!    failures LK itself reports as converged (occlusion, repeated texture,
//!    a patch sliding along an edge).
//! 4. **Border, mask and lens**: points near the image border or in a
//!    masked pixel are dropped, the rest undistorted with the camera model
//!    from `isfm-proto` (radial-tangential or equidistant).
//! 5. **Epipolar RANSAC** ([`KltConfig::geometric_check`]): a fundamental
//!    matrix between the undistorted points of the two frames (in ideal
//!    pinhole pixels, so the threshold is in pixels), and, with
//!    [`GeometricCheck::FundamentalAndHomography`], a homography beside
//!    it. Between two frames of a camera
//!    that only rotates, or stands still, every point fits a whole family of
//!    fundamental matrices, and RANSAC would pick the one that also admits
//!    a group of consistently wrong tracks. When the homography explains
//!    (almost) as many points as the fundamental matrix, the motion is
//!    treated as degenerate and a point must fit both.
//! 6. **Bucketing and detection**: tracks closer than half the minimum
//!    distance to an older track are merged into it (dropped), then, while
//!    fewer than [`KltConfig::detect_below_fraction`] of
//!    [`KltConfig::target_features`] live, new corners are found away from
//!    existing tracks, the grid cells that hold fewer than their share
//!    served first, so features stay spread over the image
//!    ([`Detection`]). With [`Detection::Cells`], a cell that yields
//!    nothing is left alone for a few frames (sky, a blank wall), which
//!    keeps detection off the per-frame cost.

use crate::{GrayImage, ImageInput, Result, TrackError, Tracker};
use isfm_proto::{CameraIntrinsics, Feature, FeatureFrame};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use opencv::core::{self, Mat, Point2f, Rect, Size, TermCriteria, Vector};
use opencv::prelude::*;
use opencv::{calib3d, imgproc, video};
use std::path::Path;

/// Tuning of the [`KltTracker`]. The defaults suit both EuRoC's 752×480
/// images at 20 Hz and a handheld 1280×720 camera at 17–25 Hz (the choice
/// is measured in `docs/experiments.md`, issue 23); each field says what
/// it trades.
#[derive(Clone, Debug, PartialEq)]
pub struct KltConfig {
    /// Features to keep alive per frame. Default 200: enough that the
    /// estimator can drop outliers and still hold several dozen, few enough
    /// to track in well under 3 ms.
    pub target_features: usize,
    /// Columns of the detection grid. Default 8.
    pub grid_cols: u32,
    /// Rows of the detection grid. Default 6 (cells of 94×80 px on
    /// 752×480).
    pub grid_rows: u32,
    /// Minimum distance between features, pixels of the tracked image.
    /// Default 20: at 200 features over 752×480 the mean spacing is about
    /// 40 px.
    pub min_distance_px: f64,
    /// `goodFeaturesToTrack` quality level, relative to the strongest corner
    /// of the cell ([`Detection::Cells`]) or of the image
    /// ([`Detection::Ranked`]). Default 0.01.
    pub quality_level: f64,
    /// Corner detector block size, pixels. Default 3.
    pub block_size: i32,
    /// Lucas–Kanade window side, pixels of the tracked image (odd).
    /// Default 21 (OpenCV's): a smaller window costs less, but on blurred,
    /// weakly textured images holds too little texture to lock on
    /// (`docs/experiments.md`, issue 23).
    pub window_px: i32,
    /// Pyramid levels above the tracked image. Default 2: with a 21 px
    /// window this follows about 40 px of motion in the tracked image
    /// (80 px of a 1280-wide frame tracked at half size), and a gyro
    /// prediction takes out the rotation's share before the search.
    pub pyramid_levels: i32,
    /// LK iterations per level. Default 10: a window that has not
    /// converged by then is on blur or an edge, where further iterations
    /// wander rather than converge.
    pub max_iterations: i32,
    /// LK stops when an update is smaller than this, pixels. Default 0.01.
    pub epsilon_px: f64,
    /// LK's minimum eigenvalue of the window's gradient matrix (OpenCV's
    /// normalised units); weaker windows are lost. Default 1e-4.
    pub min_eigen_threshold: f64,
    /// Forward–backward error above which a track is dropped, pixels of
    /// the tracked image. Default 1.5: handheld blur spreads the errors of
    /// good tracks beyond a pixel, while a lost track's error is usually
    /// several.
    pub fb_threshold_px: f64,
    /// Raise the forward–backward threshold of a frame to this multiple of
    /// its median forward–backward error, when that is larger than
    /// [`KltConfig::fb_threshold_px`]; 0 = a fixed threshold. Default 0.
    pub fb_relative: f64,
    /// Distance to the epipolar line above which a track is an outlier,
    /// ideal pixels of the full image. Default 4: a handheld camera's
    /// rolling shutter and the blur bend good tracks off a single two-view
    /// geometry by pixels; the check is kept for gross errors.
    pub ransac_threshold_px: f64,
    /// Homography transfer error above which a track is an outlier when the
    /// motion is degenerate (see the module docs), ideal pixels.
    /// Default 2.0.
    pub homography_threshold_px: f64,
    /// The motion counts as degenerate when the homography's inliers are at
    /// least this fraction of the fundamental matrix's. Default 0.9.
    pub degenerate_ratio: f64,
    /// RANSAC confidence. Default 0.99.
    pub ransac_confidence: f64,
    /// Points closer than this to the image border are dropped and none
    /// are detected there, pixels. Default 5.
    pub border_px: u32,
    /// Frames a grid cell is skipped after a detection found nothing in it.
    /// Default 5.
    pub empty_cell_backoff_frames: u32,
    /// Rescale each image's brightness to the previous one's before
    /// tracking. Default true: auto-exposure steps the gain by a few per
    /// cent, and LK, which assumes constant brightness, then loses the
    /// weakly textured tracks (seen on EuRoC V1_01).
    pub compensate_gain: bool,
    /// How fast the compensated brightness follows the real one, per frame
    /// (0 = never, 1 = no compensation). Default 0.05: a step of exposure
    /// is 95 % compensated at once and fully absorbed in about a second at
    /// 20 Hz, so a slow change of the scene cannot push the gain far.
    pub gain_follow: f64,
    /// Contrast equalisation of each image before tracking and detection.
    /// See [`Equalize`]. Default [`Equalize::None`]: CLAHE shortened the
    /// handheld recording's tracks (it lifts the sensor noise of blank
    /// walls into corners) and the gain compensation covers exposure
    /// steps.
    pub equalize: Equalize,
    /// CLAHE's clip limit (OpenCV units: multiples of a flat histogram's
    /// bin height) when [`KltConfig::equalize`] is [`Equalize::Clahe`].
    /// Default 2: higher limits amplify the sensor noise of blank walls
    /// into corners that do not last.
    pub clahe_clip_limit: f64,
    /// CLAHE's tiles per image side. Default 8, as OpenVINS.
    pub clahe_tiles: i32,
    /// Images wider than this, pixels, are tracked at half size (halved
    /// again until they fit); 0 tracks every image at full size. Detection
    /// distances, windows and borders are then in pixels of the reduced
    /// image, while the output stays in full-size pixels. Default 800: a
    /// 1280×720 frame is tracked at 640×360 (blur spans half as many
    /// pixels, the work is a quarter), a 752×480 one at full size.
    pub max_width_px: u32,
    /// The geometric check after the forward–backward one. See
    /// [`GeometricCheck`]. Default
    /// [`GeometricCheck::FundamentalAndHomography`]: when the camera only
    /// turns, a fundamental matrix admits any motion along the epipolar
    /// lines, and only the homography catches an object moving on its own.
    pub geometric_check: GeometricCheck,
    /// How new corners are chosen. See [`Detection`]. Default
    /// [`Detection::Ranked`]: corners of blank cells did not last a frame.
    pub detection: Detection,
    /// Start new tracks only once the live ones fall below this fraction of
    /// [`KltConfig::target_features`] (1 = top up every frame). Default
    /// 0.9: a detection pass over the whole image for one or two lost
    /// tracks costs more than it brings.
    pub detect_below_fraction: f64,
    /// With a rotation prediction ([`KltTracker::predict_body_rotation`]):
    /// drop a track that ends farther than this from where the rotation
    /// put it, pixels of the tracked image; 0 = no such check.
    /// Translation moves near points off the prediction, so this is a
    /// gross-error check only. Default 0.
    pub rotation_check_px: f64,
}

/// How new corners are chosen (both keep [`KltConfig::min_distance_px`]
/// from every live track and from each other).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Detection {
    /// `goodFeaturesToTrack` in each under-filled grid cell, its quality
    /// level relative to the cell's own strongest corner: a threshold that
    /// adapts to each cell's texture, so every cell gets its share, but on
    /// a blank wall that share is sensor noise that LK cannot follow.
    Cells,
    /// One ranking over the whole image, the quality level relative to the
    /// image's strongest corner (so the threshold follows the frame's
    /// overall texture, not each cell's): the strongest corners fill each
    /// under-filled cell's share first, then the remaining room goes to
    /// the strongest corners left anywhere. Blank cells stay empty instead
    /// of filling with noise, and the count still reaches the target where
    /// the texture is.
    Ranked,
}

/// Contrast equalisation before tracking.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Equalize {
    /// The image as it is (with [`KltConfig::compensate_gain`]).
    None,
    /// Contrast-limited adaptive histogram equalisation, as OpenVINS: it
    /// lifts the texture of dark and washed-out regions so both the corner
    /// detector and LK see it; gain compensation is then not needed, since
    /// every tile is renormalised anyway.
    Clahe,
}

/// Which tracks the two-view geometry rejects.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GeometricCheck {
    /// No geometric check: the forward–backward check only.
    None,
    /// RANSAC on the fundamental matrix only.
    Fundamental,
    /// RANSAC on the fundamental matrix and, when the motion looks
    /// degenerate (see the module docs), a homography too.
    FundamentalAndHomography,
}

impl Default for KltConfig {
    fn default() -> KltConfig {
        KltConfig {
            target_features: 200,
            grid_cols: 8,
            grid_rows: 6,
            min_distance_px: 20.0,
            quality_level: 0.01,
            block_size: 3,
            window_px: 21,
            pyramid_levels: 2,
            max_iterations: 10,
            epsilon_px: 0.01,
            min_eigen_threshold: 1e-4,
            fb_threshold_px: 1.5,
            fb_relative: 0.0,
            ransac_threshold_px: 4.0,
            homography_threshold_px: 2.0,
            degenerate_ratio: 0.9,
            ransac_confidence: 0.99,
            border_px: 5,
            empty_cell_backoff_frames: 5,
            compensate_gain: true,
            gain_follow: 0.05,
            equalize: Equalize::None,
            clahe_clip_limit: 2.0,
            clahe_tiles: 8,
            max_width_px: 800,
            geometric_check: GeometricCheck::FundamentalAndHomography,
            detection: Detection::Ranked,
            detect_below_fraction: 0.9,
            rotation_check_px: 0.0,
        }
    }
}

impl KltConfig {
    /// Checks every value is in its range.
    pub fn validate(&self) -> Result<()> {
        let bad = |what: &str| Err(TrackError::Config(what.to_owned()));
        if self.target_features == 0 {
            return bad("target_features must be at least 1");
        }
        if self.grid_cols == 0 || self.grid_rows == 0 {
            return bad("the grid needs at least one cell");
        }
        if self.window_px < 3 || self.window_px % 2 == 0 {
            return bad("window_px must be odd and at least 3");
        }
        if !(0..=8).contains(&self.pyramid_levels) {
            return bad("pyramid_levels must be 0..=8");
        }
        if self.max_iterations < 1 {
            return bad("max_iterations must be at least 1");
        }
        if self.block_size < 3 || self.block_size % 2 == 0 {
            return bad("block_size must be odd and at least 3");
        }
        let positive = [
            ("min_distance_px", self.min_distance_px),
            ("quality_level", self.quality_level),
            ("epsilon_px", self.epsilon_px),
            ("fb_threshold_px", self.fb_threshold_px),
            ("ransac_threshold_px", self.ransac_threshold_px),
            ("homography_threshold_px", self.homography_threshold_px),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(TrackError::Config(format!("{name} must be positive")));
            }
        }
        if !(self.min_eigen_threshold.is_finite() && self.min_eigen_threshold >= 0.0) {
            return bad("min_eigen_threshold must be non-negative");
        }
        if !(self.ransac_confidence > 0.0 && self.ransac_confidence < 1.0) {
            return bad("ransac_confidence must be in (0, 1)");
        }
        if !(0.0..=1.0).contains(&self.gain_follow) {
            return bad("gain_follow must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&self.degenerate_ratio) {
            return bad("degenerate_ratio must be in [0, 1]");
        }
        if !(self.clahe_clip_limit.is_finite() && self.clahe_clip_limit > 0.0) {
            return bad("clahe_clip_limit must be positive");
        }
        if !(1..=64).contains(&self.clahe_tiles) {
            return bad("clahe_tiles must be 1..=64");
        }
        if self.max_width_px != 0 && self.max_width_px < 64 {
            return bad("max_width_px must be 0 or at least 64");
        }
        if !(self.detect_below_fraction > 0.0 && self.detect_below_fraction <= 1.0) {
            return bad("detect_below_fraction must be in (0, 1]");
        }
        if !(self.fb_relative.is_finite() && self.fb_relative >= 0.0) {
            return bad("fb_relative must be non-negative");
        }
        if !(self.rotation_check_px.is_finite() && self.rotation_check_px >= 0.0) {
            return bad("rotation_check_px must be non-negative");
        }
        Ok(())
    }

    /// The factor (a power of two) images of `width` pixels are reduced by
    /// before tracking (see [`KltConfig::max_width_px`]).
    pub fn reduction_for(&self, width: u32) -> u32 {
        let mut f = 1;
        if self.max_width_px == 0 {
            return f;
        }
        while width / f > self.max_width_px && f < 8 {
            f *= 2;
        }
        f
    }
}

/// Where features may be tracked: a byte per pixel, zero = never (the
/// vehicle's own body in view, a lens vignette).
#[derive(Clone, Debug, PartialEq)]
pub struct Mask {
    width: u32,
    height: u32,
    data: Vec<u8>,
}

impl Mask {
    /// A mask from row-major bytes; `None` unless `data` holds
    /// `width × height` bytes.
    pub fn new(width: u32, height: u32, data: Vec<u8>) -> Option<Mask> {
        (data.len() == width as usize * height as usize).then_some(Mask {
            width,
            height,
            data,
        })
    }

    /// Reads a mask image (PNG, JPEG or BMP, taken as grey: see
    /// [`crate::offline::decode_gray`]).
    pub fn from_image_file(path: &Path) -> Result<Mask> {
        let (w, h, data) = crate::offline::decode_gray(path).map_err(|e| {
            TrackError::Config(format!(
                "mask {} could not be read as an image: {e}",
                path.display()
            ))
        })?;
        Mask::new(w, h, data).ok_or_else(|| {
            TrackError::Config(format!("mask {} has an unexpected layout", path.display()))
        })
    }

    fn allows(&self, u: f32, v: f32) -> bool {
        let (x, y) = (u.round(), v.round());
        if x < 0.0 || y < 0.0 || x >= self.width as f32 || y >= self.height as f32 {
            return false;
        }
        self.data[y as usize * self.width as usize + x as usize] != 0
    }
}

/// Counters of what the tracker did, since it was made. Health reports and
/// tuning read them; nothing in the tracker depends on them.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct KltStats {
    /// Frames tracked.
    pub frames: u64,
    /// New tracks started.
    pub detected: u64,
    /// Tracks LK reported lost (no convergence, weak texture, left the
    /// image).
    pub lost_flow: u64,
    /// Tracks that failed the forward–backward check.
    pub lost_forward_backward: u64,
    /// Tracks that came too close to the border or into the mask.
    pub lost_border_mask: u64,
    /// Tracks whose pixel could not be undistorted.
    pub lost_undistort: u64,
    /// Tracks rejected by the epipolar RANSAC.
    pub lost_ransac: u64,
    /// Tracks merged into an older neighbour.
    pub merged: u64,
    /// Frames where the homography check was applied (degenerate motion).
    pub degenerate_frames: u64,
    /// Tracks that ended too far from the rotation's prediction
    /// ([`KltConfig::rotation_check_px`]).
    pub lost_rotation: u64,
}

/// One live track.
#[derive(Clone, Copy, Debug)]
struct Track {
    id: u64,
    /// Frames it has been tracked over; older tracks win when two merge.
    age: u32,
    normalized: [f64; 2],
}

/// The OpenCV pyramidal-KLT tracker of one camera.
pub struct KltTracker {
    camera: u8,
    intrinsics: CameraIntrinsics,
    config: KltConfig,
    mask: Option<Mask>,
    /// The previous frame's pyramid; empty before the first frame and after
    /// a reset.
    prev_pyramid: Vector<Mat>,
    /// The pyramid before that, whose buffers the next frame's pyramid is
    /// built into: allocating ~2.5 MB afresh every frame costs page faults.
    spare_pyramid: Vector<Mat>,
    /// Live tracks and their pixels in the previous frame (parallel).
    tracks: Vec<Track>,
    points: Vector<Point2f>,
    next_id: u64,
    /// Per grid cell, the frame number from which it may be searched again.
    cell_retry_at: Vec<u64>,
    /// Mean brightness the previous pyramid was scaled to; `None` before
    /// the first frame.
    reference_mean: Option<f64>,
    /// A brightness to scale every image to, instead of following its own
    /// history: the second camera of a stereo pair is matched to the
    /// first's brightness.
    brightness_target: Option<f64>,
    /// Reused buffer for the gain-compensated image.
    scaled: Mat,
    /// Reused buffer: 255 where a new feature may be detected.
    detect_mask: Vec<u8>,
    /// The border (and user mask) part of `detect_mask`, built once.
    static_mask: Vec<u8>,
    stats: KltStats,
    /// Images are tracked at 1/`factor` of the calibrated size.
    factor: u32,
    /// Size of the tracked (reduced) image, pixels.
    work_width: u32,
    work_height: u32,
    /// Reused buffer for the reduced image.
    reduced: Mat,
    /// Reused buffer for the equalised image.
    equalized: Mat,
    clahe: Option<core::Ptr<imgproc::CLAHE>>,
    /// The camera's mounting rotation, IMU from camera; needed to turn a
    /// gyro rotation into a prediction.
    body_from_camera: Option<UnitQuaternion<f64>>,
    /// Camera-now-from-camera-before rotation for the next frame, if the
    /// gyro gave one.
    pending_rotation: Option<Matrix3<f64>>,
}

impl KltTracker {
    /// A tracker for camera `camera` with lens model `intrinsics`.
    pub fn new(camera: u8, intrinsics: CameraIntrinsics, config: KltConfig) -> Result<KltTracker> {
        config.validate()?;
        if intrinsics.width == 0 || intrinsics.height == 0 {
            return Err(TrackError::Config(
                "the calibration has a zero image size".into(),
            ));
        }
        let cells = (config.grid_cols * config.grid_rows) as usize;
        let factor = config.reduction_for(intrinsics.width);
        let clahe = match config.equalize {
            Equalize::Clahe => Some(imgproc::create_clahe(
                config.clahe_clip_limit,
                Size::new(config.clahe_tiles, config.clahe_tiles),
            )?),
            Equalize::None => None,
        };
        let mut t = KltTracker {
            factor,
            work_width: intrinsics.width.div_ceil(factor),
            work_height: intrinsics.height.div_ceil(factor),
            reduced: Mat::default(),
            equalized: Mat::default(),
            clahe,
            body_from_camera: None,
            pending_rotation: None,
            brightness_target: None,
            camera,
            intrinsics,
            config,
            mask: None,
            prev_pyramid: Vector::new(),
            spare_pyramid: Vector::new(),
            tracks: Vec::new(),
            points: Vector::new(),
            next_id: 0,
            reference_mean: None,
            scaled: Mat::default(),
            cell_retry_at: vec![0; cells],
            detect_mask: Vec::new(),
            static_mask: Vec::new(),
            stats: KltStats::default(),
        };
        t.build_static_mask();
        Ok(t)
    }

    /// Restricts tracking to the non-zero pixels of `mask`, which must have
    /// the calibration's size.
    pub fn with_mask(mut self, mask: Mask) -> Result<KltTracker> {
        if mask.width != self.intrinsics.width || mask.height != self.intrinsics.height {
            return Err(TrackError::Config(format!(
                "mask is {}×{}, the calibration says {}×{}",
                mask.width, mask.height, self.intrinsics.width, self.intrinsics.height
            )));
        }
        self.mask = Some(mask);
        self.build_static_mask();
        Ok(self)
    }

    /// Sets the camera's mounting rotation (IMU from camera, EuRoC's
    /// `T_BS` rotation), which [`KltTracker::predict_body_rotation`] needs.
    pub fn with_body_from_camera(mut self, body_from_camera: UnitQuaternion<f64>) -> KltTracker {
        self.body_from_camera = Some(body_from_camera);
        self
    }

    /// Predicts the next frame's feature positions from the IMU's rotation
    /// since the last frame: `before_from_now` takes vectors in the IMU
    /// frame at the next image to the IMU frame at the last one (the
    /// product of the gyro's increments between the two stamps). LK then
    /// starts from where the rotation moves each feature, at infinite
    /// depth, instead of from where it was: fast turns move features by
    /// more than the pyramid can follow, and blur makes the coarse levels
    /// unreliable. Applies to the next [`Tracker::track`] only; ignored
    /// without [`KltTracker::with_body_from_camera`].
    pub fn predict_body_rotation(&mut self, before_from_now: UnitQuaternion<f64>) {
        if let Some(bc) = self.body_from_camera {
            let c_before_from_c_now = bc.inverse() * before_from_now * bc;
            self.pending_rotation = Some(
                c_before_from_c_now
                    .inverse()
                    .to_rotation_matrix()
                    .into_inner(),
            );
        }
    }

    /// The factor images are reduced by before tracking (1: full size).
    pub fn reduction(&self) -> u32 {
        self.factor
    }

    /// A pixel of the tracked image in pixels of the full image: the
    /// centre of the block of full pixels it was averaged from.
    pub(crate) fn tracked_to_full(&self, p: Point2f) -> [f64; 2] {
        let f = self.factor as f64;
        let o = (f - 1.0) * 0.5;
        [p.x as f64 * f + o, p.y as f64 * f + o]
    }

    pub(crate) fn full_to_tracked(&self, q: [f64; 2]) -> Point2f {
        let f = self.factor as f64;
        let o = (f - 1.0) * 0.5;
        Point2f::new(((q[0] - o) / f) as f32, ((q[1] - o) / f) as f32)
    }

    /// The live tracks after the last frame: id, normalised coordinates,
    /// pixel of the tracked image.
    pub(crate) fn live(&self) -> Vec<(u64, [f64; 2], Point2f)> {
        self.tracks
            .iter()
            .zip(self.points.iter())
            .map(|(t, p)| (t.id, t.normalized, p))
            .collect()
    }

    /// The mean brightness the last image was scaled to before tracking
    /// (`None` before the first, or without gain compensation).
    pub(crate) fn brightness(&self) -> Option<f64> {
        self.reference_mean
    }

    /// Scales the next images to this mean brightness (see
    /// `brightness_target`).
    pub(crate) fn set_brightness_target(&mut self, target: Option<f64>) {
        self.brightness_target = target;
    }

    /// The last frame's pyramid (empty before the first).
    pub(crate) fn last_pyramid(&self) -> &Vector<Mat> {
        &self.prev_pyramid
    }

    /// Hands a pyramid made by [`KltTracker::prepare`] back, so its buffers
    /// serve the next one.
    pub(crate) fn recycle_pyramid(&mut self, pyramid: Vector<Mat>) {
        self.spare_pyramid = pyramid;
    }

    /// The camera this tracker serves.
    pub fn camera(&self) -> u8 {
        self.camera
    }

    /// The configuration in use.
    pub fn config(&self) -> &KltConfig {
        &self.config
    }

    /// The camera model in use.
    pub fn intrinsics(&self) -> &CameraIntrinsics {
        &self.intrinsics
    }

    /// What the tracker has done so far.
    pub fn stats(&self) -> KltStats {
        self.stats
    }

    /// Number of live tracks after the last frame.
    pub fn live_tracks(&self) -> usize {
        self.tracks.len()
    }

    fn build_static_mask(&mut self) {
        let (w, h) = (self.work_width as usize, self.work_height as usize);
        let b = self.config.border_px as usize;
        let mut m = vec![0u8; w * h];
        for y in b.min(h)..h.saturating_sub(b) {
            for x in b.min(w)..w.saturating_sub(b) {
                let allowed = self.mask.as_ref().is_none_or(|mk| {
                    let q = self.tracked_to_full(Point2f::new(x as f32, y as f32));
                    mk.allows(q[0] as f32, q[1] as f32)
                });
                m[y * w + x] = if allowed { 255 } else { 0 };
            }
        }
        self.static_mask = m;
    }

    pub(crate) fn inside(&self, p: Point2f) -> bool {
        let b = self.config.border_px as f32;
        p.x >= b
            && p.y >= b
            && p.x <= self.work_width as f32 - 1.0 - b
            && p.y <= self.work_height as f32 - 1.0 - b
            && self.mask.as_ref().is_none_or(|m| {
                let q = self.tracked_to_full(p);
                m.allows(q[0] as f32, q[1] as f32)
            })
    }

    fn ideal_pixel(&self, n: [f64; 2]) -> Point2f {
        let k = &self.intrinsics;
        Point2f::new((k.fx * n[0] + k.cx) as f32, (k.fy * n[1] + k.cy) as f32)
    }

    fn criteria(&self) -> Result<TermCriteria> {
        Ok(TermCriteria::new(
            core::TermCriteria_COUNT | core::TermCriteria_EPS,
            self.config.max_iterations,
            self.config.epsilon_px,
        )?)
    }

    /// Pyramidal LK of `points` from one pyramid to the other, from zero
    /// flow or from `initial`: the new points and their status (0 = lost).
    pub(crate) fn lucas_kanade(
        &self,
        from: &Vector<Mat>,
        to: &Vector<Mat>,
        points: &Vector<Point2f>,
        initial: Option<&Vector<Point2f>>,
    ) -> Result<(Vector<Point2f>, Vector<u8>)> {
        let (mut next, flags) = match initial {
            Some(i) => (i.clone(), video::OPTFLOW_USE_INITIAL_FLOW),
            None => (Vector::<Point2f>::new(), 0),
        };
        let mut status = Vector::<u8>::new();
        let mut err = Vector::<f32>::new();
        video::calc_optical_flow_pyr_lk(
            from,
            to,
            points,
            &mut next,
            &mut status,
            &mut err,
            Size::new(self.config.window_px, self.config.window_px),
            self.config.pyramid_levels,
            self.criteria()?,
            flags,
            self.config.min_eigen_threshold,
        )?;
        Ok((next, status))
    }

    /// Stages 2–5: moves the live tracks from the previous pyramid into
    /// `pyramid`, keeping the survivors.
    fn flow(&mut self, pyramid: &Vector<Mat>) -> Result<()> {
        let predicted = match self.pending_rotation.take() {
            Some(r) => Some(self.rotate_points(&r)?),
            None => None,
        };
        let (next, status) = self.lucas_kanade(
            &self.prev_pyramid,
            pyramid,
            &self.points,
            predicted.as_ref(),
        )?;
        // Backward from where the points landed, starting with zero flow
        // (or the prediction's inverse): seeding it with the original
        // points would bias the check towards passing.
        let back_seed = match &predicted {
            Some(pred) => {
                let mut seed = Vector::<Point2f>::with_capacity(next.len());
                for i in 0..next.len() {
                    let (p0, p1, q) = (self.points.get(i)?, next.get(i)?, pred.get(i)?);
                    seed.push(Point2f::new(p1.x - (q.x - p0.x), p1.y - (q.y - p0.y)));
                }
                Some(seed)
            }
            None => None,
        };
        let (back, back_status) =
            self.lucas_kanade(pyramid, &self.prev_pyramid, &next, back_seed.as_ref())?;
        let rot2 = (self.config.rotation_check_px * self.config.rotation_check_px) as f32;

        let fb2 = self.fb_threshold_squared(&next, &back, &status, &back_status)?;
        let mut kept: Vec<(Track, Point2f, [f64; 2])> = Vec::with_capacity(self.tracks.len());
        for (i, track) in self.tracks.iter().enumerate() {
            let (p0, p1, pb) = (self.points.get(i)?, next.get(i)?, back.get(i)?);
            if status.get(i)? == 0 || !(p1.x.is_finite() && p1.y.is_finite()) {
                self.stats.lost_flow += 1;
                continue;
            }
            let (dx, dy) = (pb.x - p0.x, pb.y - p0.y);
            // Written so that a NaN error fails the check.
            let fb_ok = (dx * dx + dy * dy)
                .partial_cmp(&fb2)
                .is_some_and(|o| o.is_le());
            if back_status.get(i)? == 0 || !fb_ok {
                self.stats.lost_forward_backward += 1;
                continue;
            }
            if let (Some(pred), true) = (&predicted, rot2 > 0.0) {
                let q = pred.get(i)?;
                let (ex, ey) = (p1.x - q.x, p1.y - q.y);
                if ex * ex + ey * ey > rot2 {
                    self.stats.lost_rotation += 1;
                    continue;
                }
            }
            if !self.inside(p1) {
                self.stats.lost_border_mask += 1;
                continue;
            }
            let Some(n) = self
                .intrinsics
                .pixel_to_normalized(self.tracked_to_full(p1))
            else {
                self.stats.lost_undistort += 1;
                continue;
            };
            kept.push((*track, p1, n));
        }

        let inlier = self.epipolar_inliers(&kept)?;
        self.tracks.clear();
        self.points.clear();
        for ((mut track, p1, n), ok) in kept.into_iter().zip(inlier) {
            if !ok {
                self.stats.lost_ransac += 1;
                continue;
            }
            track.age += 1;
            track.normalized = n;
            self.tracks.push(track);
            self.points.push(p1);
        }
        Ok(())
    }

    /// The squared forward–backward threshold of this frame: the fixed
    /// one, raised to [`KltConfig::fb_relative`] times the frame's median
    /// forward–backward error when that is larger. Blur and noise raise
    /// every track's error together, while a failed track's stands out
    /// from the rest of its frame.
    fn fb_threshold_squared(
        &self,
        next: &Vector<Point2f>,
        back: &Vector<Point2f>,
        status: &Vector<u8>,
        back_status: &Vector<u8>,
    ) -> Result<f32> {
        let fixed = self.config.fb_threshold_px as f32;
        if self.config.fb_relative <= 0.0 {
            return Ok(fixed * fixed);
        }
        let mut errors = Vec::with_capacity(next.len());
        for i in 0..next.len() {
            if status.get(i)? == 0 || back_status.get(i)? == 0 {
                continue;
            }
            let (p0, pb) = (self.points.get(i)?, back.get(i)?);
            let e = (pb.x - p0.x).hypot(pb.y - p0.y);
            if e.is_finite() {
                errors.push(e as f64);
            }
        }
        let m = crate::eval::median(&mut errors);
        let t = if m.is_finite() {
            fixed.max((self.config.fb_relative * m) as f32)
        } else {
            fixed
        };
        Ok(t * t)
    }

    /// Where the rotation `r` (camera now from camera before) moves each
    /// live track, at infinite depth, in pixels of the tracked image. A
    /// point the rotation takes behind the camera keeps its position.
    fn rotate_points(&self, r: &Matrix3<f64>) -> Result<Vector<Point2f>> {
        let mut out = Vector::<Point2f>::with_capacity(self.tracks.len());
        for (i, t) in self.tracks.iter().enumerate() {
            let p0 = self.points.get(i)?;
            let ray = r * Vector3::new(t.normalized[0], t.normalized[1], 1.0);
            let q = if ray.z > 1e-6 {
                let px = self
                    .intrinsics
                    .normalized_to_pixel([ray.x / ray.z, ray.y / ray.z]);
                let q = self.full_to_tracked(px);
                if q.x.is_finite() && q.y.is_finite() {
                    q
                } else {
                    p0
                }
            } else {
                p0
            };
            out.push(q);
        }
        Ok(out)
    }

    /// Stage 5: which of the `kept` (track, new pixel, new normalised)
    /// triples are consistent with one two-view geometry.
    fn epipolar_inliers(&mut self, kept: &[(Track, Point2f, [f64; 2])]) -> Result<Vec<bool>> {
        // Eight points is the minimum for a fundamental matrix; with fewer
        // there is nothing to test against.
        if kept.len() < 8 || self.config.geometric_check == GeometricCheck::None {
            return Ok(vec![true; kept.len()]);
        }
        let mut src = Vector::<Point2f>::with_capacity(kept.len());
        let mut dst = Vector::<Point2f>::with_capacity(kept.len());
        for (t, _, n) in kept {
            src.push(self.ideal_pixel(t.normalized));
            dst.push(self.ideal_pixel(*n));
        }
        let mut f_mask = Vector::<u8>::new();
        let f = calib3d::find_fundamental_mat(
            &src,
            &dst,
            calib3d::FM_RANSAC,
            self.config.ransac_threshold_px,
            self.config.ransac_confidence,
            1000,
            &mut f_mask,
        )?;
        if self.config.geometric_check == GeometricCheck::Fundamental {
            return Ok(if !f.empty() && f_mask.len() == kept.len() {
                f_mask.iter().map(|a| a != 0).collect()
            } else {
                vec![true; kept.len()]
            });
        }
        let mut h_mask = Vector::<u8>::new();
        let h = calib3d::find_homography_ext(
            &src,
            &dst,
            calib3d::RANSAC,
            self.config.homography_threshold_px,
            &mut h_mask,
            2000,
            self.config.ransac_confidence,
        )?;
        let f_ok = !f.empty() && f_mask.len() == kept.len();
        let h_ok = !h.empty() && h_mask.len() == kept.len();
        let count = |m: &Vector<u8>| m.iter().filter(|&v| v != 0).count();
        let out = match (f_ok, h_ok) {
            (true, true) => {
                let (nf, nh) = (count(&f_mask), count(&h_mask));
                if nh as f64 >= self.config.degenerate_ratio * nf as f64 {
                    self.stats.degenerate_frames += 1;
                    f_mask
                        .iter()
                        .zip(h_mask.iter())
                        .map(|(a, b)| a != 0 && b != 0)
                        .collect()
                } else {
                    f_mask.iter().map(|a| a != 0).collect()
                }
            }
            (true, false) => f_mask.iter().map(|a| a != 0).collect(),
            // No fundamental matrix but a homography: the points are
            // (nearly) all on one plane or the camera only rotated.
            (false, true) => {
                self.stats.degenerate_frames += 1;
                h_mask.iter().map(|a| a != 0).collect()
            }
            (false, false) => vec![true; kept.len()],
        };
        Ok(out)
    }

    /// Stage 6a: drops tracks that converged onto an older one.
    fn merge_close_tracks(&mut self) -> Result<()> {
        let r = self.config.min_distance_px as f32 * 0.5;
        let r2 = r * r;
        let mut order: Vec<usize> = (0..self.tracks.len()).collect();
        // Oldest first; ids break ties so the result does not depend on
        // the sort's stability.
        order.sort_by_key(|&i| (std::cmp::Reverse(self.tracks[i].age), self.tracks[i].id));
        let mut keep = vec![true; self.tracks.len()];
        let mut kept_points: Vec<Point2f> = Vec::with_capacity(order.len());
        for &i in &order {
            let p = self.points.get(i)?;
            let close = kept_points.iter().any(|q| {
                let (dx, dy) = (p.x - q.x, p.y - q.y);
                dx * dx + dy * dy < r2
            });
            if close {
                keep[i] = false;
                self.stats.merged += 1;
            } else {
                kept_points.push(p);
            }
        }
        if keep.iter().all(|&k| k) {
            return Ok(());
        }
        let mut tracks = Vec::with_capacity(self.tracks.len());
        let mut points = Vector::<Point2f>::with_capacity(self.tracks.len());
        for (i, k) in keep.iter().enumerate() {
            if *k {
                tracks.push(self.tracks[i]);
                points.push(self.points.get(i)?);
            }
        }
        self.tracks = tracks;
        self.points = points;
        Ok(())
    }

    fn cell_of(&self, p: Point2f) -> usize {
        let (w, h) = (self.work_width, self.work_height);
        let cx = ((p.x.max(0.0) as u32 * self.config.grid_cols) / w).min(self.config.grid_cols - 1);
        let cy = ((p.y.max(0.0) as u32 * self.config.grid_rows) / h).min(self.config.grid_rows - 1);
        (cy * self.config.grid_cols + cx) as usize
    }

    fn cell_rect(&self, cell: usize) -> Rect {
        let (w, h) = (self.work_width, self.work_height);
        let (cols, rows) = (self.config.grid_cols, self.config.grid_rows);
        let (cx, cy) = (cell as u32 % cols, cell as u32 / cols);
        let (x0, x1) = (cx * w / cols, (cx + 1) * w / cols);
        let (y0, y1) = (cy * h / rows, (cy + 1) * h / rows);
        Rect::new(x0 as i32, y0 as i32, (x1 - x0) as i32, (y1 - y0) as i32)
    }

    /// Clears a disc of radius `min_distance_px` round `p` in the
    /// detection mask, so no new feature starts next to an existing one.
    fn block_disc(&mut self, p: Point2f) {
        let (w, h) = (self.work_width as i64, self.work_height as i64);
        let r = self.config.min_distance_px;
        let ri = r.ceil() as i64;
        let (cx, cy) = (p.x.round() as i64, p.y.round() as i64);
        for y in (cy - ri).max(0)..=(cy + ri).min(h - 1) {
            let dy = (y - cy) as f64;
            // One run of the row per disc row, not a test per pixel.
            let half = (r * r - dy * dy).max(0.0).sqrt().floor() as i64;
            let (x0, x1) = ((cx - half).max(0), (cx + half).min(w - 1));
            if x0 <= x1 {
                let row = (y * w) as usize;
                self.detect_mask[row + x0 as usize..=row + x1 as usize].fill(0);
            }
        }
    }

    /// Stage 6b: detects new features in under-populated cells.
    fn detect(&mut self, image: &Mat) -> Result<()> {
        let target = self.config.target_features;
        if self.tracks.len() >= target
            || (self.tracks.len() as f64) >= self.config.detect_below_fraction * target as f64
        {
            return Ok(());
        }
        let frame = self.stats.frames;
        let cells = self.cell_retry_at.len();
        let quota = target.div_ceil(cells);
        let mut counts = vec![0usize; cells];
        for i in 0..self.points.len() {
            counts[self.cell_of(self.points.get(i)?)] += 1;
        }
        let mut wanted: Vec<(usize, usize)> = (0..cells)
            .filter(|&c| counts[c] < quota && self.cell_retry_at[c] <= frame)
            .map(|c| (c, quota - counts[c]))
            .collect();
        if self.config.detection == Detection::Ranked {
            return self.detect_ranked(image, &counts, quota);
        }
        if wanted.is_empty() {
            return Ok(());
        }
        // Emptiest cells first, so that when the global target is reached
        // part-way the features went where they were missing most.
        wanted.sort_by_key(|&(c, n)| (std::cmp::Reverse(n), c));

        self.detect_mask.clone_from(&self.static_mask);
        // Only tracks that can reach into a cell searched now matter.
        let reach = self.config.min_distance_px as f32 + 1.0;
        let rects: Vec<Rect> = wanted.iter().map(|&(c, _)| self.cell_rect(c)).collect();
        for i in 0..self.points.len() {
            let p = self.points.get(i)?;
            let near = rects.iter().any(|r| {
                p.x >= r.x as f32 - reach
                    && p.y >= r.y as f32 - reach
                    && p.x <= (r.x + r.width) as f32 + reach
                    && p.y <= (r.y + r.height) as f32 + reach
            });
            if near {
                self.block_disc(p);
            }
        }
        let (w, h) = (self.work_width as i32, self.work_height as i32);
        let mut corners = Vector::<Point2f>::new();
        for (cell, n) in wanted {
            let room = target.saturating_sub(self.tracks.len());
            if room == 0 {
                break;
            }
            let rect = self.cell_rect(cell);
            {
                let mask = Mat::new_rows_cols_with_data(h, w, &self.detect_mask)?;
                let mask_roi = mask.roi(rect)?;
                let image_roi = image.roi(rect)?;
                corners.clear();
                imgproc::good_features_to_track(
                    &image_roi,
                    &mut corners,
                    n.min(room) as i32,
                    self.config.quality_level,
                    self.config.min_distance_px,
                    &mask_roi,
                    self.config.block_size,
                    false,
                    0.04,
                )?;
            }
            if corners.is_empty() {
                self.cell_retry_at[cell] = frame + self.config.empty_cell_backoff_frames as u64;
                continue;
            }
            for c in corners.iter() {
                let p = Point2f::new(c.x + rect.x as f32, c.y + rect.y as f32);
                let Some(n) = self.intrinsics.pixel_to_normalized(self.tracked_to_full(p)) else {
                    continue;
                };
                self.tracks.push(Track {
                    id: self.next_id,
                    age: 0,
                    normalized: n,
                });
                self.next_id += 1;
                self.points.push(p);
                self.stats.detected += 1;
                // Later cells must keep their distance from these too.
                self.block_disc(p);
            }
        }
        Ok(())
    }

    /// Stage 6b with [`Detection::Ranked`]: one `goodFeaturesToTrack` over
    /// the whole image, then the cells' shares, then the rest.
    fn detect_ranked(&mut self, image: &Mat, counts: &[usize], quota: usize) -> Result<()> {
        let target = self.config.target_features;
        let room = target.saturating_sub(self.tracks.len());
        self.detect_mask.clone_from(&self.static_mask);
        for i in 0..self.points.len() {
            let p = self.points.get(i)?;
            self.block_disc(p);
        }
        let (w, h) = (self.work_width as i32, self.work_height as i32);
        let mut corners = Vector::<Point2f>::new();
        // The quality level is relative to the strongest corner OpenCV
        // sees, and it sees only the unmasked image: on a first frame the
        // strongest corners of all set the bar, later the strongest left
        // untracked. So when too few pass, the bar is lowered once, for
        // this pass only.
        for quality in [self.config.quality_level, 0.1 * self.config.quality_level] {
            let mask = Mat::new_rows_cols_with_data(h, w, &self.detect_mask)?;
            // More candidates than room, so each cell's share can be
            // picked from them before the strongest elsewhere.
            imgproc::good_features_to_track(
                image,
                &mut corners,
                (room * 3) as i32,
                quality,
                self.config.min_distance_px,
                &mask,
                self.config.block_size,
                false,
                0.04,
            )?;
            if (self.tracks.len() + corners.len()) * 4 >= target * 3 {
                break;
            }
        }
        // `goodFeaturesToTrack` returns the strongest first.
        let mut taken = vec![false; corners.len()];
        let mut counts = counts.to_vec();
        let mut chosen = Vec::with_capacity(room);
        for (i, c) in corners.iter().enumerate() {
            if chosen.len() == room {
                break;
            }
            let cell = self.cell_of(c);
            if counts[cell] < quota {
                counts[cell] += 1;
                taken[i] = true;
                chosen.push(c);
            }
        }
        for (i, c) in corners.iter().enumerate() {
            if chosen.len() == room {
                break;
            }
            if !taken[i] {
                chosen.push(c);
            }
        }
        for p in chosen {
            let Some(n) = self.intrinsics.pixel_to_normalized(self.tracked_to_full(p)) else {
                continue;
            };
            self.tracks.push(Track {
                id: self.next_id,
                age: 0,
                normalized: n,
            });
            self.next_id += 1;
            self.points.push(p);
            self.stats.detected += 1;
        }
        Ok(())
    }

    /// The factor this image's brightness is scaled by before tracking
    /// (see [`KltConfig::compensate_gain`]).
    fn gain(&mut self, image: &impl core::ToInputArray) -> Result<f64> {
        if !self.config.compensate_gain {
            return Ok(1.0);
        }
        let mean = core::mean(image, &core::no_array())?[0];
        let reference = match (self.brightness_target, self.reference_mean) {
            (Some(t), _) => t,
            (None, Some(r)) if !self.tracks.is_empty() => r + self.config.gain_follow * (mean - r),
            // Nothing to track against: start from this image as it is.
            _ => mean,
        };
        self.reference_mean = Some(reference);
        // A black frame (lens cap, a dropped exposure) is tracked as it is:
        // no gain can make it match.
        if mean < 1.0 {
            self.reference_mean = Some(mean);
            return Ok(1.0);
        }
        let gain = reference / mean;
        // Under half a grey level at full scale: not worth a pass over the
        // image; the reference restarts from this image as it is.
        if (gain - 1.0).abs() < 1.0 / 512.0 {
            self.reference_mean = Some(mean);
            return Ok(1.0);
        }
        Ok(gain)
    }

    /// Reduction, equalisation or gain, and the pyramid of one checked
    /// image; level 0 is the image as tracked.
    pub(crate) fn prepare(&mut self, image: GrayImage<'_>) -> Result<Vector<Mat>> {
        let mat =
            Mat::new_rows_cols_with_data(image.height as i32, image.width as i32, image.data)?;
        let mut pyramid = std::mem::replace(&mut self.spare_pyramid, Vector::new());
        if image.width != self.work_width {
            let mut reduced = std::mem::take(&mut self.reduced);
            let built = imgproc::resize(
                &mat,
                &mut reduced,
                Size::new(self.work_width as i32, self.work_height as i32),
                0.0,
                0.0,
                imgproc::INTER_AREA,
            )
            .map_err(TrackError::from)
            .and_then(|_| self.equalize_and_build(&reduced, &mut pyramid));
            self.reduced = reduced;
            built?;
        } else {
            self.equalize_and_build(&mat, &mut pyramid)?;
        }
        Ok(pyramid)
    }

    fn equalize_and_build(
        &mut self,
        work: &(impl core::ToInputArray + MatTraitConst),
        pyramid: &mut Vector<Mat>,
    ) -> Result<()> {
        if let Some(clahe) = self.clahe.as_mut() {
            let mut equalized = std::mem::take(&mut self.equalized);
            let built = clahe
                .apply(work, &mut equalized)
                .map_err(TrackError::from)
                .and_then(|_| self.build_pyramid(&equalized, pyramid));
            self.equalized = equalized;
            return built;
        }
        let gain = self.gain(work)?;
        if gain != 1.0 {
            let mut scaled = std::mem::take(&mut self.scaled);
            let built = work
                .convert_to(&mut scaled, core::CV_8U, gain, 0.0)
                .map_err(TrackError::from)
                .and_then(|_| self.build_pyramid(&scaled, pyramid));
            self.scaled = scaled;
            built
        } else {
            self.build_pyramid(work, pyramid)
        }
    }

    fn build_pyramid(
        &self,
        image: &impl core::ToInputArray,
        pyramid: &mut Vector<Mat>,
    ) -> Result<()> {
        // `try_reuse_input_image = false`: level 0 must be a copy, because
        // the pyramid outlives this call (it is the next frame's previous
        // pyramid) and the pixels are only borrowed.
        video::build_optical_flow_pyramid(
            image,
            pyramid,
            Size::new(self.config.window_px, self.config.window_px),
            self.config.pyramid_levels,
            true,
            core::BORDER_REFLECT_101,
            core::BORDER_CONSTANT,
            false,
        )?;
        Ok(())
    }

    pub(crate) fn check_image<'a>(&self, input: &ImageInput<'a>) -> Result<GrayImage<'a>> {
        if input.camera != self.camera {
            return Err(TrackError::WrongCamera {
                expected: self.camera,
                got: input.camera,
            });
        }
        let image = input.image.ok_or(TrackError::NoImage)?;
        let k = &self.intrinsics;
        // A source that can decode straight at the reduced size (JPEG's
        // DCT scaling) may hand that over instead.
        let reduced =
            self.factor > 1 && image.width == self.work_width && image.height == self.work_height;
        if (image.width != k.width || image.height != k.height) && !reduced {
            return Err(TrackError::ImageSize {
                width: k.width,
                height: k.height,
                got_width: image.width,
                got_height: image.height,
            });
        }
        let expected = image.width as usize * image.height as usize;
        if image.data.len() != expected {
            return Err(TrackError::ImageData {
                expected,
                got: image.data.len(),
            });
        }
        Ok(image)
    }
}

impl Tracker for KltTracker {
    fn track(&mut self, input: &ImageInput<'_>) -> Result<FeatureFrame> {
        let image = self.check_image(input)?;
        let pyramid = self.prepare(image)?;
        if !self.tracks.is_empty() && !self.prev_pyramid.is_empty() {
            self.flow(&pyramid)?;
        } else {
            self.pending_rotation = None;
        }
        self.merge_close_tracks()?;
        // Level 0 of the pyramid is the image as tracked (reduced,
        // equalised or gain-compensated): corners are found where LK will
        // look for them.
        let level0 = pyramid.get(0)?;
        self.detect(&level0)?;
        self.spare_pyramid = std::mem::replace(&mut self.prev_pyramid, pyramid);
        self.stats.frames += 1;

        let mut features = Vec::with_capacity(self.tracks.len());
        for (i, t) in self.tracks.iter().enumerate() {
            let p = self.points.get(i)?;
            features.push(Feature {
                track_id: t.id,
                pixel: self.tracked_to_full(p),
                normalized: t.normalized,
            });
        }
        Ok(FeatureFrame {
            stamp_ns: input.stamp_ns,
            camera: self.camera,
            features,
        })
    }

    fn reset(&mut self) {
        // `next_id` is kept: ids are never reused.
        self.tracks.clear();
        self.points.clear();
        // Its buffers serve the next pyramid.
        self.spare_pyramid = std::mem::replace(&mut self.prev_pyramid, Vector::new());
        self.reference_mean = None;
        self.pending_rotation = None;
        self.cell_retry_at.iter_mut().for_each(|c| *c = 0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::GrayImage;

    fn camera() -> CameraIntrinsics {
        CameraIntrinsics {
            width: 64,
            height: 48,
            ..CameraIntrinsics::euroc_cam0()
        }
    }

    #[test]
    fn the_defaults_are_valid_and_bad_values_are_refused() {
        assert!(KltConfig::default().validate().is_ok());
        assert!(KltConfig::default().target_features >= 150);
        let bad = [
            KltConfig {
                target_features: 0,
                ..KltConfig::default()
            },
            KltConfig {
                window_px: 20,
                ..KltConfig::default()
            },
            KltConfig {
                fb_threshold_px: f64::NAN,
                ..KltConfig::default()
            },
            KltConfig {
                ransac_confidence: 1.0,
                ..KltConfig::default()
            },
            KltConfig {
                grid_rows: 0,
                ..KltConfig::default()
            },
            KltConfig {
                max_width_px: 10,
                ..KltConfig::default()
            },
            KltConfig {
                detect_below_fraction: 0.0,
                ..KltConfig::default()
            },
            KltConfig {
                clahe_clip_limit: -1.0,
                ..KltConfig::default()
            },
            KltConfig {
                rotation_check_px: f64::INFINITY,
                ..KltConfig::default()
            },
        ];
        for c in bad {
            assert!(
                matches!(
                    KltTracker::new(0, camera(), c.clone()),
                    Err(TrackError::Config(_))
                ),
                "{c:?}"
            );
        }
    }

    #[test]
    fn inputs_that_do_not_fit_are_errors_not_panics() {
        let mut t = KltTracker::new(1, camera(), KltConfig::default()).expect("tracker");
        let pixels = vec![0u8; 64 * 48];
        let image = GrayImage {
            width: 64,
            height: 48,
            data: &pixels,
        };
        let input = |camera, image| ImageInput {
            stamp_ns: 0,
            camera,
            image,
        };
        assert!(matches!(
            t.track(&input(0, Some(image))),
            Err(TrackError::WrongCamera {
                expected: 1,
                got: 0
            })
        ));
        assert!(matches!(t.track(&input(1, None)), Err(TrackError::NoImage)));
        let wide = GrayImage { width: 32, ..image };
        assert!(matches!(
            t.track(&input(1, Some(wide))),
            Err(TrackError::ImageSize { .. })
        ));
        let short = GrayImage {
            data: &pixels[..100],
            ..image
        };
        assert!(matches!(
            t.track(&input(1, Some(short))),
            Err(TrackError::ImageData { .. })
        ));
        // A blank image: nothing to track, and no failure either.
        let frame = t.track(&input(1, Some(image))).expect("blank image");
        assert!(frame.features.is_empty());
        assert!(Mask::new(10, 10, vec![0; 99]).is_none());
        assert!(t
            .with_mask(Mask::new(10, 10, vec![0; 100]).expect("mask"))
            .is_err());
    }

    #[test]
    fn wide_images_are_reduced_by_powers_of_two() {
        let c = KltConfig::default();
        assert_eq!(c.reduction_for(752), 1);
        assert_eq!(c.reduction_for(1280), 2);
        assert_eq!(c.reduction_for(2560), 4);
        let full = KltConfig {
            max_width_px: 0,
            ..KltConfig::default()
        };
        assert_eq!(full.reduction_for(4000), 1);
    }

    #[test]
    fn a_gyro_rotation_moves_the_search_to_where_the_features_went() {
        // A chequerboard shifted by 12 px between two frames, and a gyro
        // turn that predicts the shift: with the prediction LK starts at
        // the answer and every track survives; the prediction's map from
        // a rotation to pixels is what is checked.
        let (w, h) = (200usize, 160usize);
        let board = |shift: usize| -> Vec<u8> {
            (0..w * h)
                .map(|i| {
                    let (x, y) = (i % w + 200 - shift, i / w);
                    if (x / 10 + y / 10) % 2 == 0 {
                        40
                    } else {
                        220
                    }
                })
                .collect()
        };
        let k = CameraIntrinsics {
            width: w as u32,
            height: h as u32,
            fx: 300.0,
            fy: 300.0,
            cx: 100.0,
            cy: 80.0,
            distortion: isfm_proto::Distortion::RadTan {
                k1: 0.0,
                k2: 0.0,
                p1: 0.0,
                p2: 0.0,
            },
        };
        let mut t = KltTracker::new(0, k, KltConfig::default())
            .expect("tracker")
            .with_body_from_camera(UnitQuaternion::identity());
        let (a, b) = (board(0), board(12));
        fn input(data: &[u8], w: usize, h: usize) -> Option<GrayImage<'_>> {
            Some(GrayImage {
                width: w as u32,
                height: h as u32,
                data,
            })
        }
        let first = t
            .track(&ImageInput {
                stamp_ns: 0,
                camera: 0,
                image: input(&a, w, h),
            })
            .expect("tracks");
        assert!(!first.features.is_empty());
        // Features move +12 px in u: the camera turned about -y by
        // atan(12 / 300) (camera now from before rotates +x rays to -x).
        let angle = (12.0f64 / 300.0).atan();
        let before_from_now = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, -angle, 0.0));
        t.predict_body_rotation(before_from_now);
        let r = t.pending_rotation.expect("a prediction is pending");
        let predicted = t.rotate_points(&r).expect("rotates");
        for (i, f) in first.features.iter().enumerate() {
            let q = predicted.get(i).expect("point");
            // The turn about y in closed form, at infinite depth.
            let [x, y] = f.normalized;
            let z = -x * angle.sin() + angle.cos();
            let (u, v) = (
                300.0 * (x * angle.cos() + angle.sin()) / z + 100.0,
                300.0 * y / z + 80.0,
            );
            assert!(
                (q.x as f64 - u).abs() < 1e-3 && (q.y as f64 - v).abs() < 1e-3,
                "{:?} predicted at {q:?}, not ({u}, {v})",
                f.pixel
            );
        }
        let second = t
            .track(&ImageInput {
                stamp_ns: 1,
                camera: 0,
                image: input(&b, w, h),
            })
            .expect("tracks");
        let moved: Vec<_> = second
            .features
            .iter()
            .filter_map(|f| {
                first
                    .features
                    .iter()
                    .find(|g| g.track_id == f.track_id)
                    .map(|g| f.pixel[0] - g.pixel[0])
            })
            .collect();
        assert!(
            moved.len() * 2 >= first.features.len(),
            "{} of {}",
            moved.len(),
            first.features.len()
        );
        assert!(moved.iter().all(|d| (d - 12.0).abs() < 0.5), "{moved:?}");
    }

    #[test]
    fn ids_are_never_reused_after_a_reset() {
        let (w, h) = (160usize, 120usize);
        // A chequerboard gives corners everywhere.
        let pixels: Vec<u8> = (0..w * h)
            .map(|i| {
                if ((i % w) / 10 + (i / w) / 10) % 2 == 0 {
                    40
                } else {
                    220
                }
            })
            .collect();
        let k = CameraIntrinsics {
            width: w as u32,
            height: h as u32,
            ..CameraIntrinsics::euroc_cam0()
        };
        let mut t = KltTracker::new(0, k, KltConfig::default()).expect("tracker");
        let input = ImageInput {
            stamp_ns: 0,
            camera: 0,
            image: Some(GrayImage {
                width: w as u32,
                height: h as u32,
                data: &pixels,
            }),
        };
        let a = t.track(&input).expect("tracks");
        assert!(!a.features.is_empty());
        t.reset();
        let b = t.track(&input).expect("tracks");
        let max_a = a.features.iter().map(|f| f.track_id).max().expect("some");
        assert!(b.features.iter().all(|f| f.track_id > max_a));
    }
}
