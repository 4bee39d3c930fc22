//! The filter of the paper's §4, as an error-state EKF.
//!
//! Error-state layout (`n = 30 + 6·cameras + 6·clones + 3·points`):
//!
//! | index | state | model |
//! | --- | --- | --- |
//! | 0  | δθ, body rotation (right perturbation) | `R ← R·Exp(ω dt + ½ w dt²)` |
//! | 3  | T, position in W | `T ← T + v dt + ½α dt² + ⅙ξ dt³` |
//! | 6  | v, velocity in W | `v ← v + α dt + ½ξ dt²` |
//! | 9  | ω, angular velocity in B | `ω ← ω + w dt` |
//! | 12 | w, angular acceleration in B | random walk |
//! | 15 | α, acceleration in W | `α ← α + ξ dt` |
//! | 18 | ξ, jerk in W | random walk (its density measured: [`crate::roughness`]) |
//! | 21 | γ, gravity in W | constant, `‖γ‖` pseudo-measured |
//! | 24 | gyro bias | random walk |
//! | 27 | accelerometer bias | random walk |
//! | 30 + 6k | camera k mounting: δφ (right perturbation), T_bc | constant |
//! | 30 + 6K + 6c | pose clone c: δθ, T | constant |
//! | 30 + 6K + 6C + 3i | point i: y0 (2), log-depth ρ | constant |
//!
//! The IMU readings are measurements of (ω, α, γ, R, biases), not inputs of
//! an integration. W is the IMU frame at the first sample, `R(0) = I,
//! T(0) = 0`, held with zero initial covariance.
//!
//! Points are anchored in a camera that saw them: the body pose of that
//! moment composed with the *current* mounting estimate, so that a point
//! moves with the mounting instead of pinning it (from an unmoved camera
//! the mounting is then unobservable at every linearisation point, as it
//! is physically). For a point that enters at the depth prior, that body
//! pose is a pose clone in the state where it can be (the newest one that
//! saw the track): relative to a state, a point's parameters carry
//! none of the body's error, so no rigid motion of the world moves them
//! whatever their depth does, and an update cannot read absolute position
//! or yaw out of a point whose depth it is still learning (a fixed anchor
//! did exactly that: after a 2 s dropout, with every point new, the
//! position NEES was 25). When the clone leaves the window, a point whose
//! depth is known is anchored at the clone's estimate, held as numbers,
//! and its Jacobians are first-estimate ones from then on
//! ([`crate::model::first_estimate_blocks`]); one whose depth is still
//! unknown moves to the newest clone instead (in `still`, where no depth
//! ever converges, that took the position NEES from 10 to 4.3). Either
//! way its covariance is carried through the change of variables
//! (`Filter::reanchor`). A point triangulated from a
//! clone, its depth known from the start (to 5 %, or it enters at the
//! prior: `Filter::precise_triangulation`), starts with a numeric anchor
//! (the body now), first-estimate Jacobians and the correlation with the
//! pose that its initialisation's Jacobian gives. A track no clone has
//! seen waits for the next clone; only without clones (`clone_window: 0`)
//! does it enter at the body now, like a triangulated point. (Triangulated points
//! anchored at their clone did as well over a minute but let the
//! 10-minute `circle` drift twice as far, 0.22 m against 0.13 m.) A track whose first and current
//! rays do not meet at a static point in front of both cameras is not
//! taken as a point, and one whose move between frames changes all at once
//! (a tracker that let go of its point and caught a neighbour) is started
//! over.
//!
//! Gauge: three reference points have their `y0` frozen as Schmidt
//! "consider" states — never updated, their covariance and cross-covariances
//! kept — which pins three directions in space as in §3 (footnote 2).
//! When a reference point leaves the view, another long-lived point is
//! frozen in its place; freezing changes no number in the state or the
//! covariance, so the hand-over cannot make the filter jump.
//!
//! While a point's depth is uncertain, its observations are expanded to
//! second order in the log-depth (the Gaussian second-order filter's
//! terms, `Filter::observe`): the projection depends on the baseline
//! times the inverse depth, and while both are uncertain a first-order
//! expansion reads depth out of an estimated baseline that is only noise.

use crate::config::{CameraPrior, FilterConfig, GravityPrior};
use crate::dense::{lower_solve, sub_symmetric_product};
use crate::model::{
    first_estimate_blocks, point_world, predict_imu, predict_point, PointPrediction,
};
use crate::roughness::JerkDensity;
use crate::so3::{exp, right_jacobian};
use crate::stillness::{Stillness, StillnessConfig};
use isfm_proto::camera::CameraIntrinsics;
use isfm_proto::{
    CameraExtrinsics, Covariance, FeatureFrame, ImuSample, Pose, StateEstimate, StatusFlags,
};
use nalgebra::{
    Cholesky, DMatrix, DVector, Dyn, Isometry3, Matrix2, Matrix3, Matrix4, SMatrix, SVector,
    Translation3, UnitQuaternion, Vector2, Vector3,
};
use std::collections::HashMap;

const TH: usize = 0;
const POS: usize = 3;
const VEL: usize = 6;
const OMEGA: usize = 9;
const ANG_ACC: usize = 12;
const ACC: usize = 15;
const JERK: usize = 18;
const GRAV: usize = 21;
const BG: usize = 24;
const BA: usize = 27;
/// Size of the motion, gravity and bias part of the error state.
pub const CORE: usize = 30;

/// A camera's mounting in the state.
#[derive(Clone, Debug)]
struct Mount {
    camera: u8,
    r_bc: UnitQuaternion<f64>,
    p_bc: Vector3<f64>,
    intrinsics: CameraIntrinsics,
    /// The tracker's pixel noise, 1σ, px.
    pixel_sigma_px: f64,
    /// Whether the translation is estimated yet; until then it is a
    /// Schmidt consider state (see [`MOUNT_LEVER_ARM_RELEASE_M`]).
    translation_free: bool,
    /// How far the body must turn before the translation is released, rad.
    release_rad: f64,
    /// The body's estimated orientation at the camera's previous frame.
    last_rotation: Option<UnitQuaternion<f64>>,
    /// How far the camera turned between its two previous frames, rad.
    last_turn_rad: f64,
}

impl Mount {
    /// The pixel noise in normalised coordinates at the image centre: its
    /// isotropic approximation, for the detectors (see
    /// [`Mount::noise_at`] for the measurements).
    fn sigma_n(&self) -> f64 {
        self.pixel_sigma_px / self.intrinsics.fx.max(1.0)
    }

    /// The covariance in normalised coordinates of a feature measured at
    /// `z`: `σ²·(JᵀJ)⁻¹` for the pixels' Jacobian `J = K·∂distort/∂z`.
    /// The tracker's noise is isotropic in the raw image; through a
    /// EuRoC lens a pixel near the corners spans about twice the
    /// normalised distance of one at the centre, and with one σ for the
    /// whole image those features counted as twice as precise as they
    /// are. On 20 seeds, the position NEES of `generic` with
    /// `perturbed:10,0.2` went from 3.35 to 2.56, with 20 % outliers from
    /// 5.26 to 3.45, of `circle` from 4.01 to 3.03.
    fn noise_at(&self, z: &Vector2<f64>) -> Matrix2<f64> {
        let (_, jd) = self.intrinsics.distortion.distort_with_jacobian([z.x, z.y]);
        let (fx, fy) = (self.intrinsics.fx, self.intrinsics.fy);
        let j = Matrix2::new(fx * jd[0][0], fx * jd[0][1], fy * jd[1][0], fy * jd[1][1]);
        (j.transpose() * j)
            .try_inverse()
            .map(|m| m * (self.pixel_sigma_px * self.pixel_sigma_px))
            .filter(|m| m.iter().all(|x| x.is_finite()) && m[(0, 0)] > 0.0 && m[(1, 1)] > 0.0)
            .unwrap_or_else(|| Matrix2::identity() * self.sigma_n().powi(2))
    }
}

/// A mounting translation known worse than [`MOUNT_TRANSLATION_HELD_ABOVE_M`]
/// is held as a consider state (never corrected, its covariance kept in
/// every innovation) until the body has turned far enough from where it
/// started for its prior σ to move the camera by this much. Before the
/// rotation that makes the translation observable, the points' depths are
/// known only to a factor of a few, and the EKF's first linearisation of
/// depth × lever arm at motion onset overshot the translation by metres on
/// some seeds; held too long, a large error is absorbed by the points and
/// the pose instead.
pub const MOUNT_LEVER_ARM_RELEASE_M: f64 = 0.035;

/// A track jumped when, the camera's rotation taken out, its move between
/// two frames differs from its move between the two before by more than
/// this many pixel σ (the second difference of three noisy positions has
/// σ √6 per axis)…
const JUMP_SIGMAS: f64 = 12.0;
/// …plus this fraction of its move before: the parallax of a close point
/// in fast motion changes by many σ from one frame to the next (without
/// it, 640 clean tracks a minute were restarted on `udel_gore`, 8 on
/// `generic`; with it, 13 and none, and a jump is still tens of pixels).
const JUMP_FLOW_FRACTION: f64 = 0.5;

/// Priors on the mounting translation tighter than this are estimated
/// from the start.
pub const MOUNT_TRANSLATION_HELD_ABOVE_M: f64 = 0.02;

/// A point in the state.
#[derive(Clone, Debug)]
struct Point {
    track_id: u64,
    camera: u8,
    /// The anchor body pose as numbers (the estimate of it when the point
    /// entered, or when its clone left); the anchor camera is this
    /// composed with the current mounting (see
    /// [`crate::model::point_world`]).
    world_from_anchor_body: Isometry3<f64>,
    /// The pose clone the point is anchored at while that clone is in the
    /// state (its id); `world_from_anchor_body` is then unused. Relative
    /// to a pose that is a state, `(y0, ρ)` carry no part of the body's
    /// error, and no gauge direction reaches them, whatever their depth
    /// does (see `Filter::reanchor` for when the clone leaves).
    anchor_clone: Option<u64>,
    y0: Vector2<f64>,
    rho: f64,
    /// `(y0, ρ)` where the observation Jacobians are evaluated
    /// ([`crate::model::first_estimate_blocks`]), frozen once the depth is
    /// known to `first_estimate_log_depth_sigma`; `None` before, when the
    /// Jacobians are taken at the estimate.
    first: Option<(Vector2<f64>, f64)>,
    reference: bool,
    rejections: u32,
    updates: u32,
}

#[derive(Clone, Debug, Default)]
struct Track {
    frames: u32,
    last_pixel: [f64; 2],
    /// Normalised coordinates at the camera's previous frame.
    last_z: Option<Vector2<f64>>,
    /// The move from the frame before that to the previous one, the
    /// camera's rotation taken out (see `Filter::find_jumps`).
    last_flow: Option<Vector2<f64>>,
    /// What the track saw at each pose clone still in the state (clone id,
    /// normalised coordinates), oldest first: with the current ray, a
    /// triangulation of the depth of a new point.
    at_clones: Vec<(u64, Vector2<f64>)>,
    /// Where the camera was (estimated) when the track began, and the ray
    /// it saw, in the world: not information (the pose is taken as exact)
    /// but a check that a static point explains the whole track, from its
    /// first frame, before a clone may have seen it.
    first_ray: Option<(Vector3<f64>, Vector3<f64>)>,
}

/// A past body pose kept in the state (stochastic cloning): the baseline
/// a new point is triangulated from is then the filter's own estimate of
/// it, correlated with everything else, instead of numbers taken as
/// exact. Taken as exact, every triangulated depth was a fresh, independent
/// measurement of the scale the filter already had, and the filter grew
/// sure of a scale it had only once estimated.
#[derive(Clone, Debug)]
struct PoseClone {
    id: u64,
    stamp_ns: i64,
    r: UnitQuaternion<f64>,
    p: Vector3<f64>,
}

/// Counters of what the filter did and refused.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct FilterStats {
    /// Points whose anchor clone left the state and that were anchored at
    /// its estimate instead.
    pub points_reanchored: u64,
    /// Points whose anchor clone left the state before their depth was
    /// known, and that were anchored at the newest clone instead.
    pub points_moved_to_newer_clone: u64,
    /// IMU samples used.
    pub imu_updates: u64,
    /// Camera frames that updated the state.
    pub camera_updates: u64,
    /// Feature observations used in updates.
    pub features_used: u64,
    /// Observations refused by the 1-point RANSAC and the χ² gate.
    pub features_rejected: u64,
    /// Second updates of a frame, by observations RANSAC refused that pass
    /// the χ² gate once its inliers have corrected the state.
    pub rescue_updates: u64,
    /// Points added to the state.
    pub points_added: u64,
    /// Tracks not taken as points because their rays do not meet (no
    /// static point explains them).
    pub candidates_refused: u64,
    /// Times a track waited for a pose clone to see it (or to see it
    /// long enough ago to show its parallax).
    pub candidates_deferred: u64,
    /// Tracks that entered at the depth prior although a clone gave them
    /// parallax: the triangulated depth was less precise than a depth the
    /// filter takes as known (see `Filter::precise_triangulation`).
    pub triangulations_declined: u64,
    /// Points removed from the state.
    pub points_dropped: u64,
    /// Tracks that jumped between frames (see `Filter::find_jumps`) and
    /// were started over.
    pub tracks_restarted: u64,
    /// Zero-velocity updates made (frames of the first camera found
    /// standing still).
    pub zero_velocity_updates: u64,
    /// Reference points designated after the first three.
    pub reference_handovers: u64,
    /// Inputs refused: IMU or frames older than the filter's time.
    pub late_inputs: u64,
    /// Inputs refused: non-finite values.
    pub invalid_inputs: u64,
    /// Frames of a camera the filter was not configured with.
    pub unknown_camera: u64,
    /// Updates skipped because the innovation covariance was not positive
    /// definite (numerical trouble, should stay zero).
    pub singular_updates: u64,
}

/// What one camera update did, for innovation plots.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CameraUpdateReport {
    /// Observations of points in the state.
    pub observed: usize,
    /// Used in the update.
    pub inliers: usize,
    /// RMS innovation of the inliers before the update, px.
    pub rms_innovation_px: f64,
    /// Mean innovation of the inliers before the update, px (x, y).
    pub mean_innovation_px: [f64; 2],
}

/// The paper's filter. Feed it IMU samples and feature frames in time
/// order; read [`Filter::estimate`] at any time.
#[derive(Clone)]
pub struct Filter {
    cfg: FilterConfig,
    /// Called between the steps of a camera update (see
    /// [`Filter::set_pause`]).
    pause: Option<fn()>,
    initialized: bool,
    stamp_ns: i64,
    r: UnitQuaternion<f64>,
    p: Vector3<f64>,
    v: Vector3<f64>,
    omega: Vector3<f64>,
    ang_acc: Vector3<f64>,
    acc: Vector3<f64>,
    jerk: Vector3<f64>,
    gravity: Vector3<f64>,
    bg: Vector3<f64>,
    ba: Vector3<f64>,
    mounts: Vec<Mount>,
    /// Past body poses, oldest first (between the mountings and the points
    /// in the error state, 6 each: δθ, δp).
    clones: Vec<PoseClone>,
    next_clone_id: u64,
    points: Vec<Point>,
    /// The full covariance. Its core block and the blocks that correlate
    /// the core with the passive states (mountings, points) are stale
    /// while `phi`, `psi`, `beta` hold pending IMU updates (see
    /// [`Filter::flush`]).
    cov: DMatrix<f64>,
    /// The current core covariance.
    pcc: SMatrix<f64, CORE, CORE>,
    /// Pending: `P_cp(now) = Φ · P_cp(stale)`.
    phi: SMatrix<f64, CORE, CORE>,
    /// Pending: `P_pp(now) = P_pp(stale) − P_pc(stale) · Ψ · P_cp(stale)`.
    psi: SMatrix<f64, CORE, CORE>,
    /// Pending: passive correction `δp = P_pc(stale) · β`.
    beta: SVector<f64, CORE>,
    /// IMU steps since the last flush.
    pending: u32,
    /// When the mountings' random walk was last applied.
    last_mount_walk_ns: Option<i64>,
    tracks: HashMap<(u8, u64), Track>,
    last_vision_ns: Option<i64>,
    references_ever: u64,
    rng: u64,
    stats: FilterStats,
    last_imu_innovation: [f64; 6],
    last_camera: CameraUpdateReport,
    priors: Vec<CameraPrior>,
    /// α̂ low-passed over `scale_lowpass_s`: vibration (a multicopter's
    /// rotors shake its IMU by ±0.7 m/s² at rest) moves nothing the
    /// camera could see.
    accel_lowpass: Vector3<f64>,
    /// Running mean of its square over `scale_window_s`, m²/s⁴: the
    /// excitation that makes the scale observable.
    accel_energy: f64,
    /// The jerk density the motion model uses, measured from the
    /// accelerometer.
    jerk_density: JerkDensity,
    /// Whether the body stands still, from the first camera and the IMU.
    stillness: Stillness,
}

/// The error-state transition of one prediction step. It differs from the
/// identity only in a few 3×3 blocks of the core, so it is applied as row
/// operations instead of a matrix product.
struct Transition {
    a: Matrix3<f64>,
    b: Matrix3<f64>,
    c: Matrix3<f64>,
    dt: f64,
}

impl Transition {
    /// `m ← F·m`. Each block reads only rows not yet rewritten.
    fn apply_rows(&self, m: &mut SMatrix<f64, CORE, CORE>) {
        let dt = self.dt;
        let dt2 = dt * dt;
        let dt3 = dt2 * dt;
        let new_th = self.a * m.fixed_rows::<3>(TH)
            + self.b * m.fixed_rows::<3>(OMEGA)
            + self.c * m.fixed_rows::<3>(ANG_ACC);
        let add_p = m.fixed_rows::<3>(VEL) * dt
            + m.fixed_rows::<3>(ACC) * (0.5 * dt2)
            + m.fixed_rows::<3>(JERK) * (dt3 / 6.0);
        let add_v = m.fixed_rows::<3>(ACC) * dt + m.fixed_rows::<3>(JERK) * (0.5 * dt2);
        let add_a = m.fixed_rows::<3>(JERK) * dt;
        let add_w = m.fixed_rows::<3>(ANG_ACC) * dt;
        m.fixed_rows_mut::<3>(TH).copy_from(&new_th);
        m.fixed_rows_mut::<3>(POS).zip_apply(&add_p, |x, y| *x += y);
        m.fixed_rows_mut::<3>(VEL).zip_apply(&add_v, |x, y| *x += y);
        m.fixed_rows_mut::<3>(ACC).zip_apply(&add_a, |x, y| *x += y);
        m.fixed_rows_mut::<3>(OMEGA)
            .zip_apply(&add_w, |x, y| *x += y);
    }
}

/// Nearer than this, a triangulated point is taken for a track that slid.
const MIN_TRIANGULATED_DEPTH_M: f64 = 0.2;

