//! What the filter is told before it starts: noise models, the prior on
//! each camera's mounting, gravity, and how each of its parts behaves —
//! one options struct per part, so that a part's knobs are read together
//! (and a configuration file has a section per part).

use isfm_proto::camera::CameraIntrinsics;
pub use isfm_proto::ImuNoise;
use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};

/// The prior on one camera's mounting (`body_from_camera`, EuRoC's `T_BS`).
#[derive(Clone, Debug)]
pub struct CameraPrior {
    /// Camera index, as in the feature frames.
    pub camera: u8,
    /// Where the filter starts.
    pub body_from_camera: Isometry3<f64>,
    /// 1σ of the rotation, per axis, radians.
    pub rotation_sigma_rad: f64,
    /// 1σ of the translation, per axis, metres.
    pub translation_sigma_m: f64,
    /// The camera's intrinsics (not estimated: the filter is given them),
    /// to turn the tracker's pixel noise into the normalised coordinates
    /// the filter works in. The lens's distortion matters there: a pixel
    /// near the corner of a wide-angle lens spans more normalised distance
    /// than one at the centre.
    pub intrinsics: CameraIntrinsics,
}

impl CameraPrior {
    /// Camera `camera` with intrinsics `intrinsics`, starting at
    /// `body_from_camera` known to `rotation_sigma_rad` and
    /// `translation_sigma_m` (per axis).
    pub fn new(
        camera: u8,
        intrinsics: CameraIntrinsics,
        body_from_camera: Isometry3<f64>,
        rotation_sigma_rad: f64,
        translation_sigma_m: f64,
    ) -> CameraPrior {
        CameraPrior {
            camera,
            body_from_camera,
            rotation_sigma_rad,
            translation_sigma_m,
            intrinsics,
        }
    }
}

/// How the gravity state starts.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum GravityPrior {
    /// From the first accelerometer readings, assuming the vehicle does not
    /// accelerate much at the start; `sigma` per axis, m/s².
    FromAccelerometer {
        /// 1σ per axis, m/s².
        sigma_m_s2: f64,
    },
    /// Known, in the filter's world frame (the IMU frame at start).
    Known {
        /// Gravity in the world frame, m/s².
        gravity_world_m_s2: Vector3<f64>,
        /// 1σ per axis, m/s².
        sigma_m_s2: f64,
    },
}

/// Every tuning of the filter, with defaults for an EuRoC-class IMU and a
/// 752×480 camera.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FilterConfig {
    /// The IMU's noise model and rate (its white noise sets the IMU
    /// update's noise, its bias random walks the biases' process noise).
    pub imu: ImuNoise,
    /// The motion model's random walks (paper §4).
    pub motion: MotionModel,
    /// Gravity: how it starts, its norm, its random walk.
    pub gravity: GravityOptions,
    /// The cameras' mountings as states.
    pub mounting: MountingOptions,
    /// The camera-IMU time offset as a state.
    pub time_offset: TimeOffsetOptions,
    /// The uncertainty of the motion and biases at the start.
    pub initial: InitialUncertainty,
    /// The camera update: pixel noise and the robust gates.
    pub camera: CameraOptions,
    /// Which tracks become points in the state, and how.
    pub points: PointOptions,
    /// The pose clones.
    pub clones: CloneOptions,
    /// The tracks that are not points, through the clones that saw them.
    pub window: crate::update::window::WindowOptions,
    /// The standstill detector and its zero-velocity update.
    pub stillness: StillnessOptions,
    /// When the status flags say a quantity is not to be trusted yet.
    pub health: HealthOptions,
    /// The noise the filter learns from its innovations.
    pub adapt: crate::adaptation::AdaptationOptions,
    /// Seed of the RANSAC's sampling.
    pub seed: u64,
}

/// The random walks of the paper's motion model: the angular
/// acceleration and the translational jerk are Brownian motions.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MotionModel {
    /// Density of the random walk of the angular acceleration `w`
    /// (paper §4: `w(t+1) = w(t) + n_w`), rad/s³/√Hz. Large: the gyro at
    /// 200 Hz pins ω, and a small value would make the model lag real
    /// motion.
    pub angular_accel_random_walk: f64,
    /// Density of the random walk of the translational jerk `ξ`, m/s⁴/√Hz,
    /// while the accelerometer shows smooth motion: the floor of the
    /// density measured from it (see [`crate::roughness`]). Hand-held and
    /// multicopter motion measure one to two orders of magnitude more.
    pub jerk_random_walk: f64,
    /// The ceiling of that measured density, m/s⁴/√Hz: a burst of bad
    /// accelerometer samples must not let the acceleration go anywhere.
    /// Equal to `jerk_random_walk`, the density is fixed.
    pub jerk_random_walk_max: f64,
    /// How long the accelerometer's roughness is averaged over, s.
    pub jerk_roughness_window_s: f64,
}

