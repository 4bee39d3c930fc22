//! # isfm-sim: the simulation platform (the paper's §4.1)
//!
//! Produces what a real rig would send — IMU samples and tracked features —
//! with the ground truth they came from, so that every other part of isfm
//! is tested against truth.
//!
//! - [`simulate`] runs a [`SimConfig`] in memory (fast: a minute of
//!   `generic` takes well under a second in release), for Monte Carlo
//!   loops; [`write_dataset`] writes a [`SimOutput`] in the EuRoC layout
//!   that `isfm run` reads. The same seed gives the same bytes.
//! - The world frame is the sim's own: z up, gravity `(0, 0, −9.81)` m/s².
//!   Ground truth is the IMU (body) pose in that world. (The estimator's
//!   world is its initial IMU frame; it relates the two itself.)
//! - Scenarios ([`Scenario`]): the paper's Fig. 1 circle, generic exciting
//!   motion, the degenerate motions of §3.4, and any TUM trajectory
//!   through a C2 spline on SE(3) ([`spline`]).
//!
//! Randomness comes from ChaCha8 seeded with [`SimConfig::seed`], one
//! stream per purpose (biases, IMU noise, points, tracks), so changing the
//! outlier fraction, say, leaves the IMU noise of a seed unchanged.
//!
//! ```
//! use isfm_sim::{simulate, Scenario, SimConfig};
//! // 2 s of the exciting motion, 10 % outlier tracks, seed 42.
//! let mut config = SimConfig::new(Scenario::Generic, 2.0, 42);
//! config.outlier_fraction = 0.1;
//! let sim = simulate(&config)?;
//! assert_eq!(sim.imu.len(), 401); // 200 Hz, both ends included
//! assert_eq!(sim.frames.len(), 41); // 20 Hz, one camera
//! // Every feature's track either follows a true point or is an outlier.
//! let f = &sim.frames[10].features[0];
//! let _point: Option<u64> = sim.track_points[&f.track_id];
//! # anyhow::Ok(())
//! ```
#![deny(missing_docs)]

pub mod cli;
pub mod imu;
pub mod jet;
pub mod kinematics;
pub mod motion;
pub mod service;
pub mod spline;
pub mod vision;

use anyhow::{bail, Context, Result};
use isfm_dataset::euroc::{self, TrackPoint, WorldPoint};
use isfm_dataset::tum::{self, StampedPose};
use isfm_dataset::yaml::{camera_sensor_yaml, imu_sensor_yaml};
use isfm_dataset::{CameraSensor, ImuNoise};
use isfm_proto::{CameraIntrinsics, Distortion, FeatureFrame, GroundTruth, ImuSample};
use motion::{AnalyticKind, Motion};
use nalgebra::{Isometry3, Matrix3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

pub use vision::VisionStats;

/// The motion to simulate.
#[derive(Clone, Debug, PartialEq)]
pub enum Scenario {
    /// The paper's Fig. 1: a vehicle on a horizontal circle of radius
    /// [`motion::CIRCLE_RADIUS_M`] (10 m) round the world origin,
    /// counter-clockwise, the IMU 0.5 m above the ground, x forward, z up.
    /// Still for 1 s, then speeds up smoothly over 10 s to 10 km/h
    /// (2.78 m/s, a lap every 22.6 s). The camera is 2 m above the IMU,
    /// looking left (toward the centre) and 15° down. Points fill a
    /// cylinder of radius 7 m and height 4 m round the centre (depths
    /// 3–17 m). `isfm sim` runs 60 s by default: 2.3 laps.
    Circle,
    /// "Sufficiently exciting" motion (§3.4, Fig. 4): a rig waved in front
    /// of a scene. Position and roll, pitch, yaw are sums of two
    /// sinusoids each (±0.5–1.2 m, ±15–30°, 0.09–0.53 Hz), faded in over
    /// 2 s after 1 s still. Non-constant acceleration, rotation about all
    /// three axes. The camera looks along world +x at points in the box
    /// x ∈ [3, 10], y ∈ [−6, 6], z ∈ [−4, 4] m.
    Generic,
    /// Degenerate: the generic motion restricted to the horizontal plane,
    /// rotating about the vertical only.
    Planar,
    /// Degenerate: constant velocity, 1.5 m/s along world +x (toward the
    /// points), no rotation, from the first sample on.
    Cruise,
    /// Degenerate: the generic rotation with no translation at all.
    Rotation,
    /// Degenerate: standing still at the generic scenario's rest pose.
    Still,
    /// A recorded TUM trajectory (`t tx ty tz qx qy qz qw`, extra columns
    /// ignored) through the spline of [`spline::Se3Spline`]: body = IMU,
    /// its world z up. Points are scattered in the view as needed.
    Trajectory(PathBuf),
}

impl FromStr for Scenario {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        Ok(match s {
            "circle" => Scenario::Circle,
            "generic" => Scenario::Generic,
            "planar" => Scenario::Planar,
            "cruise" => Scenario::Cruise,
            "rotation" => Scenario::Rotation,
            "still" => Scenario::Still,
            other => {
                return Err(format!(
                    "unknown scenario {other:?} (circle, generic, planar, cruise, rotation, still; \
                     a TUM file goes with --trajectory)"
                ))
            }
        })
    }
}