/// A triangulated point's parameters `(y0, ρ)` (y0 the current
/// observation) and their error, `jx · δx[cols] + noise`.
struct TriangulatedPoint {
    rho: f64,
    cols: Vec<usize>,
    jx: SMatrix<f64, 3, 18>,
    noise: Matrix3<f64>,
}

/// What the first and the current ray of a track say about its point.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Triangulation {
    /// Depth along the current ray (its uncertainty comes from the
    /// initialisation Jacobian, see `Filter::add_triangulated_point`).
    Depth(f64),
    /// Too little parallax to say more than the prior.
    NoParallax,
    /// The rays miss each other, or meet behind a camera: no static point
    /// explains the track (a tracker that slid, a spot on the lens).
    Inconsistent,
}

/// The depth along the current ray `z` (camera `world_from_camera`) of the
/// point also seen along `first` (origin, direction in the world), by the
/// midpoint of the two rays; `sigma_n`, the ray noise, sets what counts as
/// parallax and as a miss.
fn triangulate(
    first: (Vector3<f64>, Vector3<f64>),
    world_from_camera: &Isometry3<f64>,
    z: Vector2<f64>,
    sigma_n: f64,
) -> Triangulation {
    let (o1, d1) = first;
    let o2 = world_from_camera.translation.vector;
    let ray = Vector3::new(z.x, z.y, 1.0);
    let d2 = world_from_camera.rotation * ray.normalize();
    let parallax = d1.cross(&d2).norm().atan2(d1.dot(&d2));
    // Below a few pixels of parallax the depth is no better than the prior.
    if parallax < 8.0 * sigma_n {
        return Triangulation::NoParallax;
    }
    // Closest points of the two rays: o1 + s·d1 ≈ o2 + t·d2.
    let w = o1 - o2;
    let b = d1.dot(&d2);
    let den = 1.0 - b * b;
    if den < 1e-12 {
        return Triangulation::NoParallax;
    }
    let t = (d2.dot(&w) - b * d1.dot(&w)) / den;
    let s = (b * d2.dot(&w) - d1.dot(&w)) / den;
    if t <= 0.0 || s <= 0.0 {
        return Triangulation::Inconsistent;
    }
    // The rays' miss distance as an angle seen from the nearer camera: a
    // static point leaves only the ray noise and the drift of the pose
    // estimate over the track's life, well under this.
    let miss = ((o1 + s * d1) - (o2 + t * d2)).norm() / s.min(t);
    if miss > 12.0 * sigma_n {
        return Triangulation::Inconsistent;
    }
    // Range along the normalised ray → depth along the optical axis.
    let depth = t / ray.norm();
    // Parallax without the baseline to make it: the track moved while the
    // camera did not (a tracker sliding while the vehicle stands still).
    // Taken as a point, it would sit centimetres from the lens and pull the
    // velocity after it.
    if depth < MIN_TRIANGULATED_DEPTH_M {
        return Triangulation::Inconsistent;
    }
    Triangulation::Depth(depth)
}

/// Central differences of a function of `N` error-state coordinates.
fn numeric_jacobian<const N: usize>(f: &impl Fn(&[f64; N]) -> Vector3<f64>) -> SMatrix<f64, 3, N> {
    let mut j = SMatrix::<f64, 3, N>::zeros();
    let h = 1e-6;
    for i in 0..N {
        let mut a = [0.0; N];
        let mut b = [0.0; N];
        a[i] = h;
        b[i] = -h;
        j.set_column(i, &((f(&a) - f(&b)) / (2.0 * h)));
    }
    j
}

/// `H·X` for a core measurement Jacobian `H`, which has a dozen non-zero
/// entries in 7 rows: rows of `X` are added only where `H` is not zero.
fn sparse_rows_times<const M: usize>(
    h: &SMatrix<f64, M, CORE>,
    x: &SMatrix<f64, CORE, CORE>,
) -> SMatrix<f64, M, CORE> {
    let mut out = SMatrix::<f64, M, CORE>::zeros();
    for i in 0..M {
        for j in 0..CORE {
            let hij = h[(i, j)];
            if hij != 0.0 {
                for c in 0..CORE {
                    out[(i, c)] += hij * x[(j, c)];
                }
            }
        }
    }
    out
}

/// Re-normalises a quaternion after a product, against rounding drift.
fn renorm(mut q: UnitQuaternion<f64>) -> UnitQuaternion<f64> {
    q.renormalize();
    q
}

