//! Camera synthesis: the point field, visibility, tracks with finite
//! lifetimes, gross outlier tracks, pixel noise and vision dropouts.
//!
//! Each camera frame projects every point with the true pose and
//! calibration (pinhole + the camera's distortion, [`CameraIntrinsics`]).
//! A point is visible when it is in front (depth ≥ `min_depth_m`), within
//! `max_range_m`, inside the image, and inside the region where the lens
//! model is invertible (a strongly distorting model folds far-off-axis
//! points back into the image; those are rejected). Tracks behave like a
//! KLT tracker's: a visible, untracked point is picked up with a
//! probability per frame, up to `max_features` per image; a track ends
//! when its point leaves the view, at random (geometric lifetime), at
//! `max_track_len`, or in a dropout; its point may be tracked again later
//! under a new id. Track ids are unique over all cameras and never reused.

use crate::{PointField, SimConfig};
use isfm_dataset::euroc::WorldPoint;
use isfm_dataset::CameraSensor;
use isfm_proto::{CameraIntrinsics, Feature, FeatureFrame};
use nalgebra::{Isometry3, Point3, Vector3};
use rand::seq::SliceRandom;
use rand::Rng;
use rand_distr::StandardNormal;
use std::collections::HashMap;

/// What the camera synthesis measured, for reports and tests.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct VisionStats {
    /// Fewest points visible in any camera frame outside dropouts.
    pub visible_min: usize,
    /// Mean points visible per camera frame outside dropouts.
    pub visible_mean: f64,
    /// Fewest features in any camera frame outside dropouts.
    pub features_min: usize,
    /// Mean features per camera frame outside dropouts.
    pub features_mean: f64,
    /// Points added during the run because too few were visible.
    pub spawned_points: usize,
    /// Tracks started (all cameras).
    pub tracks: usize,
    /// Of which gross outliers.
    pub outlier_tracks: usize,
    /// Mean length of the tracks that ended, frames.
    pub mean_track_len: f64,
}

/// A true projection of a point.
#[derive(Clone, Copy)]
struct Seen {
    pixel: [f64; 2],
    normalized: [f64; 2],
}

struct RealTrack {
    id: u64,
    age: usize,
}

enum OutlierKind {
    /// The tracker slid off and drifts across the image.
    Drift { velocity: [f64; 2] },
    /// Stuck on the image (a reflection, a lens spot).
    Stuck,
    /// Follows its point, then jumps to a nearby one and follows that.
    Swap { switch_at: usize, following: usize },
}

struct OutlierTrack {
    id: u64,
    age: usize,
    pixel: [f64; 2],
    kind: OutlierKind,
}

struct CameraState {
    camera_from_body: Isometry3<f64>,
    intrinsics: CameraIntrinsics,
    /// Largest normalised radius inside the image (with a margin): beyond
    /// it the distortion model is not trusted.
    max_radius2: f64,
    tracks: Vec<Option<RealTrack>>,
    /// Frame index before which a point may not be picked up again.
    cooldown: Vec<u64>,
    outliers: Vec<OutlierTrack>,
}

fn max_normalized_radius2(k: &CameraIntrinsics) -> f64 {
    let (w, h) = (k.width as f64, k.height as f64);
    let mut r2: f64 = 0.0;
    for px in [
        [0.0, 0.0],
        [w, 0.0],
        [0.0, h],
        [w, h],
        [w / 2.0, 0.0],
        [0.0, h / 2.0],
    ] {
        let n = k
            .pixel_to_normalized(px)
            .unwrap_or([(px[0] - k.cx) / k.fx, (px[1] - k.cy) / k.fy]);
        r2 = r2.max(n[0] * n[0] + n[1] * n[1]);
    }
    r2 * 1.1
}

impl CameraState {
    fn project(
        &self,
        camera_from_world: &Isometry3<f64>,
        p: &[f64; 3],
        pf: &PointField,
    ) -> Option<Seen> {
        let pc = camera_from_world * Point3::from(*p);
        if pc.z < pf.min_depth_m || pc.coords.norm_squared() > pf.max_range_m * pf.max_range_m {
            return None;
        }
        let n = [pc.x / pc.z, pc.y / pc.z];
        if n[0] * n[0] + n[1] * n[1] > self.max_radius2 {
            return None;
        }
        let pixel = self.intrinsics.normalized_to_pixel(n);
        self.intrinsics.contains(pixel).then_some(Seen {
            pixel,
            normalized: n,
        })
    }
}