impl fmt::Display for Scenario {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Scenario::Circle => f.write_str("circle"),
            Scenario::Generic => f.write_str("generic"),
            Scenario::Planar => f.write_str("planar"),
            Scenario::Cruise => f.write_str("cruise"),
            Scenario::Rotation => f.write_str("rotation"),
            Scenario::Still => f.write_str("still"),
            Scenario::Trajectory(p) => write!(f, "trajectory:{}", p.display()),
        }
    }
}

/// Where the initial points are.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PointRegion {
    /// None: the field is made on demand (see [`PointField::min_visible`]).
    Empty,
    /// An axis-aligned box in the world, m.
    Box {
        /// Lower corner.
        min: [f64; 3],
        /// Upper corner.
        max: [f64; 3],
    },
    /// A vertical cylinder in the world, m.
    Cylinder {
        /// Axis position (x, y).
        centre: [f64; 2],
        /// Radius.
        radius: f64,
        /// Bottom.
        z_min: f64,
        /// Top.
        z_max: f64,
    },
}

/// The point field and the visibility limits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PointField {
    /// Where the initial points are, uniformly.
    pub region: PointRegion,
    /// How many initial points.
    pub count: usize,
    /// When fewer points than this are visible in a camera frame, new ones
    /// are scattered in its view (up to 1.5× this), at depths
    /// `spawn_depth_m`: every frame of every scenario sees enough points.
    pub min_visible: usize,
    /// Depth range of scattered points, m.
    pub spawn_depth_m: (f64, f64),
    /// Points nearer than this (along the optical axis) are not seen, m.
    pub min_depth_m: f64,
    /// Points farther than this are not seen, m.
    pub max_range_m: f64,
}