fn splitmix(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Filter {
    /// Has `pause` called between the steps of each camera update: the
    /// prediction, the robust update and the point management, a few
    /// hundred µs each. A service on a machine with few cores passes
    /// `std::thread::yield_now`, so that the threads it needs for its
    /// latency (the bus's receive and send) are not queued behind a whole
    /// millisecond-long update on the core it holds. The filter's results
    /// do not depend on it.
    pub fn set_pause(&mut self, pause: fn()) {
        self.pause = Some(pause);
    }

    fn pause(&self) {
        if let Some(p) = self.pause {
            p();
        }
    }

    /// A filter for the given cameras; it initialises itself on the first
    /// IMU sample.
    pub fn new(cfg: FilterConfig, cameras: Vec<CameraPrior>) -> Filter {
        let mounts = cameras
            .iter()
            .map(|c| Mount {
                camera: c.camera,
                r_bc: c.body_from_camera.rotation,
                p_bc: c.body_from_camera.translation.vector,
                intrinsics: c.intrinsics,
                pixel_sigma_px: cfg.pixel_sigma_px,
                translation_free: c.translation_sigma_m <= MOUNT_TRANSLATION_HELD_ABOVE_M,
                release_rad: (MOUNT_LEVER_ARM_RELEASE_M / c.translation_sigma_m.max(1e-6))
                    .min(std::f64::consts::FRAC_PI_2),
                last_rotation: None,
                last_turn_rad: 0.0,
            })
            .collect();
        let rng = cfg.seed ^ 0x5DEE_CE66;
        let jerk_density = JerkDensity::new(
            cfg.jerk_random_walk,
            cfg.jerk_random_walk_max,
            cfg.jerk_roughness_window_s,
            cfg.accel_noise_density,
            cfg.imu_rate_hz,
        );
        let stillness = Stillness::new(StillnessConfig {
            min_window_s: cfg.stillness_window_s,
            min_tracks: cfg.stillness_min_tracks,
            imu_noise_factor: cfg.stillness_imu_noise_factor,
            gyro_sigma: cfg.gyro_noise_density * cfg.imu_rate_hz.sqrt(),
            accel_sigma: cfg.accel_noise_density * cfg.imu_rate_hz.sqrt(),
        });
        Filter {
            cfg,
            pause: None,
            initialized: false,
            stamp_ns: 0,
            r: UnitQuaternion::identity(),
            p: Vector3::zeros(),
            v: Vector3::zeros(),
            omega: Vector3::zeros(),
            ang_acc: Vector3::zeros(),
            acc: Vector3::zeros(),
            jerk: Vector3::zeros(),
            gravity: Vector3::zeros(),
            bg: Vector3::zeros(),
            ba: Vector3::zeros(),
            mounts,
            clones: Vec::new(),
            next_clone_id: 0,
            points: Vec::new(),
            cov: DMatrix::zeros(0, 0),
            pcc: SMatrix::zeros(),
            phi: SMatrix::identity(),
            psi: SMatrix::zeros(),
            beta: SVector::zeros(),
            pending: 0,
            last_mount_walk_ns: None,
            tracks: HashMap::new(),
            last_vision_ns: None,
            references_ever: 0,
            rng,
            stats: FilterStats::default(),
            last_imu_innovation: [0.0; 6],
            last_camera: CameraUpdateReport::default(),
            priors: cameras,
            accel_lowpass: Vector3::zeros(),
            accel_energy: 0.0,
            jerk_density,
            stillness,
        }
    }

    /// Whether the first IMU sample has arrived.
    pub fn is_initialized(&self) -> bool {
        self.initialized
    }

    /// The filter's time, ns.
    pub fn stamp_ns(&self) -> i64 {
        self.stamp_ns
    }

    /// What the filter did so far.
    pub fn stats(&self) -> &FilterStats {
        &self.stats
    }

    /// Innovation of the last IMU update (gyro, accel), in the IMU's units.
    pub fn last_imu_innovation(&self) -> [f64; 6] {
        self.last_imu_innovation
    }

    /// What the last camera update did.
    pub fn last_camera_update(&self) -> &CameraUpdateReport {
        &self.last_camera
    }

    /// Dimension of the error state.
    pub fn dim(&self) -> usize {
        self.cov.nrows()
    }

    /// Number of points in the state.
    pub fn num_points(&self) -> usize {
        self.points.len()
    }

    fn mount_index(&self, k: usize) -> usize {
        CORE + 6 * k
    }

    /// The error-state indices of the body pose (δθ, p) and camera `k`'s
    /// mounting (δφ, p_bc): what a point's observation depends on besides
    /// the point.
    fn pose_mount_columns(&self, k: usize) -> [usize; 12] {
        let mi = self.mount_index(k);
        [
            TH,
            TH + 1,
            TH + 2,
            POS,
            POS + 1,
            POS + 2,
            mi,
            mi + 1,
            mi + 2,
            mi + 3,
            mi + 4,
            mi + 5,
        ]
    }

    fn clone_base(&self) -> usize {
        CORE + 6 * self.mounts.len()
    }

    fn point_base(&self) -> usize {
        self.clone_base() + 6 * self.clones.len()
    }

    fn initialize(&mut self, s: &ImuSample) {
        let cfg = &self.cfg;
        let a = Vector3::from(s.accel_m_s2);
        let (gravity, g_sigma) = match cfg.gravity {
            GravityPrior::FromAccelerometer { sigma_m_s2 } => {
                // At rest the accelerometer reads −Rᵀγ with R = I.
                let n = a.norm();
                let g = if n > 1.0 {
                    -a * (cfg.gravity_norm_m_s2 / n)
                } else {
                    Vector3::new(0.0, 0.0, -cfg.gravity_norm_m_s2)
                };
                (g, sigma_m_s2)
            }
            GravityPrior::Known {
                gravity_world_m_s2,
                sigma_m_s2,
            } => (gravity_world_m_s2, sigma_m_s2),
        };
        self.gravity = gravity;
        self.omega = Vector3::from(s.gyro_rad_s);
        // The accelerometer gives α − γ; with γ as above α starts at what
        // is left over.
        self.acc = self.gravity + a;
        let n = CORE + 6 * self.mounts.len();
        let mut cov = DMatrix::zeros(n, n);
        let mut set = |i: usize, sigma: f64| {
            for d in 0..3 {
                cov[(i + d, i + d)] = sigma * sigma;
            }
        };
        let gyro_sigma = cfg.gyro_noise_density * cfg.imu_rate_hz.sqrt();
        set(VEL, cfg.velocity_sigma_m_s);
        set(OMEGA, cfg.gyro_bias_sigma_rad_s + 3.0 * gyro_sigma);
        set(ANG_ACC, 1.0);
        set(ACC, cfg.accel_sigma_m_s2);
        set(JERK, 1.0);
        set(GRAV, g_sigma);
        set(BG, cfg.gyro_bias_sigma_rad_s);
        set(BA, cfg.accel_bias_sigma_m_s2);
        for (k, prior) in self.priors.iter().enumerate() {
            set(CORE + 6 * k, prior.rotation_sigma_rad);
            set(CORE + 6 * k + 3, prior.translation_sigma_m);
        }
        self.pcc = cov.fixed_view::<CORE, CORE>(0, 0).into_owned();
        self.cov = cov;
        self.stamp_ns = s.stamp_ns;
        self.initialized = true;
    }

    /// Uses one IMU sample. Returns `false` (and counts it) when the sample
    /// is refused: non-finite, or not after the filter's time.
    pub fn process_imu(&mut self, s: &ImuSample) -> bool {
        if !s
            .gyro_rad_s
            .iter()
            .chain(&s.accel_m_s2)
            .all(|x| x.is_finite())
        {
            self.stats.invalid_inputs += 1;
            return false;
        }
        if !self.initialized {
            self.initialize(s);
            self.stats.imu_updates += 1;
            return true;
        }
        if s.stamp_ns <= self.stamp_ns {
            self.stats.late_inputs += 1;
            return false;
        }
        let dt = (s.stamp_ns - self.stamp_ns) as f64 * 1e-9;
        self.predict_to(s.stamp_ns);
        // Rotated by the predicted attitude: its error changes little
        // from one sample to the next, and a second difference drops what
        // is constant or linear in time.
        self.jerk_density
            .push(s.stamp_ns, self.r * Vector3::from(s.accel_m_s2));
        self.imu_update(s);
        self.stillness
            .imu(&Vector3::from(s.gyro_rad_s), &Vector3::from(s.accel_m_s2));
        let ewma = |tau: f64| (dt / tau.max(dt)).min(1.0);
        self.accel_lowpass += ewma(self.cfg.scale_lowpass_s) * (self.acc - self.accel_lowpass);
        let w = ewma(self.cfg.scale_window_s);
        self.accel_energy += w * (self.accel_lowpass.norm_squared() - self.accel_energy);
        self.stats.imu_updates += 1;
        true
    }

    /// Propagates the state to `stamp_ns` with the random-walk model.
    fn predict_to(&mut self, stamp_ns: i64) {
        let dt = (stamp_ns - self.stamp_ns) as f64 * 1e-9;
        if dt <= 0.0 {
            return;
        }
        let dt2 = dt * dt;
        let dt3 = dt2 * dt;
        let phi = self.omega * dt + 0.5 * self.ang_acc * dt2;
        // Error-state transition, applied as row then column operations:
        // F differs from the identity only in a few 3×3 blocks of the core.
        let a = exp(&phi).inverse().to_rotation_matrix().into_inner();
        let jr = right_jacobian(&phi);
        let b = jr * dt;
        let c = jr * (0.5 * dt2);
        let t = Transition { a, b, c, dt };
        // Only the core moves: P_cc ← F·P_cc·Fᵀ (= F·(F·P_cc)ᵀ, P_cc being
        // symmetric) and the pending cross-covariance factor Φ ← F·Φ.
        t.apply_rows(&mut self.pcc);
        self.pcc.transpose_mut();
        t.apply_rows(&mut self.pcc);
        t.apply_rows(&mut self.phi);
        self.pending += 1;
        let p = &mut self.pcc;
        // Process noise: white w-dot and ξ-dot integrated over the step,
        // bias random walks.
        let qw = self.cfg.angular_accel_random_walk.powi(2);
        let qj = self.jerk_density.density().powi(2);
        let qbg = self.cfg.gyro_random_walk.powi(2) * dt;
        let qba = self.cfg.accel_random_walk.powi(2) * dt;
        let qg = self.cfg.gravity_random_walk.powi(2) * dt;
        for d in 0..3 {
            p[(GRAV + d, GRAV + d)] += qg;
            p[(OMEGA + d, OMEGA + d)] += qw * dt3 / 3.0;
            p[(OMEGA + d, ANG_ACC + d)] += qw * dt2 / 2.0;
            p[(ANG_ACC + d, OMEGA + d)] += qw * dt2 / 2.0;
            p[(ANG_ACC + d, ANG_ACC + d)] += qw * dt;
            p[(ACC + d, ACC + d)] += qj * dt3 / 3.0;
            p[(ACC + d, JERK + d)] += qj * dt2 / 2.0;
            p[(JERK + d, ACC + d)] += qj * dt2 / 2.0;
            p[(JERK + d, JERK + d)] += qj * dt;
            p[(BG + d, BG + d)] += qbg;
            p[(BA + d, BA + d)] += qba;
        }
        // Nominal state.
        self.r = renorm(self.r * exp(&phi));
        self.p += self.v * dt + 0.5 * self.acc * dt2 + self.jerk * (dt3 / 6.0);
        self.v += self.acc * dt + 0.5 * self.jerk * dt2;
        self.acc += self.jerk * dt;
        self.omega += self.ang_acc * dt;
        self.stamp_ns = stamp_ns;
    }

    fn imu_update(&mut self, s: &ImuSample) {
        let pred = predict_imu(
            &self.r,
            &self.omega,
            &self.acc,
            &self.gravity,
            &self.bg,
            &self.ba,
        );
        let mut h = SMatrix::<f64, 7, CORE>::zeros();
        let mut r = SVector::<f64, 7>::zeros();
        for d in 0..3 {
            r[d] = s.gyro_rad_s[d] - pred.h[d];
            r[3 + d] = s.accel_m_s2[d] - pred.h[3 + d];
        }
        for d in 0..6 {
            self.last_imu_innovation[d] = r[d];
        }
        h.fixed_view_mut::<3, 3>(0, OMEGA)
            .copy_from(&Matrix3::identity());
        h.fixed_view_mut::<3, 3>(0, BG)
            .copy_from(&Matrix3::identity());
        h.fixed_view_mut::<3, 3>(3, TH)
            .copy_from(&pred.accel_by_theta);
        h.fixed_view_mut::<3, 3>(3, ACC)
            .copy_from(&pred.r_transpose);
        h.fixed_view_mut::<3, 3>(3, GRAV)
            .copy_from(&(-pred.r_transpose));
        h.fixed_view_mut::<3, 3>(3, BA)
            .copy_from(&Matrix3::identity());
        // The norm of gravity rides along as a seventh row: `‖γ‖ = g`.
        // It is linearised afresh at every sample, along the current
        // direction of γ̂; each application with a near-zero variance
        // therefore also pins γ across that direction a little, and as γ̂
        // turns, 200 times a second, the filter grew sure of a gravity
        // direction it had not measured (0.4° off with σ 0.03° on some
        // seeds). A per-sample σ of `gravity_norm_sigma_m_s2` still holds
        // the norm to under a mm/s² within a second.
        let gn = self.gravity.norm().max(1e-9);
        h.fixed_view_mut::<1, 3>(6, GRAV)
            .copy_from(&(self.gravity.transpose() / gn));
        r[6] = self.cfg.gravity_norm_m_s2 - gn;
        let sg = self.cfg.gyro_noise_density.powi(2) * self.cfg.imu_rate_hz;
        let sa = self.cfg.accel_noise_density.powi(2) * self.cfg.imu_rate_hz;
        let sn = self.cfg.gravity_norm_sigma_m_s2.powi(2);
        let noise = SVector::<f64, 7>::from([sg, sg, sg, sa, sa, sa, sn]);
        self.core_update(&h, &r, &noise);
    }

    /// `v = 0`, while the body stands still (see [`crate::stillness`]): a
    /// core measurement, so it costs what an IMU update does.
    fn zero_velocity_update(&mut self) {
        let mut h = SMatrix::<f64, 3, CORE>::zeros();
        h.fixed_view_mut::<3, 3>(0, VEL)
            .copy_from(&Matrix3::identity());
        let r = -self.v;
        let noise = SVector::<f64, 3>::repeat(self.cfg.zero_velocity_sigma_m_s.powi(2));
        if self.core_update(&h, &r, &noise) {
            self.stats.zero_velocity_updates += 1;
        }
    }

    /// Whether the first camera and the IMU found the body standing still
    /// at the last frame.
    pub fn is_still(&self) -> bool {
        self.stillness.is_still()
    }

    /// A Kalman update by measurements of core states only, in the
    /// compressed form: exact, and O(30³) whatever the number of points
    /// (Guivant & Nebot's compressed filter). The passive states — the
    /// mountings and the points, which neither move nor are measured by the
    /// IMU — receive their share of the update at the next [`Filter::flush`].
    fn core_update<const M: usize>(
        &mut self,
        h: &SMatrix<f64, M, CORE>,
        r: &SVector<f64, M>,
        noise: &SVector<f64, M>,
    ) -> bool {
        // P_cc is symmetric: P_cc·Hᵀ = (H·P_cc)ᵀ.
        let pht: SMatrix<f64, CORE, M> = sparse_rows_times(h, &self.pcc).transpose();
        let mut s: SMatrix<f64, M, M> = h * pht;
        for d in 0..M {
            s[(d, d)] += noise[d];
        }
        let Some(chol) = s.cholesky() else {
            self.stats.singular_updates += 1;
            return false;
        };
        let g: SMatrix<f64, M, CORE> = sparse_rows_times(h, &self.phi);
        let sinv_r = chol.solve(r);
        let sinv_g = chol.solve(&g);
        self.beta += g.transpose() * sinv_r;
        self.psi += g.transpose() * sinv_g;
        let k: SMatrix<f64, CORE, M> = chol.solve(&pht.transpose()).transpose();
        self.phi -= k * g;
        self.pcc -= k * pht.transpose();
        self.pcc = (self.pcc + self.pcc.transpose()) * 0.5;
        let dc = k * r;
        self.inject_core(dc.as_slice());
        true
    }

    /// Applies the pending IMU updates to the passive blocks, so that the
    /// full covariance is current. Done once per camera frame.
    fn flush(&mut self) {
        let n = self.dim();
        if self.pending == 0 || n == CORE {
            self.cov
                .fixed_view_mut::<CORE, CORE>(0, 0)
                .copy_from(&self.pcc);
            self.reset_pending();
            return;
        }
        let np = n - CORE;
        let cross_old = self.cov.view((0, CORE), (CORE, np)).into_owned();
        let consider = self.consider_indices();
        let saved = self.consider_block(&consider);
        let psi = DMatrix::from_column_slice(CORE, CORE, self.psi.as_slice());
        let t = psi * &cross_old;
        sub_symmetric_product(&mut self.cov, CORE, &cross_old, &t);
        self.restore(saved);
        let phi = DMatrix::from_column_slice(CORE, CORE, self.phi.as_slice());
        let cross_new = phi * &cross_old;
        self.cov
            .view_mut((0, CORE), (CORE, np))
            .copy_from(&cross_new);
        self.cov
            .view_mut((CORE, 0), (np, CORE))
            .copy_from(&cross_new.transpose());
        self.cov
            .fixed_view_mut::<CORE, CORE>(0, 0)
            .copy_from(&self.pcc);
        let beta = DVector::from_column_slice(self.beta.as_slice());
        let mut dp = cross_old.transpose() * beta;
        for &i in &consider {
            dp[i - CORE] = 0.0;
        }
        self.inject_passive(dp.as_slice());
        self.reset_pending();
    }

    /// The mountings' random walk since the last frame; applied at frame
    /// rate since nothing observes them in between.
    fn mount_random_walk(&mut self, stamp_ns: i64) {
        let last = self.last_mount_walk_ns.replace(stamp_ns);
        let Some(last) = last else { return };
        let dt = (stamp_ns - last) as f64 * 1e-9;
        if dt <= 0.0 {
            return;
        }
        let qr = self.cfg.mount_rotation_random_walk.powi(2) * dt;
        let qt = self.cfg.mount_translation_random_walk.powi(2) * dt;
        for k in 0..self.mounts.len() {
            let i = self.mount_index(k);
            for d in 0..3 {
                self.cov[(i + d, i + d)] += qr;
                self.cov[(i + 3 + d, i + 3 + d)] += qt;
            }
        }
    }

    fn reset_pending(&mut self) {
        self.phi = SMatrix::identity();
        self.psi = SMatrix::zeros();
        self.beta = SVector::zeros();
        self.pending = 0;
    }

    /// The current covariance of two passive states (indices into the full
    /// state), pending IMU updates included, without flushing.
    fn passive_cov(&self, a: usize, b: usize) -> f64 {
        let ca = self.cov.fixed_view::<CORE, 1>(0, a);
        let cb = self.cov.fixed_view::<CORE, 1>(0, b);
        self.cov[(a, b)] - (ca.transpose() * self.psi * cb)[(0, 0)]
    }

    /// The current covariance of core state `c` with passive state `a`.
    fn core_passive_cov(&self, c: usize, a: usize) -> f64 {
        (self.phi.row(c) * self.cov.fixed_view::<CORE, 1>(0, a))[(0, 0)]
    }

    /// The pending correction of passive state `a`.
    fn passive_pending(&self, a: usize) -> f64 {
        (self.cov.fixed_view::<CORE, 1>(0, a).transpose() * self.beta)[(0, 0)]
    }

    /// Indices of the consider states (reference points' `y0`, mounting
    /// translations not yet released).
    fn consider_indices(&self) -> Vec<usize> {
        let base = self.point_base();
        let mut out = Vec::new();
        for (k, m) in self.mounts.iter().enumerate() {
            if !m.translation_free {
                let mi = self.mount_index(k);
                out.extend(mi + 3..mi + 6);
            }
        }
        for (i, pt) in self.points.iter().enumerate() {
            if pt.reference {
                out.push(base + 3 * i);
                out.push(base + 3 * i + 1);
            }
        }
        out
    }

    /// The covariance among the consider states, to be put back after an
    /// update: the Schmidt filter leaves it as it was.
    fn consider_block(&self, consider: &[usize]) -> Vec<(usize, usize, f64)> {
        consider
            .iter()
            .flat_map(|&i| consider.iter().map(move |&j| (i, j)))
            .map(|(i, j)| (i, j, self.cov[(i, j)]))
            .collect()
    }

    fn restore(&mut self, saved: Vec<(usize, usize, f64)>) {
        for (i, j, x) in saved {
            self.cov[(i, j)] = x;
        }
    }

    /// The covariance update from `H·P` (m×n) and the Cholesky factor of
    /// `S` (m×m), `P ← P − P·Hᵀ·S⁻¹·H·P`, with the Schmidt treatment of
    /// consider states: their own block of the covariance is left as is
    /// (and they get no correction), which is what keeps the filter
    /// consistent while they are frozen. Needs a flushed filter
    /// ([`Filter::flush`]).
    fn apply_covariance_update(&mut self, hp: &DMatrix<f64>, chol: &Cholesky<f64, Dyn>) -> bool {
        debug_assert_eq!(self.pending, 0);
        // `W = L⁻¹·H·P`, so that `P·Hᵀ·S⁻¹·H·P = Wᵀ·W`.
        let Some(w) = lower_solve(&chol.l(), hp) else {
            self.stats.singular_updates += 1;
            return false;
        };
        let consider = self.consider_indices();
        let saved = self.consider_block(&consider);
        sub_symmetric_product(&mut self.cov, 0, &w, &w);
        self.restore(saved);
        true
    }

    fn inject(&mut self, dx: &DVector<f64>) {
        self.inject_core(&dx.as_slice()[..CORE]);
        self.inject_passive(&dx.as_slice()[CORE..]);
    }

    fn inject_core(&mut self, dx: &[f64]) {
        let v3 = |i: usize| Vector3::new(dx[i], dx[i + 1], dx[i + 2]);
        self.r = renorm(self.r * exp(&v3(TH)));
        self.p += v3(POS);
        self.v += v3(VEL);
        self.omega += v3(OMEGA);
        self.ang_acc += v3(ANG_ACC);
        self.acc += v3(ACC);
        self.jerk += v3(JERK);
        self.gravity += v3(GRAV);
        self.bg += v3(BG);
        self.ba += v3(BA);
    }

    /// `dx` indexed from the first passive state.
    fn inject_passive(&mut self, dx: &[f64]) {
        let v3 = |i: usize| Vector3::new(dx[i], dx[i + 1], dx[i + 2]);
        for (k, m) in self.mounts.iter_mut().enumerate() {
            let i = 6 * k;
            m.r_bc = renorm(m.r_bc * exp(&v3(i)));
            m.p_bc += v3(i + 3);
        }
        let cb = 6 * self.mounts.len();
        for (i, c) in self.clones.iter_mut().enumerate() {
            let j = cb + 6 * i;
            c.r = renorm(c.r * exp(&v3(j)));
            c.p += v3(j + 3);
        }
        let base = cb + 6 * self.clones.len();
        for (i, pt) in self.points.iter_mut().enumerate() {
            let j = base + 3 * i;
            pt.y0 += Vector2::new(dx[j], dx[j + 1]);
            pt.rho += dx[j + 2];
        }
    }

    fn predict_obs(&self, pt: &Point, k: usize) -> Option<PointPrediction> {
        let m = &self.mounts[k];
        let (anchor, _) = self.anchor_of(pt);
        predict_point(&self.r, &self.p, &m.r_bc, &m.p_bc, &anchor, &pt.y0, pt.rho)
    }

    /// A point's anchor body pose, and the index of its clone when it is
    /// one.
    fn anchor_of(&self, pt: &Point) -> (Isometry3<f64>, Option<usize>) {
        match pt
            .anchor_clone
            .and_then(|id| self.clones.iter().position(|c| c.id == id))
        {
            Some(ci) => {
                let c = &self.clones[ci];
                (
                    Isometry3::from_parts(Translation3::from(c.p), c.r),
                    Some(ci),
                )
            }
            None => (pt.world_from_anchor_body, None),
        }
    }

    /// A point's world position at the estimate.
    fn point_world_of(&self, pt: &Point) -> Option<Vector3<f64>> {
        let m = self.mounts.iter().find(|m| m.camera == pt.camera)?;
        let (anchor, _) = self.anchor_of(pt);
        Some(point_world(&anchor, &m.r_bc, &m.p_bc, &pt.y0, pt.rho))
    }

    /// Uses one frame of features. Frames must come in time order with the
    /// IMU; a frame older than the filter's time is refused and counted.
    pub fn process_frame(&mut self, frame: &FeatureFrame) -> bool {
        if !self.initialized {
            self.stats.late_inputs += 1;
            return false;
        }
        let Some(k) = self.mounts.iter().position(|m| m.camera == frame.camera) else {
            self.stats.unknown_camera += 1;
            return false;
        };
        if frame.stamp_ns < self.stamp_ns {
            self.stats.late_inputs += 1;
            return false;
        }
        if frame
            .features
            .iter()
            .any(|f| !f.normalized.iter().chain(&f.pixel).all(|x| x.is_finite()))
        {
            self.stats.invalid_inputs += 1;
            return false;
        }
        self.predict_to(frame.stamp_ns);
        if k == 0 {
            let feats: Vec<(u64, Vector2<f64>)> = frame
                .features
                .iter()
                .map(|f| (f.track_id, Vector2::new(f.normalized[0], f.normalized[1])))
                .collect();
            let still = self
                .stillness
                .frame(frame.stamp_ns, &feats, self.mounts[0].sigma_n());
            if still && self.cfg.zero_velocity_updates {
                self.zero_velocity_update();
            }
        }
        self.flush();
        self.pause();
        self.mount_random_walk(frame.stamp_ns);
        // R(0) = I: the body's rotation angle is how far it has turned.
        let turned = self.r.angle();
        for m in &mut self.mounts {
            if turned >= m.release_rad {
                m.translation_free = true;
            }
        }
        let clone_id = self.maybe_clone();
        // Track ages.
        let cam = frame.camera;
        let mut seen: HashMap<u64, [f64; 2]> = HashMap::with_capacity(frame.features.len());
        let world_from_camera = self.world_from_camera(k, &[0.0; 12]);
        let flows = self.find_jumps(k, frame);
        if let Some(prev) = self.mounts[k].last_rotation {
            self.mounts[k].last_turn_rad = (self.r.inverse() * prev).angle();
        }
        let jumped: std::collections::HashSet<u64> =
            flows.iter().filter(|f| f.2).map(|f| f.0).collect();
        let flow: HashMap<u64, Vector2<f64>> = flows.iter().map(|f| (f.0, f.1)).collect();
        for f in &frame.features {
            seen.insert(f.track_id, f.normalized);
            let t = self.tracks.entry((cam, f.track_id)).or_default();
            if jumped.contains(&f.track_id) {
                // From here on it is another point: the track starts over,
                // with no move to compare the next one with.
                *t = Track::default();
                self.stats.tracks_restarted += 1;
            } else {
                t.last_flow = flow.get(&f.track_id).copied();
            }
            t.frames += 1;
            t.last_pixel = f.pixel;
            t.last_z = Some(Vector2::new(f.normalized[0], f.normalized[1]));
            if t.first_ray.is_none() {
                let ray = world_from_camera.rotation
                    * Vector3::new(f.normalized[0], f.normalized[1], 1.0).normalize();
                t.first_ray = Some((world_from_camera.translation.vector, ray));
            }
            if let Some(id) = clone_id {
                t.at_clones
                    .push((id, Vector2::new(f.normalized[0], f.normalized[1])));
            }
        }
        self.tracks
            .retain(|(c, id), _| *c != cam || seen.contains_key(id));

        let max_rej = self.cfg.max_consecutive_rejections;
        for p in self.points.iter_mut() {
            if p.camera == cam && jumped.contains(&p.track_id) {
                p.rejections = max_rej;
            }
        }
        let report = if jumped.is_empty() {
            self.camera_update(k, &seen)
        } else {
            let kept: HashMap<u64, [f64; 2]> = seen
                .iter()
                .filter(|(id, _)| !jumped.contains(id))
                .map(|(id, z)| (*id, *z))
                .collect();
            self.camera_update(k, &kept)
        };
        self.pause();
        if report.inliers > 0 {
            self.stats.camera_updates += 1;
            self.last_vision_ns = Some(frame.stamp_ns);
        }
        self.last_camera = report;
        // After the update: the next frame's turn is then the IMU's alone.
        self.mounts[k].last_rotation = Some(self.r);
        self.manage_points(k, &seen);
        self.pause();
        debug_assert!(
            self.cov == self.cov.transpose(),
            "the covariance lost its symmetry"
        );
        true
    }

    /// Each track's move since the camera's previous frame with the
    /// camera's rotation taken out (the filter's estimate, good to a
    /// fraction of a pixel over one frame), and whether it jumped: a
    /// tracker that let go of its point and caught a neighbour, the
    /// commonest gross outlier, and one a point in the state can absorb
    /// for a while (after the jump it follows a real point, from the wrong
    /// history). What is left of a static point's move is parallax, which
    /// changes from one frame to the next only as fast as the motion and
    /// the depth do (at 3 m/s² and 1 m, 3 px; more where the parallax
    /// itself is large); a jump changes it at once by the distance to the
    /// neighbour. The comparison is with the track's
    /// own last move, not with the other tracks', whose parallax differs
    /// with depth (tenfold across a corridor).
    fn find_jumps(&self, k: usize, frame: &FeatureFrame) -> Vec<(u64, Vector2<f64>, bool)> {
        let Some(prev) = self.mounts[k].last_rotation else {
            return Vec::new();
        };
        let cam = self.mounts[k].camera;
        // The body's turn seen from the camera, both ends through the
        // mounting as it is estimated now: a mounting estimate that moved
        // between the frames (as it does while the calibration converges)
        // is not a turn of the camera.
        let r_bc = self.mounts[k].r_bc;
        let turn = r_bc.inverse() * (self.r.inverse() * prev) * r_bc;
        // Taking the rotation out is only as good as the mounting's: with
        // the mounting off by δ, a turn by θ leaves up to about δ·θ in the
        // flow. While the calibration converges that is many pixels, and
        // the test all but stands aside.
        let mi = self.mount_index(k);
        let mount_sigma = (0..3)
            .map(|d| self.cov[(mi + d, mi + d)])
            .fold(0.0, f64::max)
            .sqrt();
        let derotation = 3.0 * mount_sigma * (turn.angle() + self.mounts[k].last_turn_rad);
        let bound = JUMP_SIGMAS * self.mounts[k].sigma_n() + derotation;
        frame
            .features
            .iter()
            .filter_map(|f| {
                let t = self.tracks.get(&(cam, f.track_id))?;
                let z0 = t.last_z?;
                let q = turn * Vector3::new(z0.x, z0.y, 1.0);
                if q.z <= 1e-6 {
                    return None;
                }
                let d = Vector2::new(f.normalized[0] - q.x / q.z, f.normalized[1] - q.y / q.z);
                let jumped = t
                    .last_flow
                    .is_some_and(|l| (d - l).norm() > bound + JUMP_FLOW_FRACTION * l.norm());
                Some((f.track_id, d, jumped))
            })
            .collect()
    }

    /// The prediction of point `i`'s observation in camera `k` at the
    /// nominal state moved by `dx` (error-state coordinates; `None` = at
    /// the nominal state).
    fn observe(
        &self,
        k: usize,
        i: usize,
        z: Vector2<f64>,
        dx: Option<&DVector<f64>>,
    ) -> Option<Obs> {
        let pt = &self.points[i];
        let m = &self.mounts[k];
        let base = self.point_base();
        let mi = self.mount_index(k);
        let j = base + 3 * i;
        // Where the observation is linearised: the estimate, or an iterate.
        let (mut anchor, anchor_clone) = self.anchor_of(pt);
        let ab = anchor_clone.map(|ci| self.clone_base() + 6 * ci);
        let (r, p, r_bc, p_bc, y0, rho) = match dx {
            None => (self.r, self.p, m.r_bc, m.p_bc, pt.y0, pt.rho),
            Some(d) => {
                let v3 = |j: usize| Vector3::new(d[j], d[j + 1], d[j + 2]);
                if let Some(a) = ab {
                    anchor = Isometry3::from_parts(
                        Translation3::from(anchor.translation.vector + v3(a + 3)),
                        anchor.rotation * exp(&v3(a)),
                    );
                }
                (
                    self.r * exp(&v3(TH)),
                    self.p + v3(POS),
                    m.r_bc * exp(&v3(mi)),
                    m.p_bc + v3(mi + 3),
                    pt.y0 + Vector2::new(d[j], d[j + 1]),
                    pt.rho + d[j + 2],
                )
            }
        };
        let mut pred = predict_point(&r, &p, &r_bc, &p_bc, &anchor, &y0, rho)?;
        if let Some((y0_first, rho_first)) = pt.first {
            (pred.by_theta, pred.by_point) = first_estimate_blocks(
                &r,
                &p,
                &pred.by_position,
                &pt.world_from_anchor_body,
                &r_bc,
                &p_bc,
                &y0_first,
                rho_first,
            );
        }
        let mut cols = [0; OBS_COLS];
        cols[..12].copy_from_slice(&self.pose_mount_columns(k));
        cols[12..15].copy_from_slice(&[j, j + 1, j + 2]);
        // A fixed anchor leaves the last six columns at zero (any index).
        if let Some(a) = ab {
            for (c, col) in cols[15..].iter_mut().enumerate() {
                *col = a + c;
            }
        }
        let h = obs_rows(&pred, ab.is_some());
        let mut innovation = z - pred.h;
        let mut extra = Matrix2::zeros();
        let var_rho = self.cov[(j + 2, j + 2)];
        if self.cfg.depth_second_order
            && pt.first.is_none()
            && var_rho > self.cfg.first_estimate_log_depth_sigma.powi(2)
        {
            // The Gaussian second-order terms of the depth. The
            // projection depends on the baseline times the inverse depth:
            // near zero estimated baseline, and while both are uncertain,
            // the linearisation finds depth information that is not there
            // (at a start from rest, with the velocity known to 1 m/s,
            // a few frames took 45 points' log-depth σ from 1 to 0.3, at
            // the default depth half the true one, and the filter then
            // halved the speed it measured). Expanding to second order in
            // the log-depth adds, for the rows a, b of this observation,
            // `σ²_ρ·mₐᵀPm_b + (mₐᵀP·ρ)(m_bᵀP·ρ) + ½h″ₐh″_bσ⁴_ρ` to `S`
            // (mₐ the mixed derivatives of row a by ρ and the other
            // columns, h″ₐ its second derivative by ρ), and
            // `mₐᵀP·ρ + ½h″ₐσ²_ρ` to the predicted measurement.
            const EPS: f64 = 1e-3;
            let at = |rho: f64| predict_point(&r, &p, &r_bc, &p_bc, &anchor, &y0, rho);
            if let (Some(up), Some(down)) = (at(rho + EPS), at(rho - EPS)) {
                let hu = obs_rows(&up, ab.is_some());
                let hd = obs_rows(&down, ab.is_some());
                let used = if ab.is_some() {
                    OBS_COLS
                } else {
                    OBS_COLS_NO_CLONE
                };
                let mut mp_rho = [0.0; 2];
                let mut m = [[0.0; OBS_COLS]; 2];
                for row in 0..2 {
                    for c in 0..used {
                        if c != OBS_RHO {
                            m[row][c] = (hu[row][c] - hd[row][c]) / (2.0 * EPS);
                        }
                    }
                    mp_rho[row] = (0..used)
                        .map(|c| m[row][c] * self.cov[(cols[c], j + 2)])
                        .sum();
                }
                let h2 = (up.h - 2.0 * pred.h + down.h) / (EPS * EPS);
                let mut pm = [[0.0; OBS_COLS]; 2];
                for row in 0..2 {
                    for a in 0..used {
                        pm[row][a] = (0..used)
                            .map(|c| self.cov[(cols[a], cols[c])] * m[row][c])
                            .sum();
                    }
                }
                for a in 0..2 {
                    for b in 0..2 {
                        let mpm: f64 = (0..used).map(|c| m[a][c] * pm[b][c]).sum();
                        extra[(a, b)] = var_rho * mpm
                            + mp_rho[a] * mp_rho[b]
                            + 0.5 * h2[a] * h2[b] * var_rho * var_rho;
                    }
                    innovation[a] -= mp_rho[a] + 0.5 * h2[a] * var_rho;
                }
            }
        }
        Some(Obs {
            point: i,
            z,
            r: innovation,
            cols,
            h,
            extra,
            noise: self.mounts[k].noise_at(&z),
        })
    }

    /// `P·Hᵀ` (n×2m) of m observations of one camera. Their first 12
    /// columns (the pose and the camera's mounting) are common, so that
    /// part is one `gemm`; each point's own 3 (9 with its anchor clone)
    /// columns are added by axpy.
    fn pht_matrix(&self, obs: &[Obs]) -> DMatrix<f64> {
        let n = self.dim();
        let m = 2 * obs.len();
        let mut out = DMatrix::zeros(n, m);
        let Some(first) = obs.first() else {
            return out;
        };
        let shared = &first.cols[..12];
        debug_assert!(obs.iter().all(|o| o.cols[..12] == *shared));
        let h_shared = DMatrix::from_fn(12, m, |c, a| obs[a / 2].h[a % 2][c]);
        out.gemm(1.0, &self.cov.select_columns(shared), &h_shared, 0.0);
        let cov = self.cov.as_slice();
        let dst = out.as_mut_slice();
        for (j, o) in obs.iter().enumerate() {
            for row in 0..2 {
                let d = &mut dst[(2 * j + row) * n..(2 * j + row + 1) * n];
                for (&c, &h) in o.cols[12..].iter().zip(o.h[row][12..].iter()) {
                    if h != 0.0 {
                        // Column c of the symmetric P is its row c.
                        for (x, p) in d.iter_mut().zip(&cov[c * n..(c + 1) * n]) {
                            *x += h * p;
                        }
                    }
                }
            }
        }
        out
    }

    /// `S = H·P·Hᵀ + R` from `H·P` (m×n), `R` the observations' noise
    /// and second-order blocks. Row a of `S` sums the
    /// columns of `H·P` at observation a's columns, which are contiguous.
    fn innovation_covariance(obs: &[Obs], hp: &DMatrix<f64>) -> DMatrix<f64> {
        let m = 2 * obs.len();
        let src = hp.as_slice();
        let mut s = DMatrix::zeros(m, m);
        let dst = s.as_mut_slice();
        for (j, o) in obs.iter().enumerate() {
            for row in 0..2 {
                let a = 2 * j + row;
                // S is symmetric: its row a is its column a, and only its
                // part down to this observation's diagonal block is
                // summed; the rest is mirrored below.
                let end = 2 * j + 2;
                let d = &mut dst[a * m..a * m + end];
                for (&c, &h) in o.cols.iter().zip(o.h[row].iter()) {
                    if h != 0.0 {
                        for (x, p) in d.iter_mut().zip(&src[c * m..c * m + end]) {
                            *x += h * p;
                        }
                    }
                }
                let add = o.extra + o.noise;
                d[2 * j] += add[(row, 0)];
                d[2 * j + 1] += add[(row, 1)];
            }
        }
        // Exactly symmetric for the Cholesky factorisation: each diagonal
        // block's two off-diagonal entries were both summed, every other
        // entry once.
        for j in 0..obs.len() {
            let (a, b) = (2 * j, 2 * j + 1);
            let mean = 0.5 * (s[(a, b)] + s[(b, a)]);
            s[(a, b)] = mean;
            s[(b, a)] = mean;
        }
        for col in 0..m {
            for row in (col + 1)..m {
                s[(row, col)] = s[(col, row)];
            }
        }
        s
    }

    /// `H·x` of one observation for a state-sized vector or matrix column.
    fn h_dot(o: &Obs, row: usize, x: impl Fn(usize) -> f64) -> f64 {
        o.cols
            .iter()
            .zip(o.h[row].iter())
            .map(|(c, h)| h * x(*c))
            .sum()
    }

    /// Observations linearised together: their `P·Hᵀ` (n×2m), its
    /// transpose `H·P` and their innovation covariance `S` (2m×2m).
    fn linearise(&self, obs: Vec<Obs>) -> Linearised {
        let pht = self.pht_matrix(&obs);
        let hp = pht.transpose();
        let s = Self::innovation_covariance(&obs, &hp);
        Linearised { obs, pht, hp, s }
    }

    fn camera_update(&mut self, k: usize, seen: &HashMap<u64, [f64; 2]>) -> CameraUpdateReport {
        let cam = self.mounts[k].camera;
        let obs: Vec<Obs> = (0..self.points.len())
            .filter(|&i| self.points[i].camera == cam)
            .filter_map(|i| {
                let z = seen.get(&self.points[i].track_id)?;
                self.observe(k, i, Vector2::new(z[0], z[1]), None)
            })
            .collect();
        let mut report = CameraUpdateReport {
            observed: obs.len(),
            ..Default::default()
        };
        if obs.is_empty() {
            return report;
        }
        // One `S` of all the observations: its diagonal blocks are each
        // one's own, for the gates, and its off-diagonal blocks
        // `H_i·P·H_jᵀ` give RANSAC each hypothesis's prediction of every
        // other observation, and then the update its `S`, without another
        // pass over `P·Hᵀ`.
        let all = self.linearise(obs);
        let obs = all.obs.clone();
        let obs = &obs;
        let s_all = &all.s;
        let block = |i: usize, j: usize| -> Matrix2<f64> {
            s_all.fixed_view::<2, 2>(2 * i, 2 * j).into_owned()
        };
        // Its χ² (infinite when `S` is singular).
        let chi2_of = |lin: &Linearised, j: usize| -> f64 {
            let o = &lin.obs[j];
            lin.s
                .fixed_view::<2, 2>(2 * j, 2 * j)
                .into_owned()
                .try_inverse()
                .map_or(f64::INFINITY, |si| (o.r.transpose() * si * o.r)[(0, 0)])
        };
        // A loose individual gate (×4 the χ² gate: RANSAC decides, this
        // only removes the absurd), then 1-point RANSAC among the survivors.
        let gated: Vec<usize> = (0..obs.len())
            .filter(|&i| chi2_of(&all, i) < 4.0 * self.cfg.chi2_gate)
            .collect();
        // The threshold is in raw pixels: in normalised coordinates it is
        // the residual's Mahalanobis distance under the pixel noise.
        let thr2 = (self.cfg.ransac_threshold_px / self.cfg.pixel_sigma_px).powi(2);
        let noise_inv: Vec<Matrix2<f64>> = obs
            .iter()
            .map(|o| o.noise.try_inverse().unwrap_or_else(Matrix2::zeros))
            .collect();
        let mut best: Vec<usize> = Vec::new();
        let hyps = self.cfg.ransac_hypotheses.min(gated.len());
        for hyp in 0..hyps {
            let pick = if hyps == gated.len() {
                gated[hyp]
            } else {
                gated[(splitmix(&mut self.rng) % gated.len() as u64) as usize]
            };
            let o = &obs[pick];
            let Some(si) = block(pick, pick).try_inverse() else {
                continue;
            };
            // After updating with this one observation, observation i's
            // residual is `r_i − H_i·P·H_pickᵀ·S_pick⁻¹·r_pick`; `S`'s
            // diagonal block holds the noise as well, which is not part of
            // `H·P·Hᵀ`.
            let g = si * o.r;
            let inl: Vec<usize> = gated
                .iter()
                .copied()
                .filter(|&i| {
                    let mut hph = block(i, pick);
                    if i == pick {
                        hph -= o.noise + o.extra;
                    }
                    let e = obs[i].r - hph * g;
                    (e.transpose() * noise_inv[i] * e)[(0, 0)] < thr2
                })
                .collect();
            if inl.len() > best.len() {
                best = inl;
            }
        }
        // RANSAC's threshold is in pixels, whatever the point's own
        // uncertainty; a track that follows a neighbour of its point fits
        // the consensus within it, and on a well-known point is still many
        // σ off. Young points get the χ² gate as well, and those that fail
        // it their second chance below, against the corrected state (see
        // `inlier_gate_below_updates` for why old ones do not). The gate
        // is relative to the consensus: when its median χ² is above the
        // 1.39 of 2 dof, the state is off for every track alike, and the
        // gate widens by as much, so that it never refuses the consensus
        // itself.
        let chi2: Vec<f64> = best.iter().map(|&i| chi2_of(&all, i)).collect();
        let mut sorted = chi2.clone();
        sorted.sort_by(f64::total_cmp);
        const CHI2_2DOF_MEDIAN: f64 = 1.386;
        let spread = sorted
            .get(sorted.len() / 2)
            .map_or(1.0, |m| (m / CHI2_2DOF_MEDIAN).max(1.0));
        let gate = self.cfg.inlier_chi2_gate * spread;
        let young = self.cfg.inlier_gate_below_updates;
        best = best
            .iter()
            .zip(&chi2)
            .filter(|&(&i, &c)| c < gate || self.points[obs[i].point].updates >= young)
            .map(|(&i, _)| i)
            .collect();
        let mut accepted = vec![false; obs.len()];
        let mut innovations: Vec<Vector2<f64>> = Vec::new();
        if !best.is_empty() {
            for &i in &best {
                accepted[i] = true;
                innovations.push(obs[i].r);
            }
            // The first linearisation is the one RANSAC used: the same
            // estimate, so the same Jacobians, `P·Hᵀ` columns and `S`
            // (all of it, not a copy, when the consensus is everyone).
            let first = if best.len() == obs.len() {
                all
            } else {
                all.subset(&best)
            };
            self.iterated_update(k, first);
            // Second chance for the rest, against the corrected state.
            let again: Vec<(usize, Obs)> = obs
                .iter()
                .enumerate()
                .filter(|(i, _)| !accepted[*i])
                .filter_map(|(i, o)| Some((i, self.observe(k, o.point, o.z, None)?)))
                .collect();
            if !again.is_empty() {
                let (idx, again_obs): (Vec<usize>, Vec<Obs>) = again.into_iter().unzip();
                let again = self.linearise(again_obs);
                let rescue: Vec<usize> = (0..idx.len())
                    .filter(|&j| chi2_of(&again, j) < self.cfg.chi2_gate)
                    .collect();
                for &j in &rescue {
                    accepted[idx[j]] = true;
                    innovations.push(obs[idx[j]].r);
                }
                if !rescue.is_empty() {
                    self.stats.rescue_updates += 1;
                    self.iterated_update(k, again.subset(&rescue));
                }
            }
        }
        let base = self.point_base();
        let freeze_below = self.cfg.first_estimate_log_depth_sigma.powi(2);
        for (i, o) in obs.iter().enumerate() {
            let rho_var = self.cov[(base + 3 * o.point + 2, base + 3 * o.point + 2)];
            let pt = &mut self.points[o.point];
            if accepted[i] {
                pt.rejections = 0;
                pt.updates += 1;
                if pt.first.is_none() && pt.anchor_clone.is_none() && rho_var <= freeze_below {
                    pt.first = Some((pt.y0, pt.rho));
                }
            } else {
                pt.rejections += 1;
                self.stats.features_rejected += 1;
            }
        }
        let used = innovations.len();
        self.stats.features_used += used as u64;
        if used > 0 {
            let f = self.priors[k].intrinsics.fx;
            let nf = used as f64;
            report.inliers = used;
            report.rms_innovation_px =
                (innovations.iter().map(|r| r.norm_squared()).sum::<f64>() / nf).sqrt() * f;
            let mean: Vector2<f64> = innovations.iter().sum::<Vector2<f64>>() / nf;
            report.mean_innovation_px = [mean.x * f, mean.y * f];
        }
        report
    }

    /// An iterated EKF update by a set of observations, linearised first
    /// at the estimate (`obs` and their `P·Hᵀ`, n×2m): the mean is
    /// re-linearised until it settles, the covariance is updated once with
    /// the last Jacobian. New points start with a depth known only to a
    /// factor of a few, and a single linearisation there makes the filter
    /// over-confident.
    fn iterated_update(&mut self, k: usize, first: Linearised) {
        let n = self.dim();
        let consider = self.consider_indices();
        let set: Vec<(usize, Vector2<f64>)> = first.obs.iter().map(|o| (o.point, o.z)).collect();
        let mut dx = DVector::zeros(n);
        let mut lin = Some(first);
        let mut last: Option<(DMatrix<f64>, Cholesky<f64, Dyn>)> = None;
        for _ in 0..self.cfg.update_iterations.max(1) {
            let Linearised { obs, pht, hp, s } = match lin.take() {
                Some(first) => first,
                None => {
                    let obs: Vec<Obs> = set
                        .iter()
                        .filter_map(|(i, z)| self.observe(k, *i, *z, Some(&dx)))
                        .collect();
                    if obs.len() != set.len() {
                        // A point went behind the camera at this iterate:
                        // keep the previous linearisation.
                        break;
                    }
                    self.linearise(obs)
                }
            };
            // Innovation about the prior: z − h(x_i) − H_i·(x̂ − x_i).
            let mut r = DVector::zeros(2 * obs.len());
            for (j, o) in obs.iter().enumerate() {
                r[2 * j] = o.r.x + Self::h_dot(o, 0, |c| dx[c]);
                r[2 * j + 1] = o.r.y + Self::h_dot(o, 1, |c| dx[c]);
            }
            let Some(chol) = s.cholesky() else {
                break;
            };
            let mut next = &pht * chol.solve(&r);
            for &i in &consider {
                next[i] = 0.0;
            }
            let change = (&next - &dx).amax();
            dx = next;
            last = Some((hp, chol));
            if change < 1e-9 {
                break;
            }
        }
        let Some((hp, chol)) = last else {
            self.stats.singular_updates += 1;
            return;
        };
        self.apply_covariance_update(&hp, &chol);
        self.inject(&dx);
        self.pcc = self.cov.fixed_view::<CORE, CORE>(0, 0).into_owned();
    }

    /// Drops points whose tracks ended or that keep failing, hands the
    /// reference role over when needed, and adds new points.
    fn manage_points(&mut self, k: usize, seen: &HashMap<u64, [f64; 2]>) {
        let cam = self.mounts[k].camera;
        let max_rej = self.cfg.max_consecutive_rejections;
        let drop: Vec<usize> = self
            .points
            .iter()
            .enumerate()
            .filter(|(_, p)| {
                p.camera == cam && (!seen.contains_key(&p.track_id) || p.rejections >= max_rej)
            })
            .map(|(i, _)| i)
            .collect();
        if !drop.is_empty() {
            self.remove_points(&drop);
        }
        self.choose_references();
        self.add_points(k, seen);
    }

    /// Marginalises states out: their rows and columns go.
    fn remove_states(&mut self, gone: impl Iterator<Item = usize>) {
        let n = self.dim();
        let mut keep_state = vec![true; n];
        for i in gone {
            keep_state[i] = false;
        }
        let keep: Vec<usize> = (0..n).filter(|&i| keep_state[i]).collect();
        let m = keep.len();
        let old = &self.cov;
        self.cov = DMatrix::from_fn(m, m, |i, j| old[(keep[i], keep[j])]);
    }

    /// Every `clone_interval_s`, a copy of the body pose joins the state
    /// (the oldest beyond `clone_window` leaves). Returns the id of the
    /// clone taken at this instant, if any (a second camera's frame of the
    /// same instant shares it). Needs a flushed filter.
    fn maybe_clone(&mut self) -> Option<u64> {
        debug_assert_eq!(self.pending, 0);
        if self.cfg.clone_window == 0 {
            return None;
        }
        if let Some(last) = self.clones.last() {
            if last.stamp_ns == self.stamp_ns {
                return Some(last.id);
            }
            let age = (self.stamp_ns - last.stamp_ns) as f64 * 1e-9;
            if age < self.cfg.clone_interval_s {
                return None;
            }
        }
        if self.clones.len() >= self.cfg.clone_window {
            let gone = self.clones[0].id;
            self.reanchor(0);
            let cb = self.clone_base();
            self.remove_states(cb..cb + 6);
            self.clones.remove(0);
            for t in self.tracks.values_mut() {
                t.at_clones.retain(|(id, _)| *id != gone);
            }
        }
        // The new clone's error is the pose's: its rows and columns are
        // copies of (δθ, δp), inserted before the points.
        let n = self.dim();
        let at = self.point_base();
        let pose = [TH, TH + 1, TH + 2, POS, POS + 1, POS + 2];
        let from = |i: usize| match i {
            i if i < at => i,
            i if i < at + 6 => pose[i - at],
            i => i - 6,
        };
        let old = &self.cov;
        self.cov = DMatrix::from_fn(n + 6, n + 6, |i, j| old[(from(i), from(j))]);
        let id = self.next_clone_id;
        self.next_clone_id += 1;
        self.clones.push(PoseClone {
            id,
            stamp_ns: self.stamp_ns,
            r: self.r,
            p: self.p,
        });
        Some(id)
    }

    /// Before clone `ci` leaves the state, its points change anchor.
    ///
    /// - A point whose depth is known is anchored at the clone's estimate,
    ///   held as numbers from now on, and its Jacobians are frozen there
    ///   (first estimates). The depth has had the clone's window to
    ///   converge, so the gauge directions the covariance now holds are
    ///   those at a better estimate than the entry's.
    /// - A point whose depth is still unknown moves to the newest clone
    ///   instead: anchored at numbers, its Jacobians would have to be
    ///   frozen at a depth still to be learnt (wrong by the factor the
    ///   depth later moves: `circle`'s far points drift) or left live (they
    ///   then read the body's absolute pose out of the point's parameters,
    ///   which carry none: `still`, whose depths never converge, had a
    ///   position NEES of 10). Relative to a clone that is a state, neither
    ///   happens.
    ///
    /// Either way the parameters take a change of variables `q' = g(q, c,
    /// …)`, and the covariance its linearisation ([`Self::change_point`]).
    /// Needs a flushed filter.
    fn reanchor(&mut self, ci: usize) {
        let id = self.clones[ci].id;
        let cb = self.clone_base() + 6 * ci;
        let base = self.point_base();
        let pose_of = |c: &PoseClone| Isometry3::from_parts(Translation3::from(c.p), c.r);
        let clone = pose_of(&self.clones[ci]);
        // The newest clone stays longest; none if it is the one leaving.
        let newest = (self.clones.len() - 1 != ci).then(|| self.clones.len() - 1);
        let freeze_below = self.cfg.first_estimate_log_depth_sigma.powi(2);
        for i in 0..self.points.len() {
            if self.points[i].anchor_clone != Some(id) {
                continue;
            }
            let Some(k) = self
                .mounts
                .iter()
                .position(|m| m.camera == self.points[i].camera)
            else {
                continue;
            };
            let q = base + 3 * i;
            let pt = &self.points[i];
            let m = &self.mounts[k];
            let mi = self.mount_index(k);
            let v = |d: &[f64], j: usize| Vector3::new(d[j], d[j + 1], d[j + 2]);
            let moved = |c: &Isometry3<f64>, d: &[f64]| {
                Isometry3::from_parts(
                    Translation3::from(c.translation.vector + v(d, 3)),
                    c.rotation * exp(&v(d, 0)),
                )
            };
            let params = |x: nalgebra::Point3<f64>| Vector3::new(x.x / x.z, x.y / x.z, x.z.ln());
            let known = self.cov[(q + 2, q + 2)] <= freeze_below;
            let to = newest.filter(|_| !known).and_then(|ni| {
                let target = pose_of(&self.clones[ni]);
                let (y0, rho) = (pt.y0, pt.rho);
                // (δy0, δρ, δc, δc_new, δmount) ↦ the parameters relative
                // to the new clone.
                let g = |d: &[f64; 21]| -> Vector3<f64> {
                    let camera = Isometry3::from_parts(
                        Translation3::from(m.p_bc + v(d, 18)),
                        m.r_bc * exp(&v(d, 15)),
                    );
                    let xa = (rho + d[2]).exp() * Vector3::new(y0.x + d[0], y0.y + d[1], 1.0);
                    let world = moved(&clone, &d[3..9]) * camera * nalgebra::Point3::from(xa);
                    params((moved(&target, &d[9..15]) * camera).inverse() * world)
                };
                let now = g(&[0.0; 21]);
                // A point behind the new clone's camera cannot be
                // parametrised there.
                now.iter()
                    .all(|x| x.is_finite())
                    .then(|| (ni, numeric_jacobian(&g), now))
            });
            let nb = self.clone_base() + 6 * to.as_ref().map_or(0, |t| t.0);
            let (new, cols, j) = match to {
                Some((ni, j, now)) => {
                    let mut cols = vec![q, q + 1, q + 2];
                    cols.extend(cb..cb + 6);
                    cols.extend(nb..nb + 6);
                    cols.extend(mi..mi + 6);
                    let new_id = self.clones[ni].id;
                    (
                        (now, Some(new_id)),
                        cols,
                        DMatrix::from_column_slice(3, 21, j.as_slice()),
                    )
                }
                None => {
                    // Held as numbers: the mounting drops out to first
                    // order (it is on both sides of the change).
                    let camera = Isometry3::from_parts(Translation3::from(m.p_bc), m.r_bc);
                    let xa = pt.rho.exp() * Vector3::new(pt.y0.x, pt.y0.y, 1.0);
                    let to_fixed = (clone * camera).inverse();
                    let g = |d: &[f64; 6]| -> Vector3<f64> {
                        params(to_fixed * (moved(&clone, d) * camera * nalgebra::Point3::from(xa)))
                    };
                    let mut j = DMatrix::zeros(3, 9);
                    j.view_mut((0, 0), (3, 3)).fill_with_identity();
                    j.view_mut((0, 3), (3, 6)).copy_from(&numeric_jacobian(&g));
                    let mut cols = vec![q, q + 1, q + 2];
                    cols.extend(cb..cb + 6);
                    let now = Vector3::new(pt.y0.x, pt.y0.y, pt.rho);
                    ((now, None), cols, j)
                }
            };
            self.change_point(q, &cols, &j);
            let ((now, anchor_clone), rho_var) = (new, self.cov[(q + 2, q + 2)]);
            let pt = &mut self.points[i];
            pt.y0 = Vector2::new(now.x, now.y);
            pt.rho = now.z;
            pt.anchor_clone = anchor_clone;
            if anchor_clone.is_none() {
                pt.world_from_anchor_body = clone;
                pt.first = (rho_var <= freeze_below).then_some((pt.y0, pt.rho));
                self.stats.points_reanchored += 1;
            } else {
                self.stats.points_moved_to_newer_clone += 1;
            }
        }
    }

    /// The covariance after the change of variables `q' = q₀' + J·δx[cols]`
    /// of point parameters `q..q+3` (`cols` may include `q`'s own): `T·P·Tᵀ`
    /// row by row, from the old rows alone.
    fn change_point(&mut self, q: usize, cols: &[usize], j: &DMatrix<f64>) {
        let n = self.dim();
        let mut a = DMatrix::zeros(3, n);
        for row in 0..3 {
            for col in 0..n {
                a[(row, col)] = cols
                    .iter()
                    .enumerate()
                    .map(|(t, &c)| j[(row, t)] * self.cov[(c, col)])
                    .sum::<f64>();
            }
        }
        let mut qq = Matrix3::zeros();
        for r in 0..3 {
            for c in 0..3 {
                qq[(r, c)] = cols
                    .iter()
                    .enumerate()
                    .map(|(t, &col)| a[(r, col)] * j[(c, t)])
                    .sum::<f64>();
            }
        }
        for row in 0..3 {
            for col in 0..n {
                self.cov[(q + row, col)] = a[(row, col)];
                self.cov[(col, q + row)] = a[(row, col)];
            }
        }
        for r in 0..3 {
            for c in 0..3 {
                self.cov[(q + r, q + c)] = 0.5 * (qq[(r, c)] + qq[(c, r)]);
            }
        }
    }

    fn remove_points(&mut self, idx: &[usize]) {
        let base = self.point_base();
        self.remove_states(
            idx.iter()
                .flat_map(|&i| (0..3).map(move |d| base + 3 * i + d)),
        );
        let mut i = 0;
        self.points.retain(|_| {
            let k = !idx.contains(&i);
            i += 1;
            k
        });
        self.stats.points_dropped += idx.len() as u64;
    }

    fn choose_references(&mut self) {
        let have = self.points.iter().filter(|p| p.reference).count();
        if have >= 3 {
            return;
        }
        let base = self.point_base();
        // Long-lived, well-localised points make stable references; a
        // point anchored at a clone would pin a direction relative to that
        // clone, not in the world.
        let mut cands: Vec<(usize, f64)> = self
            .points
            .iter()
            .enumerate()
            .filter(|(_, p)| !p.reference && p.updates >= 5 && p.anchor_clone.is_none())
            .map(|(i, _)| (i, self.cov[(base + 3 * i + 2, base + 3 * i + 2)]))
            .collect();
        cands.sort_by(|a, b| a.1.total_cmp(&b.1));
        for (i, _) in cands.into_iter().take(3 - have) {
            self.points[i].reference = true;
            self.references_ever += 1;
            if self.references_ever > 3 {
                self.stats.reference_handovers += 1;
            }
        }
    }

    fn add_points(&mut self, k: usize, seen: &HashMap<u64, [f64; 2]>) {
        let cam = self.mounts[k].camera;
        let room = self.cfg.max_points.saturating_sub(self.points.len());
        if room == 0 {
            return;
        }
        let in_state: std::collections::HashSet<u64> = self
            .points
            .iter()
            .filter(|p| p.camera == cam)
            .map(|p| p.track_id)
            .collect();
        // Buckets of 96 px: spread the points over the image.
        let bucket = |px: [f64; 2]| ((px[0] / 96.0).floor() as i64, (px[1] / 96.0).floor() as i64);
        let mut occupancy: HashMap<(i64, i64), usize> = HashMap::new();
        for id in &in_state {
            if let Some(t) = self.tracks.get(&(cam, *id)) {
                *occupancy.entry(bucket(t.last_pixel)).or_default() += 1;
            }
        }
        let mut cands: Vec<(u64, u32, [f64; 2])> = seen
            .keys()
            .filter(|id| !in_state.contains(id))
            .filter_map(|id| {
                self.tracks
                    .get(&(cam, *id))
                    .map(|t| (*id, t.frames, t.last_pixel))
            })
            .filter(|(_, frames, _)| *frames >= self.cfg.min_track_frames)
            .collect();
        // Deterministic order whatever the hash map did.
        cands.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        let depth = self.typical_depth(k).unwrap_or(self.cfg.default_depth_m);
        let world_from_camera = self.world_from_camera(k, &[0.0; 12]);
        let mut added = 0;
        while added < room && !cands.is_empty() {
            let (best, _) = cands
                .iter()
                .enumerate()
                .map(|(i, c)| {
                    let occ = occupancy.get(&bucket(c.2)).copied().unwrap_or(0) as f64;
                    (i, c.1.min(20) as f64 - 6.0 * occ)
                })
                .fold(
                    (0, f64::NEG_INFINITY),
                    |acc, x| if x.1 > acc.1 { x } else { acc },
                );
            let (id, _, px) = cands.swap_remove(best);
            let z = Vector2::new(seen[&id][0], seen[&id][1]);
            let sn = self.mounts[k].sigma_n();
            let whole = self
                .tracks
                .get(&(cam, id))
                .and_then(|t| t.first_ray)
                .map(|first| triangulate(first, &world_from_camera, z, sn))
                .unwrap_or(Triangulation::NoParallax);
            if whole == Triangulation::Inconsistent {
                self.stats.candidates_refused += 1;
                continue;
            }
            // The oldest clone the track was seen at: the longest baseline.
            let at_clone = self
                .tracks
                .get(&(cam, id))
                .and_then(|t| t.at_clones.first().copied())
                .and_then(|(cid, zc)| {
                    let ci = self.clones.iter().position(|c| c.id == cid)?;
                    Some((ci, zc))
                });
            let tri = match at_clone {
                Some((ci, zc)) => {
                    let c = self.world_from_clone_camera(k, ci, &[0.0; 18]);
                    let ray = c.rotation * Vector3::new(zc.x, zc.y, 1.0).normalize();
                    let first = (c.translation.vector, ray);
                    triangulate(first, &world_from_camera, z, sn)
                }
                None => Triangulation::NoParallax,
            };
            if tri == Triangulation::Inconsistent {
                self.stats.candidates_refused += 1;
                continue;
            }
            let precise = match (tri, at_clone) {
                (Triangulation::Depth(d), Some((ci, zc))) => {
                    match self.triangulated_point(k, z, ci, zc, d) {
                        Some(t) if self.precise_triangulation(&t) => Some(t),
                        Some(_) => {
                            self.stats.triangulations_declined += 1;
                            None
                        }
                        None => {
                            self.stats.candidates_refused += 1;
                            continue;
                        }
                    }
                }
                _ => None,
            };
            if let Some(t) = precise {
                self.add_triangulated_point(k, id, z, t);
            } else if self.cfg.clone_window > 0
                && tri == Triangulation::NoParallax
                && (at_clone.is_none() || matches!(whole, Triangulation::Depth(..)))
            {
                // No clone has seen the track, or none long enough to
                // show the parallax it has: it waits rather than enter at
                // the depth prior (unless there are no clones to wait
                // for). Entered now, it would be anchored at the body's
                // estimate held as numbers, with Jacobians at the current
                // estimate until its depth is known, and in a fast turn
                // such points read absolute position out of the updates:
                // on the whole `tum_corridor1` file the position σ fell
                // from 46 to 16 mm in six frames of a 2.5 rad/s turn, the
                // error staying at 60 mm (position NEES 151 over the run;
                // waiting for the clone, at most 0.5 s away, 6.5).
                self.stats.candidates_deferred += 1;
                continue;
            } else {
                // The newest clone that saw the track: it stays in the
                // state the longest.
                let newest = self
                    .tracks
                    .get(&(cam, id))
                    .and_then(|t| t.at_clones.last().copied())
                    .and_then(|(cid, zc)| {
                        Some((self.clones.iter().position(|c| c.id == cid)?, zc))
                    });
                match newest {
                    Some((ci, zc)) => {
                        self.add_point_at_clone(k, id, ci, zc, depth, self.cfg.log_depth_sigma)
                    }
                    None => self.add_point(k, id, z, depth, self.cfg.log_depth_sigma),
                }
            }
            *occupancy.entry(bucket(px)).or_default() += 1;
            added += 1;
        }
    }

    /// Median depth of this camera's points, the prior for new ones.
    fn typical_depth(&self, k: usize) -> Option<f64> {
        let cam = self.mounts[k].camera;
        let mut d: Vec<f64> = self
            .points
            .iter()
            .filter(|p| p.camera == cam && p.updates >= 3)
            .filter_map(|p| self.predict_obs(p, k).map(|o| o.camera_m.z))
            .collect();
        if d.len() < 3 {
            return None;
        }
        d.sort_by(f64::total_cmp);
        Some(d[d.len() / 2])
    }

    fn world_from_camera(&self, k: usize, dx: &[f64; 12]) -> Isometry3<f64> {
        self.world_from_body(dx) * self.body_from_camera(k, dx)
    }

    /// The body pose moved by `dx[0..6]` (δθ, δp).
    fn world_from_body(&self, dx: &[f64; 12]) -> Isometry3<f64> {
        let v = |i: usize| Vector3::new(dx[i], dx[i + 1], dx[i + 2]);
        Isometry3::from_parts(Translation3::from(self.p + v(3)), self.r * exp(&v(0)))
    }

    /// Camera `k`'s mounting moved by `dx[6..12]` (δφ, δp_bc).
    fn body_from_camera(&self, k: usize, dx: &[f64; 12]) -> Isometry3<f64> {
        let v = |i: usize| Vector3::new(dx[i], dx[i + 1], dx[i + 2]);
        let m = &self.mounts[k];
        Isometry3::from_parts(Translation3::from(m.p_bc + v(9)), m.r_bc * exp(&v(6)))
    }

    /// Clone `ci`'s body pose moved by `dx[12..18]` (δθ, δp), composed with
    /// camera `k`'s mounting moved by `dx[6..12]`.
    fn world_from_clone_camera(&self, k: usize, ci: usize, dx: &[f64; 18]) -> Isometry3<f64> {
        let v = |i: usize| Vector3::new(dx[i], dx[i + 1], dx[i + 2]);
        let c = &self.clones[ci];
        let body = Isometry3::from_parts(Translation3::from(c.p + v(15)), c.r * exp(&v(12)));
        let mut m = [0.0; 12];
        m.copy_from_slice(&dx[..12]);
        body * self.body_from_camera(k, &m)
    }

    /// Undelayed initialisation: the point is anchored at the current body
    /// estimate (fixed) and the mounting (a state); the covariance of its
    /// parameters comes from how the true parameters would move with the
    /// pose and mounting errors (numerical Jacobian: the mounting's part
    /// cancels, the anchor moving with it), the pixel noise and the depth
    /// prior.
    fn add_point(
        &mut self,
        k: usize,
        track_id: u64,
        z: Vector2<f64>,
        depth: f64,
        log_depth_sigma: f64,
    ) {
        let anchor_inv = self.world_from_body(&[0.0; 12]).inverse();
        let xc = depth * Vector3::new(z.x, z.y, 1.0);
        let params = |dx: &[f64; 12]| -> Vector3<f64> {
            let anchor_camera_inv = self.body_from_camera(k, dx).inverse() * anchor_inv;
            let xa =
                anchor_camera_inv * (self.world_from_camera(k, dx) * nalgebra::Point3::from(xc));
            Vector3::new(xa.x / xa.z, xa.y / xa.z, xa.z.ln())
        };
        let jx = numeric_jacobian(&params);
        let noise = self.new_point_noise(k, &z, log_depth_sigma);
        let cols = self.pose_mount_columns(k).to_vec();
        self.insert_point(k, track_id, z, depth.ln(), &cols, &jx, noise, None);
    }

    /// The noise of a new point's parameters `(y0, ρ)` seen at `z`: the
    /// measurement's and the depth prior's.
    fn new_point_noise(&self, k: usize, z: &Vector2<f64>, log_depth_sigma: f64) -> Matrix3<f64> {
        let mut noise = Matrix3::zeros();
        noise
            .fixed_view_mut::<2, 2>(0, 0)
            .copy_from(&self.mounts[k].noise_at(z));
        noise[(2, 2)] = log_depth_sigma.powi(2);
        noise
    }

    /// Undelayed initialisation at the depth prior, anchored at clone
    /// `ci` where the track was seen at `zc`: relative to a pose in the
    /// state, the parameters' errors are the pixel noise and the depth
    /// prior's, independent of everything else.
    fn add_point_at_clone(
        &mut self,
        k: usize,
        track_id: u64,
        ci: usize,
        zc: Vector2<f64>,
        depth: f64,
        log_depth_sigma: f64,
    ) {
        let noise = self.new_point_noise(k, &zc, log_depth_sigma);
        let none: SMatrix<f64, 3, 0> = SMatrix::zeros();
        let id = self.clones[ci].id;
        self.insert_point(k, track_id, zc, depth.ln(), &[], &none, noise, Some(id));
    }

    /// A point triangulated between clone `ci`, where the track was seen
    /// at `zc`, and now: its parameters are a function of the two poses,
    /// the mounting and the two observations, so the point enters
    /// correlated with the baseline's own error and the scale it implies
    /// is not counted as news. `None` when the parameters are not finite.
    fn triangulated_point(
        &self,
        k: usize,
        z: Vector2<f64>,
        ci: usize,
        zc: Vector2<f64>,
        depth: f64,
    ) -> Option<TriangulatedPoint> {
        // dx: pose and mounting (12), clone (6), then the noise of the
        // current and of the clone's observation (2 + 2).
        let anchor_inv = self.world_from_body(&[0.0; 12]).inverse();
        let params = |dx: &[f64; 22]| -> Vector3<f64> {
            let mut pm = [0.0; 12];
            pm.copy_from_slice(&dx[..12]);
            let mut pc = [0.0; 18];
            pc.copy_from_slice(&dx[..18]);
            let now = self.world_from_camera(k, &pm);
            let then = self.world_from_clone_camera(k, ci, &pc);
            let d2 = now.rotation * Vector3::new(z.x + dx[18], z.y + dx[19], 1.0);
            let d1 = then.rotation * Vector3::new(zc.x + dx[20], zc.y + dx[21], 1.0);
            let w = then.translation.vector - now.translation.vector;
            // Closest point of the current ray to the clone's ray.
            let (a, b, c) = (d1.dot(&d1), d1.dot(&d2), d2.dot(&d2));
            let den = a * c - b * b;
            let t = if den.abs() > 1e-15 {
                (a * d2.dot(&w) - b * d1.dot(&w)) / den
            } else {
                depth
            };
            let xw = now.translation.vector + t * d2;
            let anchor_camera_inv = self.body_from_camera(k, &pm).inverse() * anchor_inv;
            let xa = anchor_camera_inv * nalgebra::Point3::from(xw);
            Vector3::new(xa.x / xa.z, xa.y / xa.z, xa.z.ln())
        };
        let j = numeric_jacobian(&params);
        let base = params(&[0.0; 22]);
        let jx: SMatrix<f64, 3, 18> = j.fixed_columns::<18>(0).into_owned();
        let jn: SMatrix<f64, 3, 4> = j.fixed_columns::<4>(18).into_owned();
        let mut obs_noise: Matrix4<f64> = Matrix4::zeros();
        obs_noise
            .fixed_view_mut::<2, 2>(0, 0)
            .copy_from(&self.mounts[k].noise_at(&z));
        obs_noise
            .fixed_view_mut::<2, 2>(2, 2)
            .copy_from(&self.mounts[k].noise_at(&zc));
        let noise: Matrix3<f64> = jn * obs_noise * jn.transpose();
        let cb = self.clone_base() + 6 * ci;
        let mut cols = self.pose_mount_columns(k).to_vec();
        cols.extend(cb..cb + 6);
        let rho = base.z;
        if !rho.is_finite() {
            return None;
        }
        Some(TriangulatedPoint {
            rho,
            cols,
            jx,
            noise,
        })
    }

    /// Whether a triangulation knows its log-depth (through the baseline's
    /// error and the pixel noise) as well as a point whose Jacobians the
    /// filter freezes at their first estimate. A looser one is no better
    /// than the depth prior, and worse for the filter: a track is tried at
    /// every frame and taken the first time its parallax clears the bar,
    /// so (we think) its measured parallax is most often one the noise has
    /// pushed up: the point comes in nearer than it is, sure of it, and
    /// with every other such point tells the filter the scene is smaller
    /// than it is. Taken from 8 σ of parallax on (log-depth σ up to
    /// about 0.18), such points held the position NEES of the two recorded
    /// trajectories at 19 and 12 (20 seeds of 60 s); with this bar it is
    /// 4.7 and 7.8.
    fn precise_triangulation(&self, t: &TriangulatedPoint) -> bool {
        self.log_depth_sigma(t) <= self.cfg.first_estimate_log_depth_sigma
    }

    /// The σ of a triangulation's log-depth, from the state's covariance
    /// (flushed) and the pixel noise.
    fn log_depth_sigma(&self, t: &TriangulatedPoint) -> f64 {
        debug_assert_eq!(self.pending, 0);
        let mut var = t.noise[(2, 2)];
        for (a, &ca) in t.cols.iter().enumerate() {
            for (b, &cb) in t.cols.iter().enumerate() {
                var += t.jx[(2, a)] * self.cov[(ca, cb)] * t.jx[(2, b)];
            }
        }
        var.max(0.0).sqrt()
    }

    fn add_triangulated_point(
        &mut self,
        k: usize,
        track_id: u64,
        z: Vector2<f64>,
        t: TriangulatedPoint,
    ) {
        self.insert_point(k, track_id, z, t.rho, &t.cols, &t.jx, t.noise, None);
    }

    /// Appends a point with parameters `(y0, ρ)` whose error is
    /// `jx · δx[cols] + noise`, `noise` independent of the state.
    #[allow(clippy::too_many_arguments)]
    fn insert_point<const C: usize>(
        &mut self,
        k: usize,
        track_id: u64,
        y0: Vector2<f64>,
        rho: f64,
        cols: &[usize],
        jx: &SMatrix<f64, 3, C>,
        noise: Matrix3<f64>,
        anchor_clone: Option<u64>,
    ) {
        let n = self.dim();
        let mut cross = DMatrix::zeros(3, n);
        for (c, &i) in cols.iter().enumerate() {
            for row in 0..3 {
                let j = jx[(row, c)];
                if j != 0.0 {
                    // The covariance is symmetric: its column i is row i.
                    for (c, x) in self.cov.column(i).iter().enumerate() {
                        cross[(row, c)] += j * x;
                    }
                }
            }
        }
        let mut pss = noise;
        for a in 0..3 {
            for b in 0..3 {
                pss[(a, b)] += (0..C)
                    .map(|c| cross[(a, cols[c])] * jx[(b, c)])
                    .sum::<f64>();
            }
        }
        // Exactly symmetric, as every update keeps the whole covariance
        // (the observation Jacobians read its columns as its rows).
        pss = (pss + pss.transpose()) * 0.5;
        let mut cov = DMatrix::zeros(n + 3, n + 3);
        cov.view_mut((0, 0), (n, n)).copy_from(&self.cov);
        cov.view_mut((n, 0), (3, n)).copy_from(&cross);
        cov.view_mut((0, n), (n, 3)).copy_from(&cross.transpose());
        cov.view_mut((n, n), (3, 3)).copy_from(&pss);
        self.cov = cov;
        let known = anchor_clone.is_none()
            && pss[(2, 2)] <= self.cfg.first_estimate_log_depth_sigma.powi(2);
        self.points.push(Point {
            track_id,
            camera: self.mounts[k].camera,
            world_from_anchor_body: self.world_from_body(&[0.0; 12]),
            anchor_clone,
            y0,
            rho,
            first: known.then_some((y0, rho)),
            reference: false,
            rejections: 0,
            updates: 0,
        });
        self.stats.points_added += 1;
    }

    /// An entry of the current covariance, pending IMU updates included.
    fn cov_now(&self, a: usize, b: usize) -> f64 {
        match (a < CORE, b < CORE) {
            (true, true) => self.pcc[(a, b)],
            (true, false) => self.core_passive_cov(a, b),
            (false, true) => self.core_passive_cov(b, a),
            (false, false) => self.passive_cov(a, b),
        }
    }

    fn sigma3(&self, i: usize) -> [f64; 3] {
        [0, 1, 2].map(|d| self.cov_now(i + d, i + d).max(0.0).sqrt())
    }

    /// The current mounting of camera `k`, pending corrections included.
    fn mount_now(&self, k: usize) -> Isometry3<f64> {
        let m = &self.mounts[k];
        let i = self.mount_index(k);
        if self.pending == 0 {
            return Isometry3::from_parts(Translation3::from(m.p_bc), m.r_bc);
        }
        let d = |j: usize| {
            Vector3::new(
                self.passive_pending(j),
                self.passive_pending(j + 1),
                self.passive_pending(j + 2),
            )
        };
        Isometry3::from_parts(
            Translation3::from(m.p_bc + d(i + 3)),
            renorm(m.r_bc * exp(&d(i))),
        )
    }

    /// The current estimate, with the covariance of its non-point blocks in
    /// the order of [`isfm_proto::cov_index`].
    pub fn estimate(&self) -> StateEstimate {
        let mut blocks = vec![TH, POS, VEL, OMEGA, GRAV, BG, BA];
        for k in 0..self.mounts.len() {
            blocks.push(self.mount_index(k));
            blocks.push(self.mount_index(k) + 3);
        }
        let idx: Vec<usize> = blocks.iter().flat_map(|&b| b..b + 3).collect();
        let dim = idx.len();
        let mut data = Vec::with_capacity(dim * dim);
        if self.initialized {
            for &i in &idx {
                for &j in &idx {
                    data.push(self.cov_now(i, j));
                }
            }
        } else {
            data.resize(dim * dim, 0.0);
        }
        let cameras = (0..self.mounts.len())
            .map(|k| CameraExtrinsics {
                camera: self.mounts[k].camera,
                body_from_camera: Pose::from_nalgebra(&self.mount_now(k)),
            })
            .collect();
        StateEstimate {
            stamp_ns: self.stamp_ns,
            world_from_body: Pose::from_nalgebra(&Isometry3::from_parts(
                Translation3::from(self.p),
                self.r,
            )),
            velocity_world_m_s: self.v.into(),
            angular_velocity_body_rad_s: self.omega.into(),
            acceleration_world_m_s2: self.acc.into(),
            gravity_world_m_s2: self.gravity.into(),
            gyro_bias_rad_s: self.bg.into(),
            accel_bias_m_s2: self.ba.into(),
            cameras,
            covariance: Covariance {
                dim: dim as u32,
                data,
            },
            num_points: self.points.len() as u32,
            flags: self.flags(),
        }
    }

    /// The IMU pose in the world, without building the whole estimate.
    pub fn estimate_pose(&self) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(self.p), self.r)
    }

    /// Status flags from the σ of each quantity: a quantity is reported as
    /// unconverged while its σ is above its threshold.
    pub fn flags(&self) -> StatusFlags {
        let mut f = StatusFlags::empty();
        if !self.initialized {
            f.set(StatusFlags::INITIALIZING, true);
            return f;
        }
        let c = &self.cfg;
        let max = |s: [f64; 3]| s.into_iter().fold(0.0, f64::max);
        for k in 0..self.mounts.len() {
            let i = self.mount_index(k);
            if max(self.sigma3(i)) > c.converged_rotation_sigma_rad {
                f.set(StatusFlags::CALIB_ROTATION_UNCONVERGED, true);
            }
            if max(self.sigma3(i + 3)) > c.converged_translation_sigma_m {
                f.set(StatusFlags::CALIB_TRANSLATION_UNCONVERGED, true);
            }
        }
        if self.gravity_direction_sigma_rad() > c.converged_gravity_sigma_rad {
            f.set(StatusFlags::GRAVITY_UNCONVERGED, true);
        }
        if max(self.sigma3(BG)) > c.converged_gyro_bias_sigma {
            f.set(StatusFlags::GYRO_BIAS_UNCONVERGED, true);
        }
        if max(self.sigma3(BA)) > c.converged_accel_bias_sigma {
            f.set(StatusFlags::ACCEL_BIAS_UNCONVERGED, true);
        }
        let lost = match self.last_vision_ns {
            None => true,
            Some(t) => (self.stamp_ns - t) as f64 * 1e-9 > c.vision_lost_after_s,
        };
        if lost {
            f.set(StatusFlags::VISION_LOST, true);
            f.set(StatusFlags::INERTIAL_ONLY, true);
        }
        if self.points.iter().filter(|p| p.reference).count() < 3 {
            f.set(StatusFlags::GAUGE_FREE, true);
        }
        if self.accel_energy.sqrt() < c.scale_accel_rms_m_s2 {
            f.set(StatusFlags::SCALE_UNOBSERVED, true);
        }
        f
    }

    /// 1σ of the gravity direction, rad: the largest σ of γ across its
    /// direction, divided by its norm.
    pub fn gravity_direction_sigma_rad(&self) -> f64 {
        if !self.initialized {
            return f64::INFINITY;
        }
        let g = self.gravity;
        let n = g.norm().max(1e-9);
        let pg: Matrix3<f64> = self.pcc.fixed_view::<3, 3>(GRAV, GRAV).into_owned();
        // Project out the norm direction.
        let u = g / n;
        let proj = Matrix3::identity() - u * u.transpose();
        let pt = proj * pg * proj;
        let ev = pt.symmetric_eigenvalues();
        ev.max().max(0.0).sqrt() / n
    }

    /// The points in the state: track id, world position, and 1σ of the
    /// log-depth.
    pub fn points(&self) -> Vec<(u8, u64, Vector3<f64>, f64)> {
        let base = self.point_base();
        self.points
            .iter()
            .enumerate()
            .filter_map(|(i, p)| {
                let j = base + 3 * i + 2;
                Some((
                    p.camera,
                    p.track_id,
                    self.point_world_of(p)?,
                    self.cov_now(j, j).max(0.0).sqrt(),
                ))
            })
            .collect()
    }

    /// The full error-state covariance, current (for tests and
    /// diagnostics: O(n²·30)).
    pub fn covariance(&self) -> DMatrix<f64> {
        let n = self.dim();
        DMatrix::from_fn(n, n, |i, j| self.cov_now(i, j))
    }
}

