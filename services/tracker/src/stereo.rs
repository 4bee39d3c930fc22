//! Stereo: camera 0 tracked over time by a [`KltTracker`], and each of its
//! features matched into camera 1 of the same instant by LK across the
//! pair, under the same track id, so the estimator gets two observations
//! of one point.
//!
//! A match must pass, in this order:
//!
//! 1. LK from camera 0 into camera 1, started where the calibration's
//!    rotation puts the feature at infinite depth, shifted by the
//!    disparity the same track had in the last frame (so a tracked point
//!    starts at its own depth);
//! 2. the forward–backward check back into camera 0
//!    ([`KltConfig::fb_threshold_px`]);
//! 3. the epipolar check of the calibration prior: the distance of the
//!    camera-1 point from the epipolar line of the camera-0 one, in ideal
//!    pixels of camera 1, at most [`StereoKltTracker::with_epipolar_threshold`]
//!    (default [`DEFAULT_EPIPOLAR_PX`]), and a positive depth in both
//!    cameras.
//!
//! The estimator takes the matches as one point seen by two cameras with
//! `[filter.window] stereo = true` (the window update, and the depth of
//! new points of the state).

use crate::eval::median;
use crate::{ImageInput, KltConfig, KltTracker, Result, TrackError, Tracker};
use isfm_dataset::yaml::CameraSensor;
use isfm_proto::{Feature, FeatureFrame};
use nalgebra::{Matrix3, Vector3};
use opencv::core::{Mat, Point2f, Vector};
use std::collections::HashMap;

/// Default largest distance of a camera-1 match from its epipolar line,
/// ideal pixels of camera 1. Calibrated stereo rigs keep true matches well
/// inside a pixel of the line; a wrong match along a repeated texture
/// rarely lands that close.
pub const DEFAULT_EPIPOLAR_PX: f64 = 1.0;

/// Counters of the cross-camera matching.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct StereoStats {
    /// Camera-0 features offered for matching.
    pub offered: u64,
    /// Matched into camera 1.
    pub matched: u64,
    /// LK found no match, or it left camera 1's image.
    pub lost_flow: u64,
    /// Failed the forward–backward check.
    pub lost_forward_backward: u64,
    /// Too far from the epipolar line, or behind a camera.
    pub lost_epipolar: u64,
}

/// Two cameras of one rig: camera 0 tracked over time, camera 1 matched to
/// it at every instant (see the module docs).
pub struct StereoKltTracker {
    left: KltTracker,
    /// Serves camera 1's image checks, reduction, equalisation and pyramid;
    /// it never tracks over time.
    right: KltTracker,
    /// Camera 1 from camera 0.
    rotation: Matrix3<f64>,
    translation: Vector3<f64>,
    essential: Matrix3<f64>,
    epipolar_px: f64,
    /// Per track, camera 1's pixel minus the infinite-depth prediction,
    /// pixels of the tracked image, from the last frame it was matched.
    disparity: HashMap<u64, Point2f>,
    stats: StereoStats,
}

fn skew(t: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0)
}

/// Camera 1 from camera 0 of a rig whose cameras' mountings (`T_BS`) are
/// given: rotation and translation.
fn cam1_from_cam0(cam0: &CameraSensor, cam1: &CameraSensor) -> (Matrix3<f64>, Vector3<f64>) {
    let c1_from_c0 = cam1.body_from_camera.inverse() * cam0.body_from_camera;
    (
        c1_from_c0.rotation.to_rotation_matrix().into_inner(),
        c1_from_c0.translation.vector,
    )
}

/// Distance of normalised point `n1` of camera 1 from the epipolar line of
/// normalised point `n0` of camera 0, in ideal pixels of camera 1 (focal
/// length `f1`); NaN for a degenerate line.
fn epipolar_distance(essential: &Matrix3<f64>, n0: [f64; 2], n1: [f64; 2], f1: f64) -> f64 {
    let l = essential * Vector3::new(n0[0], n0[1], 1.0);
    let norm = l.x.hypot(l.y);
    (Vector3::new(n1[0], n1[1], 1.0).dot(&l)).abs() / norm * f1
}

