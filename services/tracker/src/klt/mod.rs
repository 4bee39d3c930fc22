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

mod config;
mod corners;
mod detect;

pub use config::{Detection, Equalize, GeometricCheck, KltConfig};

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
    /// Tracks that passed the forward–backward check with a rotation
    /// prediction.
    pub predicted: u64,
    /// Of those, the ones that ended farther from the prediction than
    /// from where they started, by more than [`PREDICTION_SLACK_PX`]: the
    /// prediction did worse than none ([`KltStats::prediction_hurts`]).
    pub predicted_worse: u64,
}

/// How much farther from its prediction than from its start a track must
/// end for the prediction to count as worse than none, pixels of the
/// tracked image: below this, a still camera's tracks would count any
/// sub-pixel prediction noise.
pub const PREDICTION_SLACK_PX: f32 = 0.5;

impl KltStats {
    /// The share of predicted tracks the prediction put farther off than
    /// no prediction, when there are enough to say (100) and it is most
    /// of them: the gyro's axes, the camera–IMU rotation, the time stamps
    /// or the gyro's bias (which the tracker does not estimate) are off.
    pub fn prediction_hurts(&self) -> Option<f64> {
        let share = self.predicted_worse as f64 / self.predicted.max(1) as f64;
        (self.predicted >= 100 && share > 0.5).then_some(share)
    }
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
    /// The corner response of the image being detected in, and its
    /// buffers.
    min_eigen: corners::MinEigen,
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
            min_eigen: corners::MinEigen::default(),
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
        self.lucas_kanade_levels(from, to, points, initial, self.config.pyramid_levels)
    }

    /// [`KltTracker::lucas_kanade`] on the pyramids' `levels` lowest levels
    /// above the tracked image (OpenCV uses no more than the pyramids have).
    fn lucas_kanade_levels(
        &self,
        from: &Vector<Mat>,
        to: &Vector<Mat>,
        points: &Vector<Point2f>,
        initial: Option<&Vector<Point2f>>,
        levels: i32,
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
            levels,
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
        let (back, back_status) = self.backward(pyramid, &next, back_seed.as_ref())?;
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
            if let Some(pred) = &predicted {
                let q = pred.get(i)?;
                let (ex, ey) = (p1.x - q.x, p1.y - q.y);
                let (mx, my) = (p1.x - p0.x, p1.y - p0.y);
                self.stats.predicted += 1;
                if (ex * ex + ey * ey).sqrt() > (mx * mx + my * my).sqrt() + PREDICTION_SLACK_PX {
                    self.stats.predicted_worse += 1;
                }
                if rot2 > 0.0 && ex * ex + ey * ey > rot2 {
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

    /// The backward pass of the forward–backward check, from `next` (or
    /// `seed`) in `pyramid` to the previous pyramid: the tracks whose way
    /// back is within [`KltConfig::fb_fine_only_px`] on the tracked image
    /// alone, the others on the whole pyramid. Both searches start at the
    /// same point; the split is by the way a good track has to go back,
    /// never by where the search ends.
    fn backward(
        &self,
        pyramid: &Vector<Mat>,
        next: &Vector<Point2f>,
        seed: Option<&Vector<Point2f>>,
    ) -> Result<(Vector<Point2f>, Vector<u8>)> {
        let reach = self.config.fb_fine_only_px as f32;
        let start = seed.unwrap_or(next);
        let mut fine = Vec::with_capacity(next.len());
        if reach > 0.0 && self.config.pyramid_levels > 0 {
            for i in 0..next.len() {
                let (p0, s) = (self.points.get(i)?, start.get(i)?);
                let (dx, dy) = (s.x - p0.x, s.y - p0.y);
                // A NaN is no short way: it goes the whole way, and fails.
                fine.push(dx * dx + dy * dy <= reach * reach);
            }
        }
        if !fine.iter().any(|&f| f) {
            return self.lucas_kanade(pyramid, &self.prev_pyramid, next, seed);
        }
        let mut groups: [(Vec<usize>, Vector<Point2f>, Vector<Point2f>); 2] = Default::default();
        for (i, &f) in fine.iter().enumerate() {
            let g = &mut groups[usize::from(!f)];
            g.0.push(i);
            g.1.push(next.get(i)?);
            g.2.push(start.get(i)?);
        }
        let mut back = next.clone();
        let mut status = Vector::<u8>::from_elem(0, next.len());
        for (g, levels) in groups.iter().zip([0, self.config.pyramid_levels]) {
            if g.0.is_empty() {
                continue;
            }
            let (b, st) =
                self.lucas_kanade_levels(pyramid, &self.prev_pyramid, &g.1, Some(&g.2), levels)?;
            for (k, &i) in g.0.iter().enumerate() {
                back.set(i, b.get(k)?)?;
                status.set(i, st.get(k)?)?;
            }
        }
        Ok((back, status))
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
mod tests;