/// An observation of a point in the state, linearised.
/// Columns of one observation's Jacobian (see [`Obs`]).
const OBS_COLS: usize = 21;
/// Of those, the ones used without an anchor clone: pose, mounting, point.
const OBS_COLS_NO_CLONE: usize = 15;
/// The point's log-depth among them.
const OBS_RHO: usize = 14;

#[derive(Clone)]
struct Obs {
    /// The point's index.
    point: usize,
    /// The measurement.
    z: Vector2<f64>,
    /// Innovation `z − h(x)`.
    r: Vector2<f64>,
    /// The state columns the observation depends on: pose, mounting,
    /// point, and the anchor clone's pose if the point has one.
    cols: [usize; OBS_COLS],
    /// The two Jacobian rows on those columns.
    h: [[f64; OBS_COLS]; 2],
    /// What the second-order terms of the depth add to this
    /// observation's block of `S` (see [`Filter::observe`]).
    extra: Matrix2<f64>,
    /// The measurement's noise covariance (see [`Mount::noise_at`]).
    noise: Matrix2<f64>,
}

/// Observations linearised at one estimate (see [`Filter::linearise`]).
struct Linearised {
    obs: Vec<Obs>,
    /// `P·Hᵀ`, n×2m.
    pht: DMatrix<f64>,
    /// `H·P`, 2m×n.
    hp: DMatrix<f64>,
    /// `S = H·P·Hᵀ + R`, 2m×2m.
    s: DMatrix<f64>,
}