impl Default for MotionModel {
    fn default() -> Self {
        MotionModel {
            angular_accel_random_walk: 20.0,
            jerk_random_walk: 40.0,
            jerk_random_walk_max: 4000.0,
            jerk_roughness_window_s: 0.3,
        }
    }
}

/// Gravity as a state (paper §3.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GravityOptions {
    /// How gravity starts.
    pub prior: GravityPrior,
    /// Norm of gravity, m/s² (the pseudo-measurement `‖γ‖`).
    pub norm_m_s2: f64,
    /// 1σ of that pseudo-measurement, m/s²: how well the local gravity's
    /// norm is known. Measured at the start, and again only when the
    /// filter's σ of the norm grows past twice this (see the IMU update for
    /// why not at every sample).
    pub norm_sigma_m_s2: f64,
    /// Random walk of gravity, m/s²/√s.
    pub random_walk: f64,
    /// With gravity from the accelerometer: the filter starts after this
    /// much IMU, s, from the mean of its readings over it (turned into the
    /// first sample's frame by the gyro when the body moves). A run that starts in motion reads its first acceleration as
    /// part of gravity; one reading of a walk can be tens of degrees off
    /// the vertical, far outside any prior a filter can linearise about.
    /// 0: the first reading alone.
    pub initial_window_s: f64,
    /// When the readings of that window show the body moving: the filter
    /// waits for this much IMU instead, s. Turned into the first sample's
    /// frame, the readings' mean is gravity plus the body's mean
    /// acceleration over the window, its change of velocity over its
    /// length; over a quarter of a second that was metres per second
    /// squared on a walk, and gravity's error went into both biases at
    /// many σ. Below `initial_window_s`, `initial_window_s`. Neither
    /// window applies to a known gravity: the filter starts at once.
    pub initial_window_moving_s: f64,
}

impl Default for GravityOptions {
    fn default() -> Self {
        GravityOptions {
            prior: GravityPrior::FromAccelerometer { sigma_m_s2: 0.5 },
            norm_m_s2: 9.81,
            norm_sigma_m_s2: 0.01,
            random_walk: 0.0,
            initial_window_s: 0.25,
            initial_window_moving_s: 3.0,
        }
    }
}

/// Each camera's mounting on the IMU, a state (paper §3.2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MountingOptions {
    /// Random walk of each camera's mounting rotation, rad/√s (the paper's
    /// `Ω_cb(t+1) = Ω_cb(t) + n`): it keeps a linearisation error made
    /// early, while the mounting was poorly known, from being locked in by
    /// an over-confident covariance.
    pub rotation_random_walk: f64,
    /// Random walk of each camera's mounting translation, m/√s.
    pub translation_random_walk: f64,
}

impl Default for MountingOptions {
    fn default() -> Self {
        MountingOptions {
            rotation_random_walk: 1e-4,
            translation_random_walk: 5e-4,
        }
    }
}

/// The camera-IMU time offset (one for the rig), beyond the paper: the
/// cameras' and the IMU's clocks seldom agree to the millisecond, and at
/// 1 rad/s every 10 ms of disagreement is a 0.6° error of every image's
/// pose. An image stamped `t` is taken at IMU time `t + offset` (Kalibr's
/// `timeshift_cam_imu`, OpenVINS's `calib_camimu_dt`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TimeOffsetOptions {
    /// Estimate it; if not, it stays where it starts, its uncertainty
    /// (`sigma_s`) still counted in every image's innovation.
    pub estimate: bool,
    /// Where it starts, s.
    pub initial_s: f64,
    /// 1σ of the start, s.
    pub sigma_s: f64,
}

impl Default for TimeOffsetOptions {
    fn default() -> Self {
        TimeOffsetOptions {
            estimate: true,
            initial_s: 0.0,
            sigma_s: 0.02,
        }
    }
}