/// Whether the rays `n0` (camera 0) and `n1` (camera 1) meet in front of
/// both cameras (midpoint triangulation).
fn in_front(r: &Matrix3<f64>, t: &Vector3<f64>, n0: [f64; 2], n1: [f64; 2]) -> bool {
    // X1 = d0 R b0 + t = d1 b1: solve for d0, d1 in least squares.
    let a = r * Vector3::new(n0[0], n0[1], 1.0);
    let b = Vector3::new(n1[0], n1[1], 1.0);
    let (aa, ab, bb) = (a.dot(&a), a.dot(&b), b.dot(&b));
    let (at, bt) = (a.dot(t), b.dot(t));
    let det = aa * bb - ab * ab;
    if det.abs() < 1e-12 {
        // Parallel rays: a point at infinity, in front if the rays agree.
        return ab > 0.0;
    }
    let d0 = (ab * bt - bb * at) / det;
    let d1 = (aa * bt - ab * at) / det;
    d0 > 0.0 && d1 > 0.0
}

impl StereoKltTracker {
    /// A stereo tracker for cameras 0 and 1 of a rig with the calibration
    /// prior `cam0`, `cam1` (intrinsics and mountings); both cameras use
    /// `config`.
    pub fn new(
        cam0: &CameraSensor,
        cam1: &CameraSensor,
        config: KltConfig,
    ) -> Result<StereoKltTracker> {
        let (rotation, translation) = cam1_from_cam0(cam0, cam1);
        if translation.norm() < 1e-6 {
            return Err(TrackError::Config(
                "the two cameras have no baseline: no epipolar geometry".into(),
            ));
        }
        let left = KltTracker::new(0, cam0.intrinsics, config.clone())?
            .with_body_from_camera(cam0.body_from_camera.rotation);
        let right = KltTracker::new(1, cam1.intrinsics, config)?;
        Ok(StereoKltTracker {
            left,
            right,
            rotation,
            translation,
            essential: skew(&translation) * rotation,
            epipolar_px: DEFAULT_EPIPOLAR_PX,
            disparity: HashMap::new(),
            stats: StereoStats::default(),
        })
    }

    /// Sets the epipolar threshold, ideal pixels of camera 1 (see the
    /// module docs); refused unless positive.
    pub fn with_epipolar_threshold(mut self, px: f64) -> Result<StereoKltTracker> {
        if !(px.is_finite() && px > 0.0) {
            return Err(TrackError::Config(
                "the epipolar threshold must be positive".into(),
            ));
        }
        self.epipolar_px = px;
        Ok(self)
    }

    /// Camera 0's tracker (for its counters, or a gyro prediction).
    pub fn left_mut(&mut self) -> &mut KltTracker {
        &mut self.left
    }

    /// Counters of the cross-camera matching.
    pub fn stats(&self) -> StereoStats {
        self.stats
    }