impl Linearised {
    /// Observations `idx` alone: their rows and columns.
    fn subset(&self, idx: &[usize]) -> Linearised {
        let rows: Vec<usize> = idx.iter().flat_map(|&i| [2 * i, 2 * i + 1]).collect();
        Linearised {
            obs: idx.iter().map(|&i| self.obs[i].clone()).collect(),
            pht: self.pht.select_columns(&rows),
            hp: self.hp.select_rows(&rows),
            s: self.s.select_rows(&rows).select_columns(&rows),
        }
    }
}

/// The two Jacobian rows of an observation on its [`OBS_COLS`] columns;
/// the anchor clone's six are zero without one.
fn obs_rows(pred: &PointPrediction, with_clone: bool) -> [[f64; OBS_COLS]; 2] {
    let mut h = [[0.0; OBS_COLS]; 2];
    for (row, hr) in h.iter_mut().enumerate() {
        for c in 0..3 {
            hr[c] = pred.by_theta[(row, c)];
            hr[3 + c] = pred.by_position[(row, c)];
            hr[6 + c] = pred.by_mount_rotation[(row, c)];
            hr[9 + c] = pred.by_mount_translation[(row, c)];
            hr[12 + c] = pred.by_point[(row, c)];
            if with_clone {
                hr[15 + c] = pred.by_anchor_theta[(row, c)];
                hr[18 + c] = pred.by_anchor_position[(row, c)];
            }
        }
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    fn moving_filter() -> Filter {
        let mut f = Filter::new(
            FilterConfig::default(),
            vec![CameraPrior {
                camera: 0,
                body_from_camera: Isometry3::from_parts(
                    Translation3::new(0.1, -0.05, 0.02),
                    exp(&Vector3::new(1.2, -0.3, 0.4)),
                ),
                rotation_sigma_rad: 0.01,
                translation_sigma_m: 0.01,
                intrinsics: CameraIntrinsics::euroc_cam0(),
            }],
        );
        f.process_imu(&ImuSample {
            stamp_ns: 0,
            gyro_rad_s: [0.0; 3],
            accel_m_s2: [0.0, 0.0, 9.81],
        });
        f.r = exp(&Vector3::new(0.3, -2.0, 1.0));
        f.p = Vector3::new(1.0, 2.0, 3.0);
        f.v = Vector3::new(0.5, -0.2, 0.1);
        f.omega = Vector3::new(0.8, -0.4, 1.5);
        f.ang_acc = Vector3::new(2.0, 1.0, -3.0);
        f.acc = Vector3::new(1.0, -2.0, 0.5);
        f.jerk = Vector3::new(-3.0, 2.0, 1.0);
        f
    }

    /// The error between two filters' nominal states, in the error-state
    /// coordinates (core only).
    fn core_error(a: &Filter, b: &Filter) -> [f64; CORE] {
        let mut e = [0.0; CORE];
        let mut put = |i: usize, v: Vector3<f64>| e[i..i + 3].copy_from_slice(v.as_slice());
        put(TH, (a.r.inverse() * b.r).scaled_axis());
        put(POS, b.p - a.p);
        put(VEL, b.v - a.v);
        put(OMEGA, b.omega - a.omega);
        put(ANG_ACC, b.ang_acc - a.ang_acc);
        put(ACC, b.acc - a.acc);
        put(JERK, b.jerk - a.jerk);
        put(GRAV, b.gravity - a.gravity);
        put(BG, b.bg - a.bg);
        put(BA, b.ba - a.ba);
        e
    }

    /// The analytic F of one step from `base`, by applying the row
    /// operations to the identity.
    fn analytic_transition(base: &Filter, dt: f64) -> SMatrix<f64, CORE, CORE> {
        let phi = base.omega * dt + 0.5 * base.ang_acc * dt * dt;
        let jr = right_jacobian(&phi);
        let t = Transition {
            a: exp(&phi).inverse().to_rotation_matrix().into_inner(),
            b: jr * dt,
            c: jr * (0.5 * dt * dt),
            dt,
        };
        let mut f = SMatrix::<f64, CORE, CORE>::identity();
        t.apply_rows(&mut f);
        f
    }

    #[test]
    fn transition_matches_finite_differences() {
        let base = moving_filter();
        let dt_ns = 5_000_000;
        let dt = dt_ns as f64 * 1e-9;
        let mut ahead = base.clone();
        ahead.predict_to(dt_ns);
        let f = analytic_transition(&base, dt);
        let h = 1e-6;
        for i in 0..CORE {
            let mut dx = [0.0; CORE];
            dx[i] = h;
            let mut pert = base.clone();
            pert.inject_core(&dx);
            pert.predict_to(dt_ns);
            let e = core_error(&ahead, &pert);
            for r in 0..CORE {
                let num = e[r] / h;
                assert!(
                    (num - f[(r, i)]).abs() < 1e-5,
                    "F[{r},{i}]: analytic {} numeric {num}",
                    f[(r, i)]
                );
            }
        }
    }

    // The four directions that no camera and IMU can observe. The models
    // must leave them unobserved at every estimate (an anchoring or a
    // Jacobian that breaks this would hand the filter information about
    // its yaw and position that it cannot have); an observability-
    // constrained EKF or first-estimate Jacobians would be built on them.

    /// The directions no measurement can see, at the filter's current
    /// estimate: a translation of the whole world (columns 0–2) and a
    /// rotation of it about gravity (column 3), as error-state changes of
    /// the core (rows 0–29). The mountings, in the body, do not move.
    fn null_space_core(f: &Filter) -> SMatrix<f64, CORE, 4> {
        let mut n = SMatrix::<f64, CORE, 4>::zeros();
        for d in 0..3 {
            n[(POS + d, d)] = 1.0;
        }
        let g = f.gravity / f.gravity.norm().max(1e-9);
        let mut put = |i: usize, v: Vector3<f64>| n.fixed_view_mut::<3, 1>(i, 3).copy_from(&v);
        // R ← Exp(εg)·R is R·Exp(ε Rᵀg) on the right.
        put(TH, f.r.inverse() * g);
        put(POS, g.cross(&f.p));
        put(VEL, g.cross(&f.v));
        put(ACC, g.cross(&f.acc));
        put(JERK, g.cross(&f.jerk));
        // γ turns about itself; ω, its rate and the biases are in the body.
        n
    }

    /// [`null_space_core`] with the rows of every passive state: each
    /// clone moves as the body does, each point's `(y0, ρ)` so that its
    /// world position follows the world (`J⁻¹·δX` with
    /// `J = ∂X/∂(y0, ρ)`).
    fn null_space(f: &Filter) -> DMatrix<f64> {
        let n = f.dim();
        let mut out = DMatrix::zeros(n, 4);
        out.view_mut((0, 0), (CORE, 4))
            .copy_from(&null_space_core(f));
        let g = f.gravity / f.gravity.norm().max(1e-9);
        for (i, c) in f.clones.iter().enumerate() {
            let j = f.clone_base() + 6 * i;
            for d in 0..3 {
                out[(j + 3 + d, d)] = 1.0;
            }
            out.view_mut((j, 3), (3, 1)).copy_from(&(c.r.inverse() * g));
            out.view_mut((j + 3, 3), (3, 1)).copy_from(&g.cross(&c.p));
        }
        let base = f.point_base();
        for (i, pt) in f.points.iter().enumerate() {
            // Relative to a clone, a point does not move with the world.
            if pt.anchor_clone.is_some() {
                continue;
            }
            let Some(k) = f.mounts.iter().position(|m| m.camera == pt.camera) else {
                continue;
            };
            let m = &f.mounts[k];
            let xw = point_world(&pt.world_from_anchor_body, &m.r_bc, &m.p_bc, &pt.y0, pt.rho);
            // J = R_A·R_bc·D with D = ∂x_a/∂(y0, ρ); D⁻¹ in closed form.
            let to_anchor_camera = (pt.world_from_anchor_body.rotation * m.r_bc).inverse();
            let e = (-pt.rho).exp();
            #[rustfmt::skip]
            let d_inv = Matrix3::new(
                e, 0.0, -e * pt.y0.x,
                0.0, e, -e * pt.y0.y,
                0.0, 0.0, e,
            );
            let j_inv = d_inv * to_anchor_camera.to_rotation_matrix().into_inner();
            let j = base + 3 * i;
            for d in 0..3 {
                out.view_mut((j, d), (3, 1)).copy_from(&j_inv.column(d));
            }
            out.view_mut((j, 3), (3, 1))
                .copy_from(&(j_inv * g.cross(&xw)));
        }
        out
    }

    #[test]
    fn the_null_space_moves_no_prediction() {
        // Along each of the four directions, every measurement the filter
        // uses predicts the same value: the IMU, the norm of gravity and
        // every point's projection.
        let mut f = moving_filter();
        f.gravity = Vector3::new(1.5, -2.0, -9.5).normalize() * 9.81;
        f.bg = Vector3::new(0.01, -0.02, 0.005);
        f.ba = Vector3::new(0.1, 0.05, -0.2);
        add_three_points(&mut f);
        f.flush();
        f.maybe_clone().expect("a first clone");
        // Move the body so that the points are not seen from their anchor.
        f.r *= exp(&Vector3::new(0.05, -0.02, 0.03));
        f.p += Vector3::new(0.2, -0.1, 0.05);
        let predictions = |f: &Filter| -> Vec<f64> {
            let imu = predict_imu(&f.r, &f.omega, &f.acc, &f.gravity, &f.bg, &f.ba);
            let mut out: Vec<f64> = imu.h.iter().copied().collect();
            out.push(f.gravity.norm());
            for pt in &f.points {
                let o = f.predict_obs(pt, 0).expect("in front");
                out.extend([o.h.x, o.h.y]);
            }
            out
        };
        let at = predictions(&f);
        let n = null_space(&f);
        let eps = 1e-6;
        for col in 0..4 {
            let mut moved = f.clone();
            moved.inject(&(n.column(col) * eps));
            let now = predictions(&moved);
            for (a, b) in at.iter().zip(&now) {
                // First order only: the change is O(ε²) along the null space.
                assert!(
                    (a - b).abs() < 1e-9,
                    "direction {col} moves a prediction: {a} → {b}"
                );
            }
            // And the direction is not nothing: it moves the state.
            assert!(n.column(col).norm() > 0.5);
        }
    }

    #[test]
    fn a_young_consensus_member_many_sigma_off_gets_only_the_second_chance() {
        // Young, well-known points seen where they are predicted, but for
        // one seen 2.4 px off: inside RANSAC's 2.5 px, but χ² ≈ 12 against
        // its own S. It must not enter the update with the consensus, and
        // the second chance (χ² gate 6) refuses it too.
        let mut f = moving_filter();
        let px = 1.0 / 450.0;
        for id in 0..12u64 {
            let a = id as f64 * 0.5;
            let z = Vector2::new(0.3 * a.cos(), 0.2 * a.sin());
            f.add_point(0, id, z, 3.0 + 0.5 * id as f64, 0.005);
        }
        // Known to a tenth of their first sighting's noise (a congruence:
        // the covariance stays positive definite).
        for i in f.point_base()..f.dim() {
            f.cov.row_mut(i).scale_mut(0.1);
            f.cov.column_mut(i).scale_mut(0.1);
        }
        f.flush();
        let mut seen = HashMap::new();
        for (i, pt) in f.points.iter().enumerate() {
            let h = f.predict_obs(pt, 0).expect("in front").h;
            let off = if i == 5 { 2.4 * px } else { 0.0 };
            seen.insert(pt.track_id, [h.x + off, h.y]);
        }
        let mut old = f.clone();
        let report = f.camera_update(0, &seen);
        assert_eq!(report.observed, 12);
        assert_eq!(report.inliers, 11);
        assert_eq!(f.points[5].rejections, 1);
        assert!(f
            .points
            .iter()
            .enumerate()
            .all(|(i, p)| i == 5 || p.rejections == 0));
        // The same points with a long consistent history: RANSAC decides.
        for p in &mut old.points {
            p.updates = old.cfg.inlier_gate_below_updates;
        }
        assert_eq!(old.camera_update(0, &seen).inliers, 12);
    }

    #[test]
    fn the_transition_carries_the_null_space_along() {
        // Φ·N(x̂) = N(x̂ predicted): between updates the linearised model
        // keeps the unobservable directions of the real one by itself.
        let mut base = moving_filter();
        base.gravity = Vector3::new(1.5, -2.0, -9.5).normalize() * 9.81;
        let before = null_space_core(&base);
        let dt_ns = 5_000_000;
        let dt = dt_ns as f64 * 1e-9;
        let f = analytic_transition(&base, dt);
        base.predict_to(dt_ns);
        let carried = f * before;
        let after = null_space_core(&base);
        assert!(
            (carried - after).amax() < 1e-9,
            "{}",
            (carried - after).amax()
        );
    }

    /// A filter with a clone, moved on from it, and a point seen from both;
    /// the world is first moved by `world` (a rigid motion).
    /// Three points at depths 2–9 m, entered at the depth prior.
    fn add_three_points(f: &mut Filter) {
        for (id, z, d) in [
            (1, [0.1, -0.05], 4.0),
            (2, [-0.3, 0.2], 2.0),
            (3, [0.0, 0.4], 9.0),
        ] {
            f.add_point(0, id, Vector2::new(z[0], z[1]), d, 1.0);
        }
    }

    /// `max |H·N|` over the filter's point observations, for the
    /// measurements `z = h(x)` (the Jacobian does not depend on `z`).
    fn max_h_times_null(f: &Filter, n: &DMatrix<f64>) -> f64 {
        let mut worst: f64 = 0.0;
        for i in 0..f.points.len() {
            let h = f.predict_obs(&f.points[i], 0).expect("in front").h;
            let o = f.observe(0, i, h, None).expect("in front");
            for row in 0..2 {
                for col in 0..n.ncols() {
                    worst = worst.max(Filter::h_dot(&o, row, |c| n[(c, col)]).abs());
                }
            }
        }
        worst
    }

    #[test]
    fn frozen_jacobians_keep_the_gauge_the_covariance_learnt() {
        // Points enter, then their depths move (as they do in the first
        // updates after entering at the depth prior) and the body moves.
        // The covariance still holds the gauge directions at the entry
        // estimate: the Jacobians must annihilate those, not the ones at
        // the estimate of now.
        let mut f = moving_filter();
        f.gravity = Vector3::new(1.5, -2.0, -9.5).normalize() * 9.81;
        add_three_points(&mut f);
        f.flush();
        for pt in &mut f.points {
            assert!(
                pt.first.is_none(),
                "a depth known to 1.0 in log is not frozen"
            );
            pt.first = Some((pt.y0, pt.rho));
        }
        let entry = f.points.clone();
        for (i, pt) in f.points.iter_mut().enumerate() {
            pt.rho += [0.7, -0.4, 0.5][i];
            pt.y0 += Vector2::new(0.02, -0.01);
        }
        f.r *= exp(&Vector3::new(0.05, -0.02, 0.03));
        f.p += Vector3::new(0.2, -0.1, 0.05);
        // The gauge as the covariance holds it: the body's rows where the
        // body is (the transition carries them along), the points' where
        // they entered.
        let mut held = f.clone();
        held.points = entry;
        let at_entry = null_space(&held);
        let frozen = max_h_times_null(&f, &at_entry);
        assert!(frozen < 1e-9, "frozen: H·N = {frozen}");
        // The same observations linearised at the estimate see the entry
        // gauge: this is the information a plain EKF invents.
        let mut plain = f.clone();
        for pt in &mut plain.points {
            pt.first = None;
        }
        let leak = max_h_times_null(&plain, &at_entry);
        assert!(leak > 1e-2, "at the estimate: H·N = {leak}");
        // At the estimate of now, the current gauge is annihilated either
        // way; with the point frozen where it is, the blocks are the
        // plain (finite-difference checked) ones.
        let now = null_space(&plain);
        assert!(max_h_times_null(&plain, &now) < 1e-9);
        for pt in &mut f.points {
            pt.first = Some((pt.y0, pt.rho));
        }
        for i in 0..f.points.len() {
            let a = f.observe(0, i, Vector2::zeros(), None).expect("in front");
            let b = plain
                .observe(0, i, Vector2::zeros(), None)
                .expect("in front");
            for row in 0..2 {
                for c in 0..15 {
                    assert!((a.h[row][c] - b.h[row][c]).abs() < 1e-12);
                }
            }
        }
    }

    fn filter_with_a_triangulated_point(world: Isometry3<f64>) -> (Filter, Vector3<f64>) {
        let (mut f, z, zc, xw) = filter_seeing_a_point_from_a_clone(world);
        let t = f.triangulated_point(0, z, 0, zc, 1.0).expect("finite");
        f.add_triangulated_point(0, 9, z, t);
        (f, xw)
    }

    #[test]
    fn a_track_no_clone_has_seen_waits_for_one() {
        let (mut f, z, zc, _) = filter_seeing_a_point_from_a_clone(Isometry3::identity());
        let seen: HashMap<u64, [f64; 2]> = [(7, [z.x, z.y])].into_iter().collect();
        f.tracks.insert(
            (0, 7),
            Track {
                frames: 5,
                last_pixel: [300.0, 200.0],
                last_z: Some(z),
                ..Track::default()
            },
        );
        let before = f.points.len();
        f.add_points(0, &seen);
        assert_eq!(f.points.len(), before, "entered with no clone to anchor at");
        assert_eq!(f.stats.candidates_deferred, 1);
        // Seen by a clone, it enters anchored there (the fixture's poses
        // are too uncertain for its triangulation to be taken).
        let id = f.clones[0].id;
        f.tracks
            .get_mut(&(0, 7))
            .expect("the track")
            .at_clones
            .push((id, zc));
        f.add_points(0, &seen);
        assert_eq!(f.points.len(), before + 1);
        assert_eq!(f.points[before].anchor_clone, Some(id));
        assert_eq!(f.stats.triangulations_declined, 1);
        // Without clones there is nothing to wait for.
        let (mut g, z, _, _) = filter_seeing_a_point_from_a_clone(Isometry3::identity());
        g.cfg.clone_window = 0;
        g.tracks.insert(
            (0, 7),
            Track {
                frames: 5,
                last_z: Some(z),
                ..Track::default()
            },
        );
        g.add_points(0, &seen);
        assert_eq!(g.points.len(), before + 1);
        assert_eq!(g.points[before].anchor_clone, None);
    }

    #[test]
    fn a_triangulation_looser_than_a_known_depth_is_declined() {
        // 0.7 m of baseline to a point at 3 m: the rays meet at 13°.
        let (mut f, z, zc, _) = filter_seeing_a_point_from_a_clone(Isometry3::identity());
        let t = f.triangulated_point(0, z, 0, zc, 1.0).expect("finite");
        // Just after the start the baseline is known to decimetres, and so
        // is the depth to a fraction of itself.
        let loose = f.log_depth_sigma(&t);
        assert!(loose > 0.5, "{loose}");
        assert!(!f.precise_triangulation(&t));
        // With the poses known, only the pixel noise is left: σ of about
        // a hundredth.
        f.cov *= 1e-8;
        let t = f.triangulated_point(0, z, 0, zc, 1.0).expect("finite");
        let tight = f.log_depth_sigma(&t);
        assert!(
            tight < 0.5 * f.cfg.first_estimate_log_depth_sigma,
            "{tight}"
        );
        assert!(f.precise_triangulation(&t));
        // The same point seen again from a tenth of that baseline: the
        // pixel noise alone makes it too loose.
        let now = f.world_from_camera(0, &[0.0; 12]);
        let then = f.world_from_clone_camera(0, 0, &[0.0; 18]);
        let xw = then * nalgebra::Point3::new(zc.x * 3.0, zc.y * 3.0, 3.0);
        let near = Isometry3::from_parts(
            Translation3::from(then.translation.vector.lerp(&now.translation.vector, 0.1)),
            now.rotation,
        );
        let body_from_camera = f.body_from_camera(0, &[0.0; 12]);
        let body = near * body_from_camera.inverse();
        f.p = body.translation.vector;
        f.r = body.rotation;
        let c = near.inverse() * xw;
        let z_near = Vector2::new(c.x / c.z, c.y / c.z);
        let t = f.triangulated_point(0, z_near, 0, zc, 1.0).expect("finite");
        let short = f.log_depth_sigma(&t);
        assert!(
            short > f.cfg.first_estimate_log_depth_sigma,
            "{short} (at the full baseline {tight})"
        );
        assert!(!f.precise_triangulation(&t));
        // And its depth is still where the rays meet.
        let xa = f.world_from_body(&[0.0; 12]).inverse() * xw;
        let xa = body_from_camera.inverse() * xa;
        assert!(
            (t.rho - xa.z.ln()).abs() < 1e-6,
            "{} against {}",
            t.rho,
            xa.z.ln()
        );
    }

    /// A filter with one clone, moved on since, and a point at 3 m in
    /// front of the clone's camera: what it sees now and at the clone.
    fn filter_seeing_a_point_from_a_clone(
        world: Isometry3<f64>,
    ) -> (Filter, Vector2<f64>, Vector2<f64>, Vector3<f64>) {
        let mut f = moving_filter();
        f.gravity = Vector3::new(1.5, -2.0, -9.5).normalize() * 9.81;
        // Some pose uncertainty for the clone to copy.
        f.predict_to(200_000_000);
        f.flush();
        f.r = world.rotation * f.r;
        f.p = (world * nalgebra::Point3::from(f.p)).coords;
        f.v = world.rotation * f.v;
        f.acc = world.rotation * f.acc;
        f.jerk = world.rotation * f.jerk;
        f.maybe_clone().expect("a first clone");
        let xw = f.world_from_camera(0, &[0.0; 12]) * nalgebra::Point3::new(0.4, -0.3, 3.0);
        let then = f.world_from_camera(0, &[0.0; 12]).inverse() * xw;
        f.predict_to(400_000_000);
        f.flush();
        f.r *= exp(&Vector3::new(0.05, -0.02, 0.03));
        f.p += world.rotation * Vector3::new(0.6, -0.3, 0.1);
        let now = f.world_from_camera(0, &[0.0; 12]).inverse() * xw;
        let z = Vector2::new(now.x / now.z, now.y / now.z);
        let zc = Vector2::new(then.x / then.z, then.y / then.z);
        (f, z, zc, xw.coords)
    }

    #[test]
    fn a_point_triangulated_from_a_clone_is_where_the_rays_meet() {
        let (f, xw) = filter_with_a_triangulated_point(Isometry3::identity());
        assert_eq!(f.points.len(), 1);
        let pt = &f.points[0];
        assert_eq!(pt.anchor_clone, None);
        let est = f.point_world_of(pt).expect("a camera");
        assert!((est - xw).norm() < 1e-9, "{est} against {xw}");
        // It enters correlated with the clone it was triangulated from:
        // the clone's position error moves the point's inverse depth.
        let n = f.dim();
        let cb = f.clone_base();
        let corr: f64 = (0..3).map(|d| f.cov[(n - 1, cb + 3 + d)].abs()).sum();
        assert!(corr > 1e-8, "no correlation with the clone: {corr}");
        assert!(f.cov.clone().cholesky().is_some());
    }

    #[test]
    fn a_triangulated_point_follows_the_world_it_was_seen_in() {
        // A world moved along an unobservable direction (shifted, turned
        // about gravity) gives the same point in the moved world, with the
        // same parameters and covariance: the initialisation tells the
        // filter nothing about where the world is.
        let (f, _) = filter_with_a_triangulated_point(Isometry3::identity());
        let g = Vector3::new(1.5, -2.0, -9.5).normalize();
        let n = f.dim();
        for world in [
            Isometry3::from_parts(
                Translation3::new(3.0, -1.0, 2.0),
                UnitQuaternion::identity(),
            ),
            Isometry3::from_parts(Translation3::identity(), exp(&(g * 2.5))),
        ] {
            let (moved, xw) = filter_with_a_triangulated_point(world);
            let p = &moved.points[0];
            let est = moved.point_world_of(p).expect("a camera");
            assert!((est - xw).norm() < 1e-9);
            assert!((p.y0 - f.points[0].y0).norm() < 1e-9);
            assert!((p.rho - f.points[0].rho).abs() < 1e-9);
            if world.rotation.angle() == 0.0 {
                let a = f.cov.view((n - 3, 0), (3, n));
                let b = moved.cov.view((n - 3, 0), (3, n));
                let d = (a - b).abs().max() / a.abs().max();
                // Central differences at a shifted position: rounding only.
                assert!(d < 1e-6, "{d}");
            }
        }
    }

    /// The point's world position and its covariance with the world
    /// position and with the body pose (numerical Jacobian of
    /// `point_world_of` over the whole error state).
    fn point_world_moments(
        f: &Filter,
        i: usize,
    ) -> (Vector3<f64>, Matrix3<f64>, SMatrix<f64, 3, 6>) {
        let n = f.dim();
        let x = f.point_world_of(&f.points[i]).expect("a camera");
        let mut j = DMatrix::zeros(3, n);
        let h = 1e-6;
        for c in 0..n {
            let mut dx = DVector::zeros(n);
            dx[c] = h;
            let mut a = f.clone();
            a.inject(&dx);
            let mut b = f.clone();
            b.inject(&(-dx));
            let d = (a.point_world_of(&a.points[i]).expect("a camera")
                - b.point_world_of(&b.points[i]).expect("a camera"))
                / (2.0 * h);
            j.set_column(c, &d);
        }
        let cov = f.covariance();
        let sxx = &j * &cov * j.transpose();
        let mut pose = SMatrix::<f64, 3, 6>::zeros();
        let jp = &j * &cov;
        for d in 0..3 {
            for c in 0..3 {
                pose[(d, c)] = jp[(d, TH + c)];
                pose[(d, 3 + c)] = jp[(d, POS + c)];
            }
        }
        (x, Matrix3::from_fn(|r, c| sxx[(r, c)]), pose)
    }

    /// The same world position, and to 10⁻⁵ the same covariance and
    /// covariance with the body pose.
    fn assert_same_moments(
        (x0, sxx0, pose0): (Vector3<f64>, Matrix3<f64>, SMatrix<f64, 3, 6>),
        (x1, sxx1, pose1): (Vector3<f64>, Matrix3<f64>, SMatrix<f64, 3, 6>),
    ) {
        assert_same_point((x0, sxx0), (x1, sxx1));
        for r in 0..3 {
            for c in 0..6 {
                assert!(
                    (pose1[(r, c)] - pose0[(r, c)]).abs() < 1e-5 * pose0.abs().max(),
                    "Σ_X,pose {pose0} → {pose1}"
                );
            }
        }
    }

    /// The same world position, and to 10⁻⁵ the same covariance.
    fn assert_same_point(
        (x0, sxx0): (Vector3<f64>, Matrix3<f64>),
        (x1, sxx1): (Vector3<f64>, Matrix3<f64>),
    ) {
        assert!((x1 - x0).norm() < 1e-12, "{x0} → {x1}");
        let rel = |a: f64, b: f64| (a - b).abs() / b.abs().max(1e-12);
        for r in 0..3 {
            for c in 0..3 {
                assert!(
                    rel(sxx1[(r, c)], sxx0[(r, c)]) < 1e-5,
                    "Σ_X {sxx0} → {sxx1}"
                );
            }
        }
    }

    #[test]
    fn a_point_anchored_again_when_its_clone_leaves_is_the_same_point() {
        let at_clone = || {
            let (mut f, _, zc, _) = filter_seeing_a_point_from_a_clone(Isometry3::identity());
            f.add_point_at_clone(0, 9, 0, zc, 2.5, 1.0);
            // Some updates, for correlations with everything.
            let z = f.predict_obs(&f.points[0], 0).expect("in front").h;
            let seen: HashMap<u64, [f64; 2]> = [(9, [z.x + 1e-3, z.y - 2e-3])].into();
            f.camera_update(0, &seen);
            f
        };
        let mut f = at_clone();
        assert_eq!(f.points[0].anchor_clone, Some(f.clones[0].id));
        let before = point_world_moments(&f, 0);
        f.reanchor(0);
        assert_eq!(f.points[0].anchor_clone, None);
        assert_eq!(f.stats.points_reanchored, 1);
        assert_same_moments(before, point_world_moments(&f, 0));
        assert!(f.cov.clone().cholesky().is_some());
        // And when the window pushes the clone out, the point stays.
        let mut g = at_clone();
        let (x0, sxx0, _) = point_world_moments(&g, 0);
        let window = g.cfg.clone_window;
        for step in 0..window {
            g.predict_to(800_000_000 + 600_000_000 * step as i64);
            g.flush();
            g.maybe_clone().expect("a clone");
        }
        assert_eq!(g.points[0].anchor_clone, None);
        let (x1, sxx1, _) = point_world_moments(&g, 0);
        // The prediction adds no uncertainty to a static point.
        assert_same_point((x0, sxx0), (x1, sxx1));
    }

    #[test]
    fn a_point_of_unknown_depth_moves_to_the_newest_clone_unchanged() {
        let (mut f, z, zc, _) = filter_seeing_a_point_from_a_clone(Isometry3::identity());
        f.add_point_at_clone(0, 9, 0, zc, 2.5, 1.0);
        // A second clone, where the body is now; no update has told the
        // depth.
        f.clones[0].stamp_ns -= (f.cfg.clone_interval_s * 1e9) as i64;
        f.maybe_clone().expect("a second clone");
        assert_eq!(f.clones.len(), 2);
        let before = point_world_moments(&f, 0);
        let seen_before = f.predict_obs(&f.points[0], 0).expect("in front").h;
        f.reanchor(0);
        assert_eq!(f.points[0].anchor_clone, Some(f.clones[1].id));
        assert_eq!(f.points[0].first, None);
        assert_eq!(f.stats.points_moved_to_newer_clone, 1);
        assert_eq!(f.stats.points_reanchored, 0);
        // The same point, seen where it was, with the same moments.
        let seen_after = f.predict_obs(&f.points[0], 0).expect("in front").h;
        assert!((seen_after - seen_before).norm() < 1e-12);
        assert!(
            (seen_after - z).norm() > 1e-3,
            "the observation differs from the truth"
        );
        assert_same_moments(before, point_world_moments(&f, 0));
        // Still a covariance (positive semi-definite: the new clone is a
        // copy of the pose, so not definite).
        let eig = f.cov.clone().symmetric_eigenvalues();
        assert!(eig.min() > -1e-12 * eig.max(), "{}", eig.min());
        let q = f.point_base();
        assert!(f.cov[(q + 2, q + 2)] > 0.5, "the depth is still unknown");
    }

    #[test]
    fn clones_come_and_go_with_their_window() {
        let mut f = moving_filter();
        let dt = (f.cfg.clone_interval_s * 1e9) as i64;
        for step in 1..=20 {
            f.stamp_ns = step * dt;
            f.flush();
            let id = f.maybe_clone().expect("due");
            assert_eq!(id, step as u64 - 1);
            // The same instant (another camera's frame) shares it.
            assert_eq!(f.maybe_clone(), Some(id));
            assert_eq!(f.clones.len(), (step as usize).min(f.cfg.clone_window));
            assert_eq!(f.dim(), CORE + 6 + 6 * f.clones.len());
        }
        // A clone copies the pose's error: same variance, full correlation.
        let j = f.clone_base() + 6 * (f.clones.len() - 1);
        for d in 0..6 {
            let src = [TH, TH + 1, TH + 2, POS, POS + 1, POS + 2][d];
            assert_eq!(f.cov[(j + d, j + d)], f.cov[(src, src)]);
            assert_eq!(f.cov[(j + d, src)], f.cov[(src, src)]);
        }
        f.stamp_ns += dt / 2;
        assert_eq!(f.maybe_clone(), None, "not due yet");
    }

    #[test]
    fn second_order_depth_terms_match_finite_differences() {
        // The terms `observe` adds for a point of uncertain depth are the
        // Gaussian second-order filter's, `½·tr(Hₐ·P)` to the prediction
        // and `½·tr(Hₐ·P·H_b·P)` to `S`, with Hₐ the Hessian of row a kept
        // on the log-depth's row and column. Here that Hessian comes from
        // second differences of the prediction itself.
        let mut f = moving_filter();
        let z = Vector2::new(0.1, -0.05);
        f.add_point(0, 7, z, 4.0, 0.6);
        f.flush();
        // A baseline since the point entered, and a position known to
        // 5 cm: the case where the mixed terms matter.
        f.p += Vector3::new(0.03, -0.01, 0.02);
        for d in 0..3 {
            f.cov[(POS + d, POS + d)] += 0.05 * 0.05;
        }
        f.pcc = f.cov.fixed_view::<CORE, CORE>(0, 0).into_owned();
        let second = f.observe(0, 0, z, None).expect("in front");
        let mut plain_filter = f.clone();
        plain_filter.cfg.depth_second_order = false;
        let plain = plain_filter.observe(0, 0, z, None).expect("in front");
        assert_eq!(plain.extra, Matrix2::zeros());
        let n = f.dim();
        let cols = &second.cols[..OBS_COLS_NO_CLONE];
        let rho_at = OBS_RHO;
        let h_at = |steps: &[(usize, f64)]| -> Vector2<f64> {
            let mut dx = DVector::zeros(n);
            for &(c, e) in steps {
                dx[cols[c]] += e;
            }
            let o = plain_filter.observe(0, 0, z, Some(&dx)).expect("in front");
            z - o.r
        };
        let eps = 1e-4;
        let mut hess = [SMatrix::<f64, OBS_COLS_NO_CLONE, OBS_COLS_NO_CLONE>::zeros(); 2];
        for c in 0..OBS_COLS_NO_CLONE {
            let v = if c == rho_at {
                (h_at(&[(c, eps)]) - 2.0 * h_at(&[]) + h_at(&[(c, -eps)])) / (eps * eps)
            } else {
                (h_at(&[(rho_at, eps), (c, eps)])
                    - h_at(&[(rho_at, eps), (c, -eps)])
                    - h_at(&[(rho_at, -eps), (c, eps)])
                    + h_at(&[(rho_at, -eps), (c, -eps)]))
                    / (4.0 * eps * eps)
            };
            for a in 0..2 {
                hess[a][(rho_at, c)] = v[a];
                hess[a][(c, rho_at)] = v[a];
            }
        }
        let p = SMatrix::<f64, OBS_COLS_NO_CLONE, OBS_COLS_NO_CLONE>::from_fn(|a, b| {
            f.cov[(cols[a], cols[b])]
        });
        for a in 0..2 {
            let shift = 0.5 * (hess[a] * p).trace();
            let got = plain.r[a] - second.r[a];
            assert!(
                (got - shift).abs() <= 1e-4 * shift.abs().max(1e-9),
                "row {a}: mean shift {got:e}, finite differences {shift:e}"
            );
            for b in 0..2 {
                let want = 0.5 * (hess[a] * p * hess[b] * p).trace();
                let got = second.extra[(a, b)];
                assert!(
                    (got - want).abs() <= 1e-4 * want.abs().max(1e-12),
                    "S[{a},{b}]: {got:e}, finite differences {want:e}"
                );
            }
        }
        // Here the terms are not negligible next to the first-order `S`.
        let h = SMatrix::<f64, 2, OBS_COLS_NO_CLONE>::from_fn(|a, c| second.h[a][c]);
        let first = h * p * h.transpose();
        assert!(second.extra.trace() > 0.2 * first.trace());
    }

    #[test]
    fn point_initialisation_jacobian_is_consistent_with_the_model() {
        // A point added from a noiseless observation predicts that same
        // observation, and its covariance is positive definite.
        let mut f = moving_filter();
        let z = Vector2::new(0.1, -0.05);
        f.add_point(0, 7, z, 4.0, 1.0);
        let pt = f.points[0].clone();
        let pred = f.predict_obs(&pt, 0).expect("in front");
        assert!((pred.h - z).norm() < 1e-12);
        assert!((pred.camera_m.z - 4.0).abs() < 1e-9);
        let n = f.dim();
        let block = f.cov.view((n - 3, n - 3), (3, 3)).into_owned();
        assert!(block.cholesky().is_some());
    }

    #[test]
    fn pixel_noise_maps_through_the_lens_to_normalised_coordinates() {
        // The moving filter's camera is EuRoC's cam0 (radial-tangential).
        let f = moving_filter();
        let m = &f.mounts[0];
        let intr = m.intrinsics;
        let var = f.cfg.pixel_sigma_px.powi(2);
        for z in [
            Vector2::new(0.0, 0.0),
            Vector2::new(0.3, -0.2),
            Vector2::new(-0.7, 0.45),
        ] {
            // The pixels' Jacobian by central differences of the
            // projection itself.
            let h = 1e-6;
            let mut j = Matrix2::zeros();
            for c in 0..2 {
                let mut a = z;
                let mut b = z;
                a[c] += h;
                b[c] -= h;
                let (pa, pb) = (
                    intr.normalized_to_pixel([a.x, a.y]),
                    intr.normalized_to_pixel([b.x, b.y]),
                );
                j[(0, c)] = (pa[0] - pb[0]) / (2.0 * h);
                j[(1, c)] = (pa[1] - pb[1]) / (2.0 * h);
            }
            // Pushed back through the Jacobian, the covariance is the
            // isotropic pixel noise again.
            let back = j * m.noise_at(&z) * j.transpose();
            assert!(
                (back - Matrix2::identity() * var).abs().max() < 1e-6 * var,
                "at {z:?}: {back}"
            );
        }
        // At the centre it is the focal length's σ; toward the corner the
        // barrel distortion compresses the image, so a pixel spans more.
        let centre = m.noise_at(&Vector2::zeros());
        assert!((centre[(0, 0)] - var / (intr.fx * intr.fx)).abs() < 1e-12 * var);
        let corner = m.noise_at(&Vector2::new(-0.7, 0.45));
        assert!(corner.determinant() > 2.0 * centre.determinant());
    }

    #[test]
    fn triangulation_refuses_tracks_no_static_point_explains() {
        let sn = 0.7 / 458.0;
        let x = Vector3::new(0.3, -0.2, 4.0);
        let first = (Vector3::zeros(), x.normalize());
        // A static point seen again from 0.5 m to the side.
        let cam = Isometry3::translation(0.5, 0.0, 0.0);
        let xc = x - Vector3::new(0.5, 0.0, 0.0);
        let z = Vector2::new(xc.x / xc.z, xc.y / xc.z);
        match triangulate(first, &cam, z, sn) {
            Triangulation::Depth(d) => assert!((d - 4.0).abs() < 1e-9, "depth {d}"),
            other => panic!("{other:?}"),
        }
        // The same parallax with the camera standing still: the track slid.
        let still = Isometry3::translation(1e-4, 0.0, 0.0);
        assert_eq!(
            triangulate(first, &still, z, sn),
            Triangulation::Inconsistent
        );
        // Moved across the epipolar line by 20 px: the rays miss.
        let off = Vector2::new(z.x, z.y + 20.0 / 458.0);
        assert_eq!(
            triangulate(first, &cam, off, sn),
            Triangulation::Inconsistent
        );
        // Too little baseline and parallax to say anything.
        let near = Isometry3::translation(1e-3, 0.0, 0.0);
        let xn = x - Vector3::new(1e-3, 0.0, 0.0);
        let zn = Vector2::new(xn.x / xn.z, xn.y / xn.z);
        assert_eq!(triangulate(first, &near, zn, sn), Triangulation::NoParallax);
    }

    #[test]
    fn gravity_norm_is_held() {
        let mut f = Filter::new(FilterConfig::default(), vec![]);
        let rest = ImuSample {
            stamp_ns: 0,
            gyro_rad_s: [0.0; 3],
            accel_m_s2: [0.0, 0.0, 9.81],
        };
        f.process_imu(&rest);
        f.gravity = Vector3::new(0.3, 0.2, -9.5);
        for i in 1..=20 {
            f.process_imu(&ImuSample {
                stamp_ns: i * 5_000_000,
                gyro_rad_s: [0.0; 3],
                accel_m_s2: [0.0, 0.0, 9.81],
            });
        }
        assert!(
            (f.gravity.norm() - 9.81).abs() < 1e-3,
            "{}",
            f.gravity.norm()
        );
    }
}