/// The motion and biases at the first IMU sample, and how uncertain they
/// are (the pose is `R(0) = I, T(0) = 0` exactly, by definition of the
/// world). A start from another estimator's state (or the truth) sets the
/// values; the defaults are a start from rest, biases unknown.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitialUncertainty {
    /// The initial velocity in the world (the IMU frame at the first
    /// sample), m/s.
    pub velocity_m_s: [f64; 3],
    /// The initial gyro bias, rad/s.
    pub gyro_bias_rad_s: [f64; 3],
    /// The initial accelerometer bias, m/s².
    pub accel_bias_m_s2: [f64; 3],
    /// 1σ of the initial velocity, m/s, per axis.
    pub velocity_sigma_m_s: f64,
    /// 1σ of the initial acceleration beyond what gravity's and the
    /// accelerometer bias's uncertainty give it (the first sample is
    /// `α − γ` plus the bias), m/s², per axis.
    pub accel_sigma_m_s2: f64,
    /// 1σ of the initial gyro bias, rad/s, per axis.
    pub gyro_bias_sigma_rad_s: f64,
    /// 1σ of the initial accelerometer bias, m/s², per axis.
    pub accel_bias_sigma_m_s2: f64,
    /// When gravity's initial window shows the body still (neither the
    /// accelerometer nor the gyro scatter beyond five times their noise)
    /// and the gyro's mean there is within five `gyro_bias_sigma_rad_s`,
    /// that mean is the gyro bias's start instead of `gyro_bias_rad_s`
    /// (its σ unchanged), as a static start reads it. Off for a start that
    /// may turn at a steady rate with a steady specific force (a
    /// turntable).
    pub gyro_bias_from_still_start: bool,
}

impl Default for InitialUncertainty {
    fn default() -> Self {
        InitialUncertainty {
            velocity_m_s: [0.0; 3],
            gyro_bias_rad_s: [0.0; 3],
            accel_bias_m_s2: [0.0; 3],
            velocity_sigma_m_s: 1.0,
            accel_sigma_m_s2: 1.0,
            gyro_bias_sigma_rad_s: 0.02,
            accel_bias_sigma_m_s2: 0.2,
            gyro_bias_from_still_start: true,
        }
    }
}

/// The camera update ([`crate::update::camera`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraOptions {
    /// Pixel noise of the tracker, 1σ, px.
    pub pixel_sigma_px: f64,
    /// Inlier threshold of the 1-point RANSAC, px.
    pub ransac_threshold_px: f64,
    /// RANSAC hypotheses per frame.
    pub ransac_hypotheses: usize,
    /// Re-linearisations of a camera update (1 = plain EKF). Iterating
    /// is available but off: with new points' log-depth known only to a
    /// factor of a few, the undamped Gauss-Newton steps overshoot.
    pub update_iterations: usize,
    /// χ² gate (2 dof) for a single feature's innovation: 6.0 is the 95 %
    /// point. A looser gate lets slow-drifting and swapped outlier tracks
    /// through often enough to make the filter over-confident.
    pub chi2_gate: f64,
    /// χ² gate (2 dof) on each member of RANSAC's consensus whose point
    /// is young (see `inlier_gate_below_updates`), against the state
    /// before the update; those that fail get the second chance that
    /// `chi2_gate` judges. 9.21 is the 99 % point.
    pub inlier_chi2_gate: f64,
    /// Points updated fewer times than this are young. A track that slid
    /// onto a neighbour of its point does so early, and fits RANSAC's
    /// pixel threshold; a point that has been consistent for many frames
    /// and is now many σ off is more often telling an over-confident
    /// filter that it is off (and one that keeps failing is dropped by
    /// `max_consecutive_rejections`).
    pub inlier_gate_below_updates: u32,
    /// A point that fails the gate this many frames in a row is dropped.
    pub max_consecutive_rejections: u32,
    /// Expand each observation to second order in the log-depth of its
    /// point while that depth is uncertain (above
    /// [`PointOptions::first_estimate_log_depth_sigma`]): the Gaussian
    /// second-order filter's terms
    /// ([`crate::update::camera::observation`]).
    pub depth_second_order: bool,
    /// With `depth_second_order`, integrate the log-depth by Gauss–Hermite
    /// quadrature (five points along it, the rest of the state moved with
    /// it) instead of the second-order Taylor terms
    /// (`update/camera/depth.rs`).
    pub depth_sigma_points: bool,
}