/// Everything a run depends on. [`SimConfig::new`] gives the documented
/// defaults; change fields freely before [`simulate`].
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    /// The motion.
    pub scenario: Scenario,
    /// Seconds simulated (the last IMU sample is at or before this).
    pub duration_s: f64,
    /// Seed of every random choice.
    pub seed: u64,
    /// IMU rate, Hz (default 200).
    pub imu_rate_hz: f64,
    /// Camera rate, Hz, all cameras (default 20).
    pub camera_rate_hz: f64,
    /// IMU noise densities (default [`ImuNoise::EUROC`]); `rate_hz` is
    /// replaced by `imu_rate_hz`.
    pub noise: ImuNoise,
    /// Gyroscope bias at the start, rad/s (default: seeded, each axis
    /// N(0, 0.003²), about 0.005 rad/s in norm).
    pub gyro_bias_rad_s: [f64; 3],
    /// Accelerometer bias at the start, m/s² (default: seeded, each axis
    /// N(0, 0.03²), about 0.05 m/s² in norm).
    pub accel_bias_m_s2: [f64; 3],
    /// Pixel noise σ per axis, px (default 0.5).
    pub pixel_sigma_px: f64,
    /// The cameras with their TRUE calibration (default: one EuRoC cam0,
    /// mounted as the scenario says).
    pub cameras: Vec<CameraSensor>,
    /// Fraction of tracks that are gross outliers (default 0).
    pub outlier_fraction: f64,
    /// Windows `(start_s, length_s)` without any feature (default none).
    pub dropouts: Vec<(f64, f64)>,
    /// Most features per image, like a tracker's target (default 150).
    pub max_features: usize,
    /// Mean track lifetime, frames: a track ends at random with
    /// probability 1/this per frame (default 60, 3 s at 20 Hz), besides
    /// ending when its point leaves the view.
    pub mean_track_len: f64,
    /// Longest track, frames (default 300).
    pub max_track_len: Option<usize>,
    /// Chance per frame that a visible, untracked point is picked up
    /// (default 0.3), so tracks start staggered as with a real detector.
    pub detect_probability: f64,
    /// Frames before a point whose track ended may be tracked again
    /// (under a new id; default 5).
    pub redetect_cooldown_frames: u64,
    /// The point field and visibility limits (per scenario).
    pub points: PointField,
    /// No random noise: IMU white noise, bias random walk and pixel noise
    /// are zero. The constant initial biases stay (set them to zero for
    /// perfect readings); outlier tracks stay if asked for.
    pub noiseless: bool,
    /// Stamp of the first sample, ns (default: 0, or a trajectory file's
    /// stamp at `start_s` so that its ground truth lines up with the file).
    pub start_stamp_ns: Option<i64>,
    /// How far into the motion the run starts, s (default 0): above the
    /// standstill at its start, the run begins in motion, as a user's
    /// recording seldom starts at rest.
    pub start_s: f64,
    /// The cameras' clock behind the IMU's, s (default 0): an image taken
    /// at IMU time `t` is stamped `t − time_offset_s` (so that
    /// `t_imu = t_cam + time_offset_s`, Kalibr's `timeshift_cam_imu`).
    pub time_offset_s: f64,
    /// The cameras after the first see only what the first tracks, under
    /// the first's track ids, as a stereo tracker that matches each of the
    /// first camera's features into the others gives (isfm's
    /// `StereoKltTracker`); off, each camera tracks on its own, with ids of
    /// its own.
    pub matched_cameras: bool,
    /// A recorded trajectory's positions low-passed at this frequency, Hz
    /// (0: the spline passes through them; see
    /// [`spline::Se3Spline::from_tum_lowpassed`]).
    pub trajectory_lowpass_hz: f64,
    /// Rotor vibration added to the accelerometer, RMS per axis, m/s²
    /// (see [`imu::Vibration`]; default 0).
    pub vibration_accel_m_s2: f64,
    /// The same for the gyro, rad/s.
    pub vibration_gyro_rad_s: f64,
}

/// EuRoC MAV cam0's `T_BS` (V1_01 calibration), the default mounting of
/// every scenario but the circle.
pub fn euroc_cam0_body_from_camera() -> Isometry3<f64> {
    rigid(&[
        0.0148655429818,
        -0.999880929698,
        0.00414029679422,
        -0.0216401454975,
        0.999557249008,
        0.0149672133247,
        0.025715529948,
        -0.064676986768,
        -0.0257744366974,
        0.00375618835797,
        0.999660727178,
        0.00981073058949,
    ])
}

