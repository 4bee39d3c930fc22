//! The tracker's tuning: what each option trades, its unit and default.

use crate::{Result, TrackError};

/// Tuning of the [`crate::KltTracker`]. The defaults suit both EuRoC's 752×480
/// images at 20 Hz and a handheld 1280×720 camera at 17–25 Hz (the choice
/// is measured in `docs/experiments.md`, issue 23); each field says what
/// it trades.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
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
    /// Default 10 (OpenVINS's): on weakly textured images the corners that
    /// last are few and clustered on what texture there is, and a wider
    /// spacing pushes the rest of the target onto blank wall and blur,
    /// where new tracks die in their first frame (`docs/experiments.md`,
    /// issue 23). The grid's per-cell shares still spread the features.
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
    /// The backward pass of the forward–backward check searches the tracked
    /// image alone, without the pyramid above it, for a track whose way
    /// back (from where it landed, less the rotation's prediction) is at
    /// most this long, pixels of the tracked image; 0 = always the whole
    /// pyramid. Default 1: the coarse levels are two thirds of that
    /// search's cost, and a way back this short needs none of their
    /// reach; but they also weigh the window's wider surroundings, so a
    /// longer limit lets through tracks dragged by a neighbour that moves
    /// on its own (`tests/synthetic_motion.rs`, `docs/experiments.md`).
    pub fb_fine_only_px: f64,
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
    /// With a rotation prediction ([`crate::KltTracker::predict_body_rotation`]):
    /// drop a track that ends farther than this from where the rotation
    /// put it, pixels of the tracked image; 0 = no such check.
    /// Translation moves near points off the prediction, so this is a
    /// gross-error check only. Default 0.
    pub rotation_check_px: f64,
}

/// How new corners are chosen (both keep [`KltConfig::min_distance_px`]
/// from every live track and from each other).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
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
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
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
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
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
            min_distance_px: 10.0,
            quality_level: 0.01,
            block_size: 3,
            window_px: 21,
            pyramid_levels: 2,
            max_iterations: 10,
            epsilon_px: 0.01,
            min_eigen_threshold: 1e-4,
            fb_threshold_px: 1.5,
            fb_relative: 0.0,
            fb_fine_only_px: 1.0,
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
    /// The tuning a configuration file's `[tracker]` section gives: the
    /// defaults where it is silent, checked ([`KltConfig::validate`]).
    pub fn from_config(file: &isfm_dataset::ConfigFile) -> Result<KltConfig> {
        let config: KltConfig = file.section("tracker")?;
        config.validate()?;
        Ok(config)
    }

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
        if !(self.fb_fine_only_px.is_finite() && self.fb_fine_only_px >= 0.0) {
            return bad("fb_fine_only_px must be non-negative");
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