impl Default for CameraOptions {
    fn default() -> Self {
        CameraOptions {
            pixel_sigma_px: 0.7,
            ransac_threshold_px: 2.5,
            ransac_hypotheses: 24,
            update_iterations: 1,
            chi2_gate: 6.0,
            inlier_chi2_gate: 9.21,
            inlier_gate_below_updates: 10,
            max_consecutive_rejections: 3,
            depth_second_order: true,
            depth_sigma_points: false,
        }
    }
}

/// The points in the state ([`crate::features::points`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PointOptions {
    /// Points carried in the state.
    pub max_points: usize,
    /// A track must have been seen this many frames before its point enters
    /// the state: tracking failures are mostly short-lived.
    pub min_track_frames: u32,
    /// Depth assumed for a new point when none of the state's points gives
    /// a better guess, m.
    pub default_depth_m: f64,
    /// 1σ of a new point's log-depth.
    pub log_depth_sigma: f64,
    /// 1σ of a point's log-depth below which its observation Jacobians
    /// are frozen at its estimate of that moment (first-estimate
    /// Jacobians, see [`crate::model::first_estimate_blocks`]), and below
    /// which a triangulation counts as knowing the depth. Frozen at entry
    /// instead, a point that entered at the depth prior would be
    /// linearised for its whole life at a depth off by a factor of two;
    /// while the depth converges the Jacobians follow the estimate, as a
    /// plain EKF's do.
    pub first_estimate_log_depth_sigma: f64,
    /// A point that enters at the depth prior keeps its log-depth as a
    /// consider state (its σ in every innovation, never corrected) until
    /// the body has moved across its ray since its anchor by
    /// `depth_baseline_sigmas` (see `Filter::release_depths`). Off, the
    /// depth is updated from the first observation on, as in the paper.
    pub depth_waits_for_baseline: bool,
    /// The baseline that releases it: the body's estimated motion since
    /// the point's anchor, across the point's ray, in units of its own σ.
    pub depth_baseline_sigmas: f64,
}

impl Default for PointOptions {
    fn default() -> Self {
        PointOptions {
            max_points: 45,
            min_track_frames: 3,
            default_depth_m: 5.0,
            log_depth_sigma: 1.0,
            first_estimate_log_depth_sigma: 0.05,
            depth_waits_for_baseline: true,
            depth_baseline_sigmas: 4.0,
        }
    }
}

/// The pose clones ([`crate::clones`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CloneOptions {
    /// How often a copy of the body pose joins the state, s: new points
    /// are triangulated from these clones, and the tracks that are not
    /// points update the state through them ([`crate::update::window`]).
    /// Denser clones see more of each track (and cost 6 states each).
    pub interval_s: f64,
    /// How many clones are kept (0: none; new points then start at the
    /// depth prior). With the interval, how long a baseline can get, and
    /// how long a track is followed before the window update uses it.
    pub window: usize,
}

impl Default for CloneOptions {
    fn default() -> Self {
        CloneOptions {
            interval_s: 0.1,
            window: 11,
        }
    }
}

/// The standstill detector ([`crate::stillness`]) and its zero-velocity
/// update.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StillnessOptions {
    /// Zero-velocity updates while the images and the IMU agree that the
    /// body stands still.
    pub zero_velocity_updates: bool,
    /// 1σ of a zero-velocity update, m/s, per axis, at each frame of the
    /// first camera: the velocity of a vehicle at rest, vibration
    /// included. It is tight because the stillness tests are strict: a
    /// smooth start from rest ends the standstill within a frame or two,
    /// and a creep across the view is seen within the window from a few
    /// cm/s.
    pub zero_velocity_sigma_m_s: f64,
    /// 1σ of the angular rate measured as zero at a standstill, rad/s,
    /// per axis (with the zero-velocity update): it is what makes the
    /// gyro's bias observable at rest. Loose enough for a platform that
    /// hums (a drone on the ground, its rotors idle): held tighter than
    /// the vibration's rate, it fights the gyro.
    pub zero_rate_sigma_rad_s: f64,
    /// How long both stillness tests must pass before the first
    /// zero-velocity update, s.
    pub window_s: f64,
    /// Without images for this long, s, the IMU's test alone decides
    /// (inertial-only runs; at the frames' pace of 20 Hz).
    pub imu_only_after_s: f64,
    /// Tracks the image stillness test needs.
    pub min_tracks: usize,
    /// How far above their white noise the IMU readings may spread at a
    /// standstill, as a factor of σ. Large: at rest on the ground, a
    /// multicopter's rotors spread its readings far beyond the datasheet's
    /// noise. Motion is caught by the change of the readings' mean, not by
    /// their spread.
    pub imu_noise_factor: f64,
}