/// EuRoC MAV cam1's `T_BS`: the right camera of the stereo pair (11 cm).
pub fn euroc_cam1_body_from_camera() -> Isometry3<f64> {
    rigid(&[
        0.0125552670891,
        -0.999755099723,
        0.0182237714554,
        -0.0198435579556,
        0.999598781151,
        0.0130119051815,
        0.0251588363115,
        0.0453689425024,
        -0.0253898008918,
        0.0179005838253,
        0.999517347078,
        0.00786212447038,
    ])
}

/// EuRoC MAV cam1's intrinsics.
pub fn euroc_cam1_intrinsics() -> CameraIntrinsics {
    CameraIntrinsics {
        width: 752,
        height: 480,
        fx: 457.587,
        fy: 456.134,
        cx: 379.999,
        cy: 255.238,
        distortion: Distortion::RadTan {
            k1: -0.28368365,
            k2: 0.07451284,
            p1: -0.00010473,
            p2: -3.5559070e-05,
        },
    }
}

/// A rigid transform from its top three rows (printed rotations are a
/// little off orthonormal: project onto SO(3)).
fn rigid(m: &[f64; 12]) -> Isometry3<f64> {
    let mut h = Matrix4::identity();
    for r in 0..3 {
        for c in 0..4 {
            h[(r, c)] = m[4 * r + c];
        }
    }
    let rot: Matrix3<f64> = h.fixed_view::<3, 3>(0, 0).into_owned();
    let rot = Rotation3::from_matrix_eps(&rot, 1e-12, 100, Rotation3::identity());
    Isometry3::from_parts(
        Translation3::new(h[(0, 3)], h[(1, 3)], h[(2, 3)]),
        UnitQuaternion::from_rotation_matrix(&rot),
    )
}

/// The circle's camera mounting: 2 m above the IMU, optical axis toward
/// body +y (the circle's centre, left of the heading) tilted
/// `CIRCLE_CAMERA_TILT_DEG` down; image right = body +x (forward).
pub fn circle_body_from_camera() -> Isometry3<f64> {
    let (s, c) = CIRCLE_CAMERA_TILT_DEG.to_radians().sin_cos();
    // Columns: camera x, y (image down), z (optical axis) in body axes.
    let r = Matrix3::new(1.0, 0.0, 0.0, 0.0, -s, c, 0.0, -c, -s);
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, 2.0),
        UnitQuaternion::from_matrix(&r),
    )
}

/// 1σ per axis of the gyro bias a seed draws, rad/s (`--gyro-bias`).
pub const GYRO_BIAS_SIGMA_RAD_S: f64 = 0.003;
/// 1σ per axis of the accelerometer bias a seed draws, m/s²
/// (`--accel-bias`).
pub const ACCEL_BIAS_SIGMA_M_S2: f64 = 0.03;

/// Where a recorded trajectory's positions are low-passed by default, Hz
/// (`--trajectory-lowpass`): chosen against a real IMU on the same flight
/// (`docs/experiments.md`).
pub const TRAJECTORY_LOWPASS_HZ: f64 = 25.0;

/// Downward tilt of the circle's camera, degrees.
pub const CIRCLE_CAMERA_TILT_DEG: f64 = 15.0;