    /// Matches camera 0's live tracks into camera 1's `pyramid`.
    fn match_right(&mut self, stamp_ns: i64, pyramid: &Vector<Mat>) -> Result<FeatureFrame> {
        let live = self.left.live();
        let k1 = *self.right.intrinsics();
        let mut from = Vector::<Point2f>::with_capacity(live.len());
        let mut guess = Vector::<Point2f>::with_capacity(live.len());
        let mut offsets = Vec::with_capacity(live.len());
        // A new track starts from the median disparity of the last frame's
        // matches: most of a scene is at a typical depth, and the
        // infinite-depth guess can be further off than LK reaches.
        let typical = {
            let mut dx: Vec<f64> = self.disparity.values().map(|d| d.x as f64).collect();
            let mut dy: Vec<f64> = self.disparity.values().map(|d| d.y as f64).collect();
            let (mx, my) = (median(&mut dx), median(&mut dy));
            if mx.is_finite() && my.is_finite() {
                Point2f::new(mx as f32, my as f32)
            } else {
                Point2f::default()
            }
        };
        for (id, n0, p0) in &live {
            let ray = self.rotation * Vector3::new(n0[0], n0[1], 1.0);
            let at_infinity = if ray.z > 1e-6 {
                self.right
                    .full_to_tracked(k1.normalized_to_pixel([ray.x / ray.z, ray.y / ray.z]))
            } else {
                *p0
            };
            let d = self.disparity.get(id).copied().unwrap_or(typical);
            from.push(*p0);
            guess.push(Point2f::new(at_infinity.x + d.x, at_infinity.y + d.y));
            offsets.push(at_infinity);
        }
        let mut features = Vec::new();
        let mut disparity = HashMap::with_capacity(live.len());
        if !from.is_empty() {
            let left_pyramid = self.left.last_pyramid();
            let (to, status) =
                self.left
                    .lucas_kanade(left_pyramid, pyramid, &from, Some(&guess))?;
            // Back from where it landed, by the same shift the guess made.
            let mut seed = Vector::<Point2f>::with_capacity(to.len());
            for i in 0..to.len() {
                let (p0, p1, g) = (from.get(i)?, to.get(i)?, guess.get(i)?);
                seed.push(Point2f::new(p1.x - (g.x - p0.x), p1.y - (g.y - p0.y)));
            }
            let (back, back_status) =
                self.left
                    .lucas_kanade(pyramid, left_pyramid, &to, Some(&seed))?;
            let fb = self.left.config().fb_threshold_px as f32;
            for (i, (id, n0, _)) in live.iter().enumerate() {
                self.stats.offered += 1;
                let (p0, p1, pb) = (from.get(i)?, to.get(i)?, back.get(i)?);
                if status.get(i)? == 0
                    || !(p1.x.is_finite() && p1.y.is_finite())
                    || !self.right.inside(p1)
                {
                    self.stats.lost_flow += 1;
                    continue;
                }
                let (dx, dy) = (pb.x - p0.x, pb.y - p0.y);
                // Written so that a NaN error fails the check.
                let fb_ok = (dx * dx + dy * dy)
                    .partial_cmp(&(fb * fb))
                    .is_some_and(|o| o.is_le());
                if back_status.get(i)? == 0 || !fb_ok {
                    self.stats.lost_forward_backward += 1;
                    continue;
                }
                let pixel = self.right.tracked_to_full(p1);
                let Some(n1) = k1.pixel_to_normalized(pixel) else {
                    self.stats.lost_epipolar += 1;
                    continue;
                };
                let e = epipolar_distance(&self.essential, *n0, n1, k1.fx);
                let on_line = e.partial_cmp(&self.epipolar_px).is_some_and(|o| o.is_le());
                if !on_line || !in_front(&self.rotation, &self.translation, *n0, n1) {
                    self.stats.lost_epipolar += 1;
                    continue;
                }
                self.stats.matched += 1;
                let o = offsets[i];
                disparity.insert(*id, Point2f::new(p1.x - o.x, p1.y - o.y));
                features.push(Feature {
                    track_id: *id,
                    pixel,
                    normalized: n1,
                });
            }
        }
        self.disparity = disparity;
        Ok(FeatureFrame {
            stamp_ns,
            camera: self.right.camera(),
            features,
        })
    }
}

impl Tracker for StereoKltTracker {
    /// Camera 0 alone: tracked over time, nothing matched.
    fn track(&mut self, input: &ImageInput<'_>) -> Result<FeatureFrame> {
        self.left.track(input)
    }