impl Default for StillnessOptions {
    fn default() -> Self {
        StillnessOptions {
            zero_velocity_updates: true,
            zero_velocity_sigma_m_s: 0.005,
            zero_rate_sigma_rad_s: 0.01,
            window_s: 0.5,
            imu_only_after_s: 1.0,
            min_tracks: 10,
            imu_noise_factor: 60.0,
        }
    }
}

/// When the status flags of the state say a quantity is not to be trusted
/// yet: its 1σ above a threshold, vision silent, the scale unexcited.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HealthOptions {
    /// Vision counts as lost after this long without a camera update, s.
    pub vision_lost_after_s: f64,
    /// When frames with tracks keep coming and none has updated the state
    /// for this long, s, the visual part starts over (every point
    /// dropped, the velocity's uncertainty back to its initial one),
    /// keeping the calibration, gravity and the biases (0: never).
    pub visual_restart_after_s: f64,
    /// An IMU gap longer than this, s, is not propagated across: the
    /// motion part starts over (points and clones dropped, velocity and
    /// the rates back to their initial uncertainty, pose widened by what
    /// the gap allows), keeping calibration, gravity and the biases, and
    /// the state says `MOTION_RESTARTED` (0: never). The tilt after the
    /// gap is found as at the start, from gravity's initial window of
    /// readings (`initial_window_s`, `initial_window_moving_s` when
    /// moving), which the filter holds before its next state.
    pub input_gap_restart_s: f64,
    /// When more than this share of a frame's established points (updated
    /// `camera.inlier_gate_below_updates` times) fail the camera update's
    /// loose gate, the IMU's prediction is taken as contradicted by the
    /// images: the pose's covariance is widened so that the map can pull
    /// it back, and the state says `IMU_CONTRADICTED` (1: never).
    pub imu_contradicted_share: f64,
    /// An IMU reading repeated exactly, all six values, more than this
    /// many times in a row is a frozen stream (a driver repeating its last
    /// sample), not a sensor: the repeats are refused, as if the IMU had
    /// stopped (0: never; a noiseless simulation standing still, or turning
    /// at a constant rate, is such a stream too).
    pub frozen_imu_repeats: u32,
    /// Calibration rotation counts as converged below this 1σ, rad.
    pub converged_rotation_sigma_rad: f64,
    /// Calibration translation, m.
    pub converged_translation_sigma_m: f64,
    /// Gravity direction, rad.
    pub converged_gravity_sigma_rad: f64,
    /// Gyro bias, rad/s.
    pub converged_gyro_bias_sigma: f64,
    /// Accelerometer bias, m/s².
    pub converged_accel_bias_sigma: f64,
    /// The scale counts as unobserved while the RMS of the estimated
    /// acceleration (gravity removed, low-passed over `scale_lowpass_s`)
    /// over about `scale_window_s` is below this, m/s².
    pub scale_accel_rms_m_s2: f64,
    /// Time constant of that low-pass, s: slower than vibration, faster
    /// than a manoeuvre.
    pub scale_lowpass_s: f64,
    /// Time constant of that RMS, s: how long a burst of acceleration
    /// vouches for the scale.
    pub scale_window_s: f64,
}

impl Default for HealthOptions {
    fn default() -> Self {
        HealthOptions {
            vision_lost_after_s: 0.5,
            visual_restart_after_s: 1.0,
            input_gap_restart_s: 0.5,
            imu_contradicted_share: 0.5,
            frozen_imu_repeats: 10,
            converged_rotation_sigma_rad: 0.3_f64.to_radians(),
            converged_translation_sigma_m: 0.02,
            converged_gravity_sigma_rad: 0.3_f64.to_radians(),
            converged_gyro_bias_sigma: 2e-3,
            converged_accel_bias_sigma: 0.05,
            scale_accel_rms_m_s2: 0.1,
            scale_lowpass_s: 0.5,
            scale_window_s: 30.0,
        }
    }
}
