//! What the filter is told before it starts: noise models, the prior on
//! each camera's mounting, gravity, and how many points it may carry.

use isfm_proto::camera::CameraIntrinsics;
use nalgebra::{Isometry3, Vector3};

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
    /// near the corner of a EuRoC lens is up to about twice as far in
    /// normalised coordinates as one at the centre.
    pub intrinsics: CameraIntrinsics,
}

/// How the gravity state starts.
#[derive(Clone, Copy, Debug, PartialEq)]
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
#[derive(Clone, Debug)]
pub struct FilterConfig {
    /// Gyroscope white noise, rad/s/√Hz.
    pub gyro_noise_density: f64,
    /// Accelerometer white noise, m/s²/√Hz.
    pub accel_noise_density: f64,
    /// Gyroscope bias random walk, rad/s²/√Hz.
    pub gyro_random_walk: f64,
    /// Accelerometer bias random walk, m/s³/√Hz.
    pub accel_random_walk: f64,
    /// The IMU's sample rate, Hz (sets the discrete measurement noise).
    pub imu_rate_hz: f64,
    /// Density of the random walk of the angular acceleration `w`
    /// (paper §4: `w(t+1) = w(t) + n_w`), rad/s³/√Hz. Large: the gyro at
    /// 200 Hz pins ω, and a small value would make the model lag real motion.
    pub angular_accel_random_walk: f64,
    /// Density of the random walk of the translational jerk `ξ`, m/s⁴/√Hz,
    /// while the accelerometer shows smooth motion: the floor of the
    /// density measured from it (see [`crate::roughness`]). The smooth
    /// analytic scenarios run at it; the simulated `tum_corridor1`
    /// (hand-held) measures 400–1600, and EuRoC's multicopter at rest, its
    /// rotors shaking the IMU, 1000–4000.
    pub jerk_random_walk: f64,
    /// The ceiling of that measured density, m/s⁴/√Hz: a burst of bad
    /// accelerometer samples must not let the acceleration go anywhere.
    /// Equal to `jerk_random_walk`, the density is fixed.
    pub jerk_random_walk_max: f64,
    /// How long the accelerometer's roughness is averaged over, s.
    pub jerk_roughness_window_s: f64,
    /// Random walk of each camera's mounting rotation, rad/√s (the paper's
    /// `Ω_cb(t+1) = Ω_cb(t) + n`): it keeps a linearisation error made
    /// early, while the mounting was poorly known, from being locked in by
    /// an over-confident covariance.
    pub mount_rotation_random_walk: f64,
    /// Random walk of each camera's mounting translation, m/√s.
    pub mount_translation_random_walk: f64,
    /// Random walk of gravity, m/s²/√s.
    pub gravity_random_walk: f64,
    /// Pixel noise of the tracker, 1σ, px.
    pub pixel_sigma_px: f64,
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
    /// Expand each observation to second order in the log-depth of its
    /// point while that depth is uncertain (above
    /// `first_estimate_log_depth_sigma`): the Gaussian second-order
    /// filter's terms, see `Filter::observe`. Without them, on 20 seeds
    /// of `circle`, the position NEES was 7.2 and the ATE 0.094 m (median);
    /// with them, 4.0 and 0.065 m.
    pub depth_second_order: bool,
    /// 1σ of a point's log-depth below which its observation Jacobians
    /// are frozen at its estimate of that moment (first-estimate
    /// Jacobians, see [`crate::model::first_estimate_blocks`]). Frozen at
    /// entry instead, a point that entered at the depth prior would be
    /// linearised for its whole life at a depth off by a factor of two
    /// (`circle`'s points are at 10 m, the prior 5 m): the wrong Jacobians
    /// cost more than the consistency gains, and `circle` drifted to 1 m.
    /// While the depth converges the Jacobians follow the estimate, as a
    /// plain EKF's do. On 20 seeds each of `circle` and of `generic` with
    /// `perturbed:10,0.2`: 0.05 and 0.1 are alike; 0.02 let one `circle`
    /// seed drift (position NEES 250); never freezing gave `circle` 0.13 m
    /// and NEES 24, freezing at entry 1 m.
    pub first_estimate_log_depth_sigma: f64,
    /// How often a copy of the body pose joins the state, s: new points
    /// are triangulated from these clones (see `PoseClone` in the filter).
    pub clone_interval_s: f64,
    /// How many clones are kept (0: none; new points then start at the
    /// depth prior). With the interval, how long a baseline can get.
    pub clone_window: usize,
    /// Inlier threshold of the 1-point RANSAC, px.
    pub ransac_threshold_px: f64,
    /// RANSAC hypotheses per frame.
    pub ransac_hypotheses: usize,
    /// Re-linearisations of a camera update (1 = plain EKF). Iterating
    /// is available but off: with new points' log-depth known only to a
    /// factor of a few, the undamped Gauss-Newton steps overshoot and made
    /// the simulated runs worse, not better.
    pub update_iterations: usize,
    /// χ² gate (2 dof) for a single feature's innovation: 6.0 is the 95 %
    /// point. At 99.7 % (11.8) slow-drifting and swapped outlier tracks
    /// passed often enough to double the NEES of a run with 20 % of them.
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
    /// `max_consecutive_rejections`). On 20 seeds of `generic` with 20 %
    /// outlier tracks the position NEES was 6.04 without the gate, 5.09
    /// with it on every point and 5.26 with it on young points; on six
    /// seeds of the 10-minute `circle`, 4.7, 7.6 (a seed that started
    /// with a scale error never worked it off) and 4.1, with the median
    /// ATE 0.10, 0.10 and 0.064 m.
    pub inlier_gate_below_updates: u32,
    /// A point that fails the gate this many frames in a row is dropped.
    pub max_consecutive_rejections: u32,
    /// Norm of gravity, m/s² (the pseudo-measurement `‖γ‖`).
    pub gravity_norm_m_s2: f64,
    /// 1σ of that pseudo-measurement at each IMU sample, m/s² (see the
    /// IMU update for why not smaller).
    pub gravity_norm_sigma_m_s2: f64,
    /// How gravity starts.
    pub gravity: GravityPrior,
    /// 1σ of the initial velocity, m/s, per axis.
    pub velocity_sigma_m_s: f64,
    /// 1σ of the initial acceleration, m/s², per axis.
    pub accel_sigma_m_s2: f64,
    /// 1σ of the initial gyro bias, rad/s, per axis.
    pub gyro_bias_sigma_rad_s: f64,
    /// 1σ of the initial accelerometer bias, m/s², per axis.
    pub accel_bias_sigma_m_s2: f64,
    /// Zero-velocity updates while the images and the IMU agree that the
    /// body stands still (see [`crate::stillness`]).
    pub zero_velocity_updates: bool,
    /// 1σ of a zero-velocity update, m/s, per axis, at each frame of the
    /// first camera: the velocity of a vehicle at rest, vibration
    /// included. It is tight because the stillness tests are strict (see
    /// [`crate::stillness`]): a smooth start from rest ends the standstill
    /// within a frame or two, and a creep across the view is seen within
    /// the window from about 3 cm/s at 5 m. On the simulated `generic`
    /// start, 0.03 here made no difference to the position NEES; 0.005
    /// took its mean from 6.7 to 5.0.
    pub zero_velocity_sigma_m_s: f64,
    /// How long both stillness tests must pass before the first
    /// zero-velocity update, s.
    pub stillness_window_s: f64,
    /// Tracks the image stillness test needs.
    pub stillness_min_tracks: usize,
    /// How far above their white noise the IMU readings may spread at a
    /// standstill, as a factor of σ. Large: at rest on the ground, the
    /// rotors of EuRoC's MAV spread its readings 5–40× the datasheet's
    /// noise. Motion is caught by the change of the readings' mean, not
    /// by their spread.
    pub stillness_imu_noise_factor: f64,
    /// Vision counts as lost after this long without a camera update, s.
    pub vision_lost_after_s: f64,
    /// Convergence thresholds for the status flags (1σ): calibration
    /// rotation, rad.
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
    /// Seed of the RANSAC's sampling.
    pub seed: u64,
}