/// Scatters the scenario's initial points.
pub(crate) fn initial_points(pf: &PointField, rng: &mut impl Rng) -> Vec<WorldPoint> {
    let mut out = Vec::with_capacity(pf.count);
    for id in 0..pf.count as u64 {
        let world_m = match pf.region {
            crate::PointRegion::Empty => break,
            crate::PointRegion::Box { min, max } => [
                rng.random_range(min[0]..max[0]),
                rng.random_range(min[1]..max[1]),
                rng.random_range(min[2]..max[2]),
            ],
            crate::PointRegion::Cylinder {
                centre,
                radius,
                z_min,
                z_max,
            } => {
                // Uniform over the disc: radius ∝ √u.
                let r = radius * rng.random::<f64>().sqrt();
                let a = rng.random_range(0.0..std::f64::consts::TAU);
                [
                    centre[0] + r * a.cos(),
                    centre[1] + r * a.sin(),
                    rng.random_range(z_min..z_max),
                ]
            }
        };
        out.push(WorldPoint { id, world_m });
    }
    out
}

/// Output of [`synthesize`].
pub(crate) struct Vision {
    pub frames: Vec<FeatureFrame>,
    pub points: Vec<WorldPoint>,
    pub track_points: HashMap<u64, Option<u64>>,
    pub stats: VisionStats,
}