impl SimConfig {
    /// The defaults for a scenario (see the field docs and [`Scenario`]).
    pub fn new(scenario: Scenario, duration_s: f64, seed: u64) -> SimConfig {
        let mut bias_rng = stream(seed, 0);
        let mut draw = |s: f64| -> [f64; 3] {
            let v: [f64; 3] = [
                bias_rng.sample(StandardNormal),
                bias_rng.sample(StandardNormal),
                bias_rng.sample(StandardNormal),
            ];
            [v[0] * s, v[1] * s, v[2] * s]
        };
        let gyro_bias_rad_s = draw(GYRO_BIAS_SIGMA_RAD_S);
        let accel_bias_m_s2 = draw(ACCEL_BIAS_SIGMA_M_S2);
        let body_from_camera = match scenario {
            Scenario::Circle => circle_body_from_camera(),
            _ => euroc_cam0_body_from_camera(),
        };
        let points = default_points(&scenario, duration_s);
        SimConfig {
            scenario,
            duration_s,
            seed,
            imu_rate_hz: 200.0,
            camera_rate_hz: 20.0,
            noise: ImuNoise::EUROC,
            gyro_bias_rad_s,
            accel_bias_m_s2,
            pixel_sigma_px: 0.5,
            cameras: vec![CameraSensor {
                intrinsics: CameraIntrinsics::euroc_cam0(),
                body_from_camera,
                rate_hz: 20.0,
            }],
            outlier_fraction: 0.0,
            dropouts: Vec::new(),
            max_features: 150,
            mean_track_len: 60.0,
            max_track_len: Some(300),
            detect_probability: 0.3,
            redetect_cooldown_frames: 5,
            points,
            noiseless: false,
            start_stamp_ns: None,
            start_s: 0.0,
            time_offset_s: 0.0,
            matched_cameras: false,
            trajectory_lowpass_hz: TRAJECTORY_LOWPASS_HZ,
            vibration_accel_m_s2: 0.0,
            vibration_gyro_rad_s: 0.0,
        }
    }

    /// Adds a second camera, 11 cm to the right of the first (EuRoC's
    /// stereo pair for the EuRoC mounting: cam1's true calibration).
    pub fn with_stereo(mut self) -> SimConfig {
        let cam0 = self.cameras[0].clone();
        let cam1 = if cam0.body_from_camera == euroc_cam0_body_from_camera() {
            CameraSensor {
                intrinsics: euroc_cam1_intrinsics(),
                body_from_camera: euroc_cam1_body_from_camera(),
                rate_hz: cam0.rate_hz,
            }
        } else {
            CameraSensor {
                body_from_camera: cam0.body_from_camera * Translation3::new(0.11, 0.0, 0.0),
                ..cam0
            }
        };
        self.cameras.truncate(1);
        self.cameras.push(cam1);
        self
    }

    /// Zero IMU biases (with [`SimConfig::noiseless`], perfect readings).
    pub fn without_bias(mut self) -> SimConfig {
        self.gyro_bias_rad_s = [0.0; 3];
        self.accel_bias_m_s2 = [0.0; 3];
        self
    }
}

/// The point field each scenario starts with.
fn default_points(scenario: &Scenario, duration_s: f64) -> PointField {
    let scene_box = PointRegion::Box {
        min: [3.0, -6.0, -4.0],
        max: [10.0, 6.0, 4.0],
    };
    let base = PointField {
        region: scene_box,
        count: 1500,
        min_visible: 150,
        spawn_depth_m: (3.0, 10.0),
        min_depth_m: 0.3,
        max_range_m: 30.0,
    };
    match scenario {
        Scenario::Circle => PointField {
            region: PointRegion::Cylinder {
                centre: [0.0, 0.0],
                radius: 7.0,
                z_min: 0.0,
                z_max: 4.0,
            },
            count: 1200,
            spawn_depth_m: (4.0, 16.0),
            ..base
        },
        Scenario::Cruise => {
            // A corridor of points along the whole drive and beyond the
            // last view (max_range ahead).
            let len = motion::CRUISE_SPEED_M_S * duration_s.max(0.0) + 27.0;
            PointField {
                region: PointRegion::Box {
                    min: [-2.0, -6.0, -3.0],
                    max: [len - 2.0, 6.0, 3.0],
                },
                count: (25.0 * len) as usize,
                spawn_depth_m: (3.0, 20.0),
                ..base
            }
        }
        Scenario::Trajectory(_) => PointField {
            region: PointRegion::Empty,
            count: 0,
            spawn_depth_m: (1.0, 8.0),
            max_range_m: 15.0,
            ..base
        },
        _ => base,
    }
}