    /// `inputs` must be camera 0's image then camera 1's, of one instant:
    /// camera 0's frame, then camera 1's with the matched features under
    /// camera 0's ids.
    fn track_synchronized(&mut self, inputs: &[ImageInput<'_>]) -> Result<Vec<FeatureFrame>> {
        let [i0, i1] = inputs else {
            return Err(TrackError::Config(format!(
                "a stereo tracker takes 2 images at a time, not {}",
                inputs.len()
            )));
        };
        // Camera 1 is checked before camera 0 moves on, so a bad camera-1
        // image leaves camera 0's tracks as they were.
        let right_image = self.right.check_image(i1)?;
        let left = self.left.track(i0)?;
        // LK across the pair assumes one brightness, and the two cameras'
        // exposures differ.
        self.right.set_brightness_target(self.left.brightness());
        let pyramid = self.right.prepare(right_image)?;
        let unknown_depths = self.disparity.is_empty();
        let counted = self.stats;
        let mut right = self.match_right(i1.stamp_ns, &pyramid)?;
        if unknown_depths && !right.features.is_empty() {
            // The first pair (or the first after a reset) had no disparity
            // to start from, and the infinite-depth guess is further off
            // than LK reaches for many of the nearer points: once more
            // from the median disparity of the matches it found, counted
            // once.
            self.stats = counted;
            right = self.match_right(i1.stamp_ns, &pyramid)?;
        }
        self.right.recycle_pyramid(pyramid);
        Ok(vec![left, right])
    }

    fn reset(&mut self) {
        self.left.reset();
        self.disparity.clear();
    }
}

/// How stereo matches behave.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StereoQuality {
    /// Mean matched features per frame pair.
    pub mean_matched: f64,
    /// Fewest matched in a pair.
    pub min_matched: usize,
    /// Median distance of a camera-1 match from the epipolar line of its
    /// camera-0 feature under the calibration `cam0`, `cam1`, ideal pixels
    /// of camera 1.
    pub median_epipolar_px: f64,
    /// Median over consecutive pairs of the share of camera 1's matches
    /// whose id is matched again in the next pair.
    pub cam1_survival: f64,
}

/// Measures stereo pairs (camera 0's frame, camera 1's) under the
/// calibration `cam0`, `cam1`: features are paired by track id.
pub fn stereo_quality(
    pairs: &[(FeatureFrame, FeatureFrame)],
    cam0: &CameraSensor,
    cam1: &CameraSensor,
) -> StereoQuality {
    let (r, t) = cam1_from_cam0(cam0, cam1);
    let e = skew(&t) * r;
    let mut errors = Vec::new();
    let mut counts = Vec::new();
    for (f0, f1) in pairs {
        let left: HashMap<u64, [f64; 2]> = f0
            .features
            .iter()
            .map(|f| (f.track_id, f.normalized))
            .collect();
        let mut n = 0;
        for f in &f1.features {
            if let Some(n0) = left.get(&f.track_id) {
                errors.push(epipolar_distance(&e, *n0, f.normalized, cam1.intrinsics.fx));
                n += 1;
            }
        }
        counts.push(n);
    }
    let mut survival = Vec::new();
    for w in pairs.windows(2) {
        if w[0].1.features.is_empty() {
            continue;
        }
        let next: std::collections::HashSet<u64> =
            w[1].1.features.iter().map(|f| f.track_id).collect();
        let kept = w[0]
            .1
            .features
            .iter()
            .filter(|f| next.contains(&f.track_id))
            .count();
        survival.push(kept as f64 / w[0].1.features.len() as f64);
    }
    StereoQuality {
        mean_matched: if counts.is_empty() {
            0.0
        } else {
            counts.iter().sum::<usize>() as f64 / counts.len() as f64
        },
        min_matched: counts.iter().copied().min().unwrap_or(0),
        median_epipolar_px: median(&mut errors),
        cam1_survival: median(&mut survival),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_point_seen_by_both_cameras_lies_on_its_epipolar_line_and_in_front() {
        // Camera 1 is 0.1 m to the right of camera 0, turned 2° about y.
        let r = nalgebra::Rotation3::from_euler_angles(0.0, 0.035, 0.0).into_inner();
        let t = Vector3::new(-0.1, 0.0, 0.0);
        let e = skew(&t) * r;
        let x0 = Vector3::new(0.3, -0.2, 2.5);
        let x1 = r * x0 + t;
        let (n0, n1) = ([x0.x / x0.z, x0.y / x0.z], [x1.x / x1.z, x1.y / x1.z]);
        assert!(epipolar_distance(&e, n0, n1, 450.0) < 1e-9);
        assert!(in_front(&r, &t, n0, n1));
        // Off the line by a known amount.
        let off = [n1[0], n1[1] + 2.0 / 450.0];
        let d = epipolar_distance(&e, n0, off, 450.0);
        assert!((d - 2.0).abs() < 0.05, "{d}");
        // A match on the wrong side (negative disparity) is behind.
        let behind = [n0[0] + 0.2, n0[1]];
        assert!(!in_front(&r, &t, n0, behind));
    }
}