/// Synthesises every camera's features. `pose_at(t)` gives
/// `world_from_body`; frames are stamped `start_stamp_ns + stamp(k)`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn synthesize(
    cfg: &SimConfig,
    cameras: &[CameraSensor],
    pose_at: &dyn Fn(f64) -> Isometry3<f64>,
    mut points: Vec<WorldPoint>,
    frame_count: u64,
    start_stamp_ns: i64,
    point_rng: &mut impl Rng,
    rng: &mut impl Rng,
    progress: &mut dyn FnMut(f64),
) -> Vision {
    let pf = &cfg.points;
    let sigma = if cfg.noiseless {
        0.0
    } else {
        cfg.pixel_sigma_px
    };
    let end_p = 1.0 / cfg.mean_track_len.max(1.0);
    let mut cams: Vec<CameraState> = cameras
        .iter()
        .map(|c| CameraState {
            camera_from_body: c.body_from_camera.inverse(),
            intrinsics: c.intrinsics,
            max_radius2: max_normalized_radius2(&c.intrinsics),
            tracks: Vec::new(),
            cooldown: Vec::new(),
            outliers: Vec::new(),
        })
        .collect();
    let mut frames = Vec::with_capacity(frame_count as usize * cams.len());
    let mut track_points = HashMap::new();
    let mut stats = VisionStats {
        visible_min: usize::MAX,
        features_min: usize::MAX,
        ..Default::default()
    };
    let (mut vis_sum, mut feat_sum, mut counted) = (0usize, 0usize, 0usize);
    let (mut ended, mut ended_len) = (0usize, 0usize);
    let mut next_id: u64 = 0;
    let mut seen: Vec<Option<Seen>> = Vec::new();
    let every = (frame_count / 100).max(1);

    for k in 0..frame_count {
        let rel = crate::imu::stamp_ns(k, cfg.camera_rate_hz);
        let t = rel as f64 * 1e-9;
        // Taken at IMU time t, stamped by a clock `time_offset_s` behind.
        let stamp_ns = start_stamp_ns + rel - (cfg.time_offset_s * 1e9).round() as i64;
        let world_from_body = pose_at(t);
        let dropout = cfg.dropouts.iter().any(|&(s, len)| t >= s && t < s + len);
        // The first camera's live tracks at this instant: point, id.
        let mut first_tracks: Vec<(usize, u64)> = Vec::new();
        for (ci, cam) in cams.iter_mut().enumerate() {
            let frame_index = frames.len();
            frames.push(FeatureFrame {
                stamp_ns,
                camera: ci as u8,
                features: Vec::new(),
            });
            if dropout {
                // Tracking is lost: every track ends.
                for tr in cam.tracks.iter_mut().filter_map(Option::take) {
                    ended += 1;
                    ended_len += tr.age;
                }
                cam.outliers.clear();
                continue;
            }
            let camera_from_world = cam.camera_from_body * world_from_body.inverse();
            seen.clear();
            seen.extend(
                points
                    .iter()
                    .map(|p| cam.project(&camera_from_world, &p.world_m, pf)),
            );
            let mut visible = seen.iter().filter(|s| s.is_some()).count();
            if visible < pf.min_visible {
                // Too few points in view (a recorded trajectory, or a
                // scenario leaving its field): scatter new ones in the
                // view frustum.
                let world_from_camera = camera_from_world.inverse();
                let want = pf.min_visible + pf.min_visible / 2 - visible;
                let (w, h) = (cam.intrinsics.width as f64, cam.intrinsics.height as f64);
                let mut tries = 0;
                while visible < pf.min_visible + pf.min_visible / 2 && tries < 4 * want {
                    tries += 1;
                    let px = [
                        rng_range(point_rng, 0.0, w - 1.0),
                        rng_range(point_rng, 0.0, h - 1.0),
                    ];
                    let depth = rng_range(point_rng, pf.spawn_depth_m.0, pf.spawn_depth_m.1);
                    let Some(n) = cam.intrinsics.pixel_to_normalized(px) else {
                        continue;
                    };
                    let pc = Point3::new(n[0] * depth, n[1] * depth, depth);
                    let p = (world_from_camera * pc).coords;
                    let wp = [p.x, p.y, p.z];
                    let Some(s) = cam.project(&camera_from_world, &wp, pf) else {
                        continue;
                    };
                    points.push(WorldPoint {
                        id: points.len() as u64,
                        world_m: wp,
                    });
                    seen.push(Some(s));
                    visible += 1;
                    stats.spawned_points += 1;
                }
            }
            cam.tracks.resize_with(points.len(), || None);
            cam.cooldown.resize(points.len(), 0);
            let mut features = Vec::new();
            let emit =
                |features: &mut Vec<Feature>, id: u64, s: Seen, rng: &mut dyn rand::RngCore| {
                    if sigma == 0.0 {
                        features.push(Feature {
                            track_id: id,
                            pixel: s.pixel,
                            normalized: s.normalized,
                        });
                        return;
                    }
                    let px = [
                        s.pixel[0] + sigma * rng.sample::<f64, _>(StandardNormal),
                        s.pixel[1] + sigma * rng.sample::<f64, _>(StandardNormal),
                    ];
                    push_pixel(features, &cam.intrinsics, id, px);
                };

            if ci > 0 && cfg.matched_cameras {
                // Matched from the first camera: what it tracks and this
                // one sees, under its ids.
                for &(i, id) in &first_tracks {
                    if let Some(s) = seen[i] {
                        emit(&mut features, id, s, rng);
                    }
                }
            } else {
                // Running tracks: follow their point, or end.
                for (i, slot) in cam.tracks.iter_mut().enumerate() {
                    let Some(tr) = slot else { continue };
                    let alive = seen[i].is_some()
                        && cfg.max_track_len.is_none_or(|m| tr.age < m)
                        && rng.random::<f64>() >= end_p;
                    if !alive {
                        ended += 1;
                        ended_len += tr.age;
                        cam.cooldown[i] = k + cfg.redetect_cooldown_frames;
                        *slot = None;
                        continue;
                    }
                    tr.age += 1;
                    emit(&mut features, tr.id, seen[i].expect("checked visible"), rng);
                }
                // Outlier tracks: whatever the failed tracker does.
                let mut kept = Vec::with_capacity(cam.outliers.len());
                for mut o in std::mem::take(&mut cam.outliers) {
                    let alive =
                        cfg.max_track_len.is_none_or(|m| o.age < m) && rng.random::<f64>() >= end_p;
                    if !alive {
                        ended += 1;
                        ended_len += o.age;
                        continue;
                    }
                    o.age += 1;
                    let true_px = match &mut o.kind {
                        OutlierKind::Drift { velocity } => {
                            o.pixel[0] += velocity[0] + 0.5 * rng.sample::<f64, _>(StandardNormal);
                            o.pixel[1] += velocity[1] + 0.5 * rng.sample::<f64, _>(StandardNormal);
                            Some(o.pixel)
                        }
                        OutlierKind::Stuck => Some(o.pixel),
                        OutlierKind::Swap {
                            switch_at,
                            following,
                        } => {
                            if o.age == *switch_at {
                                if let Some(j) = nearest_other(&seen, *following, o.pixel) {
                                    *following = j;
                                }
                            }
                            seen[*following].map(|s| s.pixel)
                        }
                    };
                    let Some(px) = true_px.filter(|p| cam.intrinsics.contains(*p)) else {
                        ended += 1;
                        ended_len += o.age;
                        continue;
                    };
                    o.pixel = px;
                    let noisy = [
                        px[0] + sigma * rng.sample::<f64, _>(StandardNormal),
                        px[1] + sigma * rng.sample::<f64, _>(StandardNormal),
                    ];
                    push_pixel(&mut features, &cam.intrinsics, o.id, noisy);
                    kept.push(o);
                }
                cam.outliers = kept;

                // New tracks, in random order so the cap does not favour old
                // points.
                let running =
                    cam.tracks.iter().filter(|t| t.is_some()).count() + cam.outliers.len();
                // With nothing tracked (the start, after a dropout) a tracker
                // detects a full set at once; otherwise it tops up gradually.
                let p_detect = if running == 0 {
                    1.0
                } else {
                    cfg.detect_probability
                };
                if running < cfg.max_features {
                    let mut candidates: Vec<usize> = (0..points.len())
                        .filter(|&i| {
                            seen[i].is_some() && cam.tracks[i].is_none() && cam.cooldown[i] <= k
                        })
                        .collect();
                    candidates.shuffle(rng);
                    let mut room = cfg.max_features - running;
                    for i in candidates {
                        if room == 0 {
                            break;
                        }
                        if rng.random::<f64>() >= p_detect {
                            continue;
                        }
                        room -= 1;
                        let id = next_id;
                        next_id += 1;
                        stats.tracks += 1;
                        let s = seen[i].expect("candidate is visible");
                        if rng.random::<f64>() < cfg.outlier_fraction {
                            stats.outlier_tracks += 1;
                            track_points.insert(id, None);
                            let kind = match rng.random_range(0..3) {
                                0 => {
                                    let a = rng.random_range(0.0..std::f64::consts::TAU);
                                    let speed = rng.random_range(1.0..4.0);
                                    OutlierKind::Drift {
                                        velocity: [speed * a.cos(), speed * a.sin()],
                                    }
                                }
                                1 => OutlierKind::Stuck,
                                _ => OutlierKind::Swap {
                                    switch_at: rng.random_range(2..12),
                                    following: i,
                                },
                            };
                            cam.cooldown[i] = k + cfg.redetect_cooldown_frames;
                            cam.outliers.push(OutlierTrack {
                                id,
                                age: 1,
                                pixel: s.pixel,
                                kind,
                            });
                            let noisy = [
                                s.pixel[0] + sigma * rng.sample::<f64, _>(StandardNormal),
                                s.pixel[1] + sigma * rng.sample::<f64, _>(StandardNormal),
                            ];
                            push_pixel(&mut features, &cam.intrinsics, id, noisy);
                        } else {
                            track_points.insert(id, Some(points[i].id));
                            cam.tracks[i] = Some(RealTrack { id, age: 1 });
                            emit(&mut features, id, s, rng);
                        }
                    }
                }
            }
            stats.visible_min = stats.visible_min.min(visible);
            stats.features_min = stats.features_min.min(features.len());
            vis_sum += visible;
            feat_sum += features.len();
            counted += 1;
            frames[frame_index].features = features;
            if ci == 0 {
                first_tracks = cam
                    .tracks
                    .iter()
                    .enumerate()
                    .filter_map(|(i, t)| Some((i, t.as_ref()?.id)))
                    .collect();
            }
        }
        if k % every == 0 {
            progress(k as f64 / frame_count as f64);
        }
    }
    for cam in &cams {
        for tr in cam.tracks.iter().flatten() {
            ended += 1;
            ended_len += tr.age;
        }
        for o in &cam.outliers {
            ended += 1;
            ended_len += o.age;
        }
    }
    if counted == 0 {
        stats.visible_min = 0;
        stats.features_min = 0;
    } else {
        stats.visible_mean = vis_sum as f64 / counted as f64;
        stats.features_mean = feat_sum as f64 / counted as f64;
    }
    if ended > 0 {
        stats.mean_track_len = ended_len as f64 / ended as f64;
    }
    Vision {
        frames,
        points,
        track_points,
        stats,
    }
}