/// A simulated run, in memory.
#[derive(Clone, Debug)]
pub struct SimOutput {
    /// The configuration it came from.
    pub config: SimConfig,
    /// IMU samples, time order.
    pub imu: Vec<ImuSample>,
    /// Every camera's feature frames, ordered by (time, camera). During a
    /// dropout the frames are there with no features (a features.csv
    /// cannot hold an empty frame, so the files just lack them).
    pub frames: Vec<FeatureFrame>,
    /// Ground truth at every IMU sample, with the true biases.
    pub groundtruth: Vec<GroundTruth>,
    /// The points, world frame; `id` = index.
    pub points: Vec<WorldPoint>,
    /// Track id → the point it follows (`None`: a gross outlier track).
    pub track_points: HashMap<u64, Option<u64>>,
    /// The TRUE calibration of each camera (rate set to the camera rate).
    pub cameras: Vec<CameraSensor>,
    /// The IMU noise densities (rate = IMU rate). In a noiseless run these
    /// are still the configured ones, which a filter can use for tuning.
    pub noise: ImuNoise,
    /// Gravity in the world, m/s².
    pub gravity_world_m_s2: [f64; 3],
    /// What the camera synthesis measured.
    pub stats: VisionStats,
}

impl SimOutput {
    /// The ground truth at an exact stamp (every IMU stamp; camera stamps
    /// too when the IMU rate is a multiple of the camera rate, as by
    /// default). For other times, evaluate [`motion()`] instead.
    pub fn groundtruth_at(&self, stamp_ns: i64) -> Option<&GroundTruth> {
        self.groundtruth
            .binary_search_by_key(&stamp_ns, |g| g.stamp_ns)
            .ok()
            .map(|i| &self.groundtruth[i])
    }
}

fn stream(seed: u64, purpose: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(purpose);
    rng
}

/// The trajectory of a configuration.
pub fn motion(config: &SimConfig) -> Result<Motion> {
    let kind = match &config.scenario {
        Scenario::Trajectory(path) => {
            return Ok(Motion::Spline(Box::new(
                spline::Se3Spline::from_tum_lowpassed(path, config.trajectory_lowpass_hz)?,
            )))
        }
        Scenario::Circle => {
            return Ok(Motion::Analytic {
                kind: AnalyticKind::Circle,
                base: UnitQuaternion::identity(),
            })
        }
        Scenario::Generic => AnalyticKind::Generic,
        Scenario::Planar => AnalyticKind::Planar,
        Scenario::Cruise => AnalyticKind::Cruise,
        Scenario::Rotation => AnalyticKind::Rotation,
        Scenario::Still => AnalyticKind::Still,
    };
    // The rest attitude points cam0 at the scene, whatever its mounting.
    let cam0 = config
        .cameras
        .first()
        .map(|c| c.body_from_camera.rotation)
        .unwrap_or_else(|| euroc_cam0_body_from_camera().rotation);
    Ok(Motion::Analytic {
        kind,
        base: motion::attitude_looking_along_x(&cam0),
    })
}

/// Runs a configuration.
pub fn simulate(config: &SimConfig) -> Result<SimOutput> {
    simulate_with_progress(config, &mut |_| {})
}