impl Default for FilterConfig {
    fn default() -> Self {
        FilterConfig {
            gyro_noise_density: 1.6968e-4,
            accel_noise_density: 2.0e-3,
            gyro_random_walk: 1.9393e-5,
            accel_random_walk: 3.0e-3,
            imu_rate_hz: 200.0,
            angular_accel_random_walk: 20.0,
            jerk_random_walk: 40.0,
            jerk_random_walk_max: 4000.0,
            jerk_roughness_window_s: 0.3,
            mount_rotation_random_walk: 1e-4,
            mount_translation_random_walk: 5e-4,
            gravity_random_walk: 0.0,
            pixel_sigma_px: 0.7,
            max_points: 45,
            min_track_frames: 3,
            default_depth_m: 5.0,
            log_depth_sigma: 1.0,
            depth_second_order: true,
            first_estimate_log_depth_sigma: 0.05,
            clone_interval_s: 0.5,
            clone_window: 4,
            ransac_threshold_px: 2.5,
            ransac_hypotheses: 24,
            update_iterations: 1,
            chi2_gate: 6.0,
            inlier_chi2_gate: 9.21,
            inlier_gate_below_updates: 10,
            max_consecutive_rejections: 3,
            gravity_norm_m_s2: 9.81,
            gravity_norm_sigma_m_s2: 0.01,
            gravity: GravityPrior::FromAccelerometer { sigma_m_s2: 0.5 },
            velocity_sigma_m_s: 1.0,
            accel_sigma_m_s2: 1.0,
            gyro_bias_sigma_rad_s: 0.02,
            accel_bias_sigma_m_s2: 0.2,
            zero_velocity_updates: true,
            zero_velocity_sigma_m_s: 0.005,
            stillness_window_s: 0.5,
            stillness_min_tracks: 10,
            stillness_imu_noise_factor: 60.0,
            vision_lost_after_s: 0.5,
            converged_rotation_sigma_rad: 0.3_f64.to_radians(),
            converged_translation_sigma_m: 0.02,
            converged_gravity_sigma_rad: 0.3_f64.to_radians(),
            converged_gyro_bias_sigma: 2e-3,
            converged_accel_bias_sigma: 0.05,
            scale_accel_rms_m_s2: 0.1,
            scale_lowpass_s: 0.5,
            scale_window_s: 30.0,
            seed: 0,
        }
    }
}