fn rng_range(rng: &mut impl Rng, a: f64, b: f64) -> f64 {
    if b > a {
        rng.random_range(a..b)
    } else {
        a
    }
}

/// Adds a feature at a (noisy) pixel, undistorting it as a tracker would;
/// a pixel pushed out of the image or out of the invertible region is not
/// reported this frame.
fn push_pixel(features: &mut Vec<Feature>, k: &CameraIntrinsics, id: u64, px: [f64; 2]) {
    if !k.contains(px) {
        return;
    }
    if let Some(normalized) = k.pixel_to_normalized(px) {
        features.push(Feature {
            track_id: id,
            pixel: px,
            normalized,
        });
    }
}

/// The visible point nearest in the image to `px`, other than `not`.
fn nearest_other(seen: &[Option<Seen>], not: usize, px: [f64; 2]) -> Option<usize> {
    seen.iter()
        .enumerate()
        .filter(|(i, _)| *i != not)
        .filter_map(|(i, s)| {
            s.map(|s| {
                (
                    i,
                    (s.pixel[0] - px[0]).powi(2) + (s.pixel[1] - px[1]).powi(2),
                )
            })
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .map(|(i, _)| i)
}

/// Projects a world point into camera `sensor` at body pose
/// `world_from_body`: the exact model the features are made with, for
/// tests and for users checking a dataset. `None` when behind the camera.
pub fn project_point(
    sensor: &CameraSensor,
    world_from_body: &Isometry3<f64>,
    world_m: &[f64; 3],
) -> Option<[f64; 2]> {
    let pc: Vector3<f64> =
        (sensor.body_from_camera.inverse() * world_from_body.inverse() * Point3::from(*world_m))
            .coords;
    sensor.intrinsics.project([pc.x, pc.y, pc.z])
}