/// [`simulate`], calling `progress` with the fraction done (0 to 1).
pub fn simulate_with_progress(
    config: &SimConfig,
    progress: &mut dyn FnMut(f64),
) -> Result<SimOutput> {
    validate(config)?;
    let motion = motion(config)?;
    if let Some(max) = motion.max_duration_s().map(|d| d - config.start_s) {
        if config.duration_s > max + 1e-9 {
            bail!(
                "{}: the trajectory lasts {max:.3} s, {:.3} s asked for",
                config.scenario,
                config.duration_s
            );
        }
    }
    let start_stamp_ns = config.start_stamp_ns.unwrap_or(match &motion {
        Motion::Spline(s) => s.start_stamp_ns() + (config.start_s * 1e9).round() as i64,
        _ => 0,
    });
    let motion = if config.start_s > 0.0 {
        Motion::Late {
            motion: Box::new(motion),
            start_s: config.start_s,
        }
    } else {
        motion
    };
    let mut noise = config.noise;
    noise.rate_hz = config.imu_rate_hz;
    let active_noise = if config.noiseless {
        ImuNoise {
            gyro_noise_density: 0.0,
            gyro_random_walk: 0.0,
            accel_noise_density: 0.0,
            accel_random_walk: 0.0,
            rate_hz: config.imu_rate_hz,
        }
    } else {
        noise
    };
    let count = |rate: f64| (config.duration_s * rate + 1e-9).floor() as u64 + 1;
    let spec = imu::ImuSpec {
        rate_hz: config.imu_rate_hz,
        count: count(config.imu_rate_hz),
        noise: active_noise,
        gyro_bias: Vector3::from(config.gyro_bias_rad_s),
        accel_bias: Vector3::from(config.accel_bias_m_s2),
        start_stamp_ns,
        vibration: if config.noiseless {
            imu::Vibration::default()
        } else {
            imu::Vibration {
                accel_rms_m_s2: config.vibration_accel_m_s2,
                gyro_rms_rad_s: config.vibration_gyro_rad_s,
                seed: config.seed,
            }
        },
    };
    // The IMU is about a tenth of the work, the cameras the rest.
    let (imu, groundtruth) =
        imu::synthesize(&motion, &spec, &mut stream(config.seed, 1), &mut |f| {
            progress(0.1 * f)
        });
    let mut cameras = config.cameras.clone();
    for c in &mut cameras {
        c.rate_hz = config.camera_rate_hz;
    }
    let initial = vision::initial_points(&config.points, &mut stream(config.seed, 2));
    let vision = vision::synthesize(
        config,
        &cameras,
        &|t| imu::pose_at(&motion, t),
        initial,
        count(config.camera_rate_hz),
        start_stamp_ns,
        &mut stream(config.seed, 3),
        &mut stream(config.seed, 4),
        &mut |f| progress(0.1 + 0.9 * f),
    );
    progress(1.0);
    Ok(SimOutput {
        config: config.clone(),
        imu,
        frames: vision.frames,
        groundtruth,
        points: vision.points,
        track_points: vision.track_points,
        cameras,
        noise,
        gravity_world_m_s2: imu::GRAVITY_WORLD_M_S2,
        stats: vision.stats,
    })
}

fn validate(c: &SimConfig) -> Result<()> {
    let positive = |x: f64| x.is_finite() && x > 0.0;
    if !(c.duration_s.is_finite() && c.duration_s >= 0.0) {
        bail!(
            "duration must be a non-negative number of seconds, not {}",
            c.duration_s
        );
    }
    if !positive(c.imu_rate_hz) || !positive(c.camera_rate_hz) {
        bail!("IMU and camera rates must be positive");
    }
    if !(c.start_s.is_finite() && c.start_s >= 0.0) {
        bail!(
            "the start must be a non-negative number of seconds, not {}",
            c.start_s
        );
    }
    if !(c.time_offset_s.is_finite() && c.time_offset_s.abs() < 1.0) {
        bail!(
            "the camera-IMU time offset must be under a second, not {} s",
            c.time_offset_s
        );
    }
    if !(0.0..=1.0).contains(&c.outlier_fraction) {
        bail!(
            "the outlier fraction must be in [0, 1], not {}",
            c.outlier_fraction
        );
    }
    if !(c.pixel_sigma_px.is_finite() && c.pixel_sigma_px >= 0.0) {
        bail!("pixel noise must be ≥ 0");
    }
    if c.cameras.is_empty() || c.cameras.len() > 8 {
        bail!("1 to 8 cameras, not {}", c.cameras.len());
    }
    if c.dropouts
        .iter()
        .any(|&(s, l)| !(s.is_finite() && l.is_finite() && l >= 0.0))
    {
        bail!("a dropout is (start_s, length_s) with a non-negative length");
    }
    let p = &c.points;
    let ordered = positive(p.min_depth_m)
        && p.max_range_m > p.min_depth_m
        && p.spawn_depth_m.0 >= p.min_depth_m
        && p.spawn_depth_m.1 >= p.spawn_depth_m.0;
    if !ordered {
        bail!(
            "point field depths must satisfy 0 < min_depth ≤ spawn depths, min_depth < max_range"
        );
    }
    Ok(())
}

