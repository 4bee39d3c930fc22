//! The plain OpenCV pipeline the [`crate::KltTracker`] is measured against:
//! `goodFeaturesToTrack` over the whole image, topped up every frame away
//! from the live points, and `calcOpticalFlowPyrLK` (21×21 window, 3
//! levels) with a forward–backward check. No equalisation, no grid, no
//! geometric check, no prediction: what a new user would write first, and
//! so the floor the tuned tracker must never fall below.

use crate::{ImageInput, Result, TrackError, Tracker};
use isfm_proto::{CameraIntrinsics, Feature, FeatureFrame};
use opencv::core::{self, Mat, Point, Point2f, Scalar, Size, TermCriteria, Vector};
use opencv::prelude::*;
use opencv::{imgproc, video};

/// Parameters of the [`ReferenceTracker`]; the defaults are the pipeline
/// named in the module docs.
#[derive(Clone, Debug, PartialEq)]
pub struct ReferenceConfig {
    /// Points kept alive per frame. Default 200.
    pub max_corners: usize,
    /// `goodFeaturesToTrack` quality level. Default 0.01.
    pub quality_level: f64,
    /// Minimum distance between points, pixels. Default 20.
    pub min_distance_px: f64,
    /// LK window side, pixels. Default 21.
    pub window_px: i32,
    /// Pyramid levels above the full image. Default 3.
    pub pyramid_levels: i32,
    /// Forward–backward error above which a point is dropped, pixels.
    /// Default 1.
    pub fb_threshold_px: f64,
}

impl Default for ReferenceConfig {
    fn default() -> Self {
        ReferenceConfig {
            max_corners: 200,
            quality_level: 0.01,
            min_distance_px: 20.0,
            window_px: 21,
            pyramid_levels: 3,
            fb_threshold_px: 1.0,
        }
    }
}

/// The reference pipeline as a [`Tracker`] of one camera.
pub struct ReferenceTracker {
    camera: u8,
    intrinsics: CameraIntrinsics,
    config: ReferenceConfig,
    prev: Mat,
    ids: Vec<u64>,
    points: Vector<Point2f>,
    next_id: u64,
}

impl ReferenceTracker {
    /// A reference tracker for camera `camera`.
    pub fn new(camera: u8, intrinsics: CameraIntrinsics, config: ReferenceConfig) -> Self {
        ReferenceTracker {
            camera,
            intrinsics,
            config,
            prev: Mat::default(),
            ids: Vec::new(),
            points: Vector::new(),
            next_id: 0,
        }
    }

    fn lk(
        &self,
        from: &Mat,
        to: &Mat,
        pts: &Vector<Point2f>,
    ) -> Result<(Vector<Point2f>, Vector<u8>)> {
        let (mut next, mut status, mut err) = (Vector::new(), Vector::new(), Vector::<f32>::new());
        video::calc_optical_flow_pyr_lk(
            from,
            to,
            pts,
            &mut next,
            &mut status,
            &mut err,
            Size::new(self.config.window_px, self.config.window_px),
            self.config.pyramid_levels,
            TermCriteria::new(core::TermCriteria_COUNT | core::TermCriteria_EPS, 30, 0.01)?,
            0,
            1e-4,
        )?;
        Ok((next, status))
    }
}

impl Tracker for ReferenceTracker {
    fn track(&mut self, input: &ImageInput<'_>) -> Result<FeatureFrame> {
        if input.camera != self.camera {
            return Err(TrackError::WrongCamera {
                expected: self.camera,
                got: input.camera,
            });
        }
        let image = input.image.ok_or(TrackError::NoImage)?;
        let n = image.width as usize * image.height as usize;
        if image.data.len() != n {
            return Err(TrackError::ImageData {
                expected: n,
                got: image.data.len(),
            });
        }
        let mat =
            Mat::new_rows_cols_with_data(image.height as i32, image.width as i32, image.data)?
                .try_clone()?;
        if !self.points.is_empty() && !self.prev.empty() {
            let (next, status) = self.lk(&self.prev, &mat, &self.points)?;
            let (back, back_status) = self.lk(&mat, &self.prev, &next)?;
            let fb2 = (self.config.fb_threshold_px * self.config.fb_threshold_px) as f32;
            let (w, h) = (image.width as f32, image.height as f32);
            let mut ids = Vec::with_capacity(self.ids.len());
            let mut points = Vector::<Point2f>::with_capacity(self.ids.len());
            for (i, &id) in self.ids.iter().enumerate() {
                let (p0, p1, pb) = (self.points.get(i)?, next.get(i)?, back.get(i)?);
                let (dx, dy) = (pb.x - p0.x, pb.y - p0.y);
                let ok = status.get(i)? != 0
                    && back_status.get(i)? != 0
                    && (dx * dx + dy * dy) <= fb2
                    && p1.x >= 0.0
                    && p1.y >= 0.0
                    && p1.x < w
                    && p1.y < h;
                if ok {
                    ids.push(id);
                    points.push(p1);
                }
            }
            self.ids = ids;
            self.points = points;
        }
        let room = self.config.max_corners.saturating_sub(self.ids.len());
        if room > 0 {
            let mut mask = Mat::new_rows_cols_with_default(
                mat.rows(),
                mat.cols(),
                core::CV_8UC1,
                Scalar::all(255.0),
            )?;
            for p in self.points.iter() {
                imgproc::circle(
                    &mut mask,
                    Point::new(p.x.round() as i32, p.y.round() as i32),
                    self.config.min_distance_px.round() as i32,
                    Scalar::all(0.0),
                    -1,
                    imgproc::LINE_8,
                    0,
                )?;
            }
            let mut corners = Vector::<Point2f>::new();
            imgproc::good_features_to_track(
                &mat,
                &mut corners,
                room as i32,
                self.config.quality_level,
                self.config.min_distance_px,
                &mask,
                3,
                false,
                0.04,
            )?;
            for c in corners.iter() {
                self.ids.push(self.next_id);
                self.next_id += 1;
                self.points.push(c);
            }
        }
        self.prev = mat;
        let mut features = Vec::with_capacity(self.ids.len());
        for (i, &id) in self.ids.iter().enumerate() {
            let p = self.points.get(i)?;
            let pixel = [p.x as f64, p.y as f64];
            if let Some(normalized) = self.intrinsics.pixel_to_normalized(pixel) {
                features.push(Feature {
                    track_id: id,
                    pixel,
                    normalized,
                });
            }
        }
        Ok(FeatureFrame {
            stamp_ns: input.stamp_ns,
            camera: self.camera,
            features,
        })
    }

    fn reset(&mut self) {
        self.ids.clear();
        self.points.clear();
        self.prev = Mat::default();
    }
}