/// Writes a run in the EuRoC layout under `out`:
///
/// ```text
/// out/mav0/imu0/{data.csv, sensor.yaml}
/// out/mav0/cam{n}/{sensor.yaml (TRUE T_BS), features.csv, tracks.csv}
/// out/mav0/state_groundtruth_estimate0/data.csv
/// out/mav0/points0/data.csv
/// out/groundtruth.tum          IMU pose in the sim's world, at IMU rate
/// out/sim.txt                  the configuration, for the record
/// ```
pub fn write_dataset(out: &Path, sim: &SimOutput) -> Result<()> {
    let mav0 = out.join("mav0");
    let imu0 = mav0.join("imu0");
    euroc::write_imu(&imu0.join("data.csv"), &sim.imu)?;
    // A YAML plain scalar: no ": " or " #" may appear in it (a file name
    // could bring them), so keep only the scenario's name.
    let scenario = match &sim.config.scenario {
        Scenario::Trajectory(_) => "trajectory".to_string(),
        s => s.to_string(),
    };
    let comment = format!(
        "isfm-sim {scenario} seed {} (densities in the EuRoC/Kalibr convention)",
        sim.config.seed
    );
    euroc::write_file(
        &imu0.join("sensor.yaml"),
        imu_sensor_yaml(&sim.noise, &comment).as_bytes(),
    )?;
    for (n, cam) in sim.cameras.iter().enumerate() {
        let dir = mav0.join(format!("cam{n}"));
        let comment = format!(
            "isfm-sim {scenario} seed {}, the TRUE calibration",
            sim.config.seed
        );
        euroc::write_file(
            &dir.join("sensor.yaml"),
            camera_sensor_yaml(cam, &comment).as_bytes(),
        )?;
        let frames: Vec<FeatureFrame> = sim
            .frames
            .iter()
            .filter(|f| f.camera as usize == n)
            .cloned()
            .collect();
        euroc::write_features(&dir.join("features.csv"), &frames)?;
        let mut ids: Vec<u64> = frames
            .iter()
            .flat_map(|f| f.features.iter().map(|x| x.track_id))
            .collect();
        ids.sort_unstable();
        ids.dedup();
        let tracks: Vec<TrackPoint> = ids
            .into_iter()
            .map(|id| TrackPoint {
                track_id: id,
                point_id: sim.track_points.get(&id).copied().flatten(),
            })
            .collect();
        euroc::write_tracks(&dir.join("tracks.csv"), &tracks)?;
    }
    euroc::write_groundtruth(
        &mav0.join("state_groundtruth_estimate0").join("data.csv"),
        &sim.groundtruth,
    )?;
    euroc::write_points(&mav0.join("points0").join("data.csv"), &sim.points)?;
    let poses: Vec<StampedPose> = sim
        .groundtruth
        .iter()
        .map(|g| {
            Ok(StampedPose {
                stamp_ns: g.stamp_ns,
                world_from_body: g
                    .world_from_body
                    .to_nalgebra()
                    .context("non-finite ground truth pose")?,
            })
        })
        .collect::<Result<_>>()?;
    tum::write(&out.join("groundtruth.tum"), &poses)?;
    euroc::write_file(
        &out.join("sim.txt"),
        format!("{:#?}\n", sim.config).as_bytes(),
    )?;
    Ok(())
}
