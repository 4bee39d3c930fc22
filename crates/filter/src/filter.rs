//! The filter: what it holds, and the order of the steps of one IMU
//! sample and of one camera frame. Each step is a method of its own
//! module: [`crate::propagation`], [`crate::update`], [`crate::features`],
//! [`crate::clones`], [`crate::output`].
//!
//! W is the IMU frame at the first sample, `R(0) = I, T(0) = 0`, held with
//! zero initial covariance. The error-state layout is
//! [`crate::state::layout`]'s.

use crate::adaptation::ImuScale;
use crate::config::{CameraPrior, FilterConfig, GravityPrior};
use crate::features::track::Track;
use crate::roughness::JerkDensity;
use crate::state::layout::*;
use crate::state::{
    Covariance, Mount, State, MOUNT_LEVER_ARM_RELEASE_M, MOUNT_TRANSLATION_HELD_ABOVE_M,
};
use crate::stats::{CameraUpdateReport, FilterStats};
use crate::stillness::{Stillness, StillnessConfig};
use isfm_proto::{FeatureFrame, ImuSample};
use nalgebra::{DMatrix, Vector2, Vector3};
use std::collections::HashMap;

/// The pace of the IMU-only stillness test: a frame's, at 20 Hz, ns.
const IMU_ONLY_TICK_NS: i64 = 50_000_000;

/// How much earlier than the filter's time a frame's image may have been
/// taken and still be used (as of the filter's time), ns: the time offset
/// moves by less between the frame being put in order and used.
const FRAME_LATE_TOLERANCE_NS: i64 = 10_000_000;

/// The paper's filter. Feed it IMU samples and feature frames in time
/// order; read [`Filter::estimate`] at any time.
#[derive(Clone)]
pub struct Filter {
    pub(crate) cfg: FilterConfig,
    /// Called between the steps of a camera update (see
    /// [`Filter::set_pause`]).
    pause: Option<fn()>,
    pub(crate) initialized: bool,
    /// The IMU samples before the start, while gravity's initial window
    /// fills ([`crate::config::GravityOptions::initial_window_s`]).
    startup_imu: Vec<ImuSample>,
    /// The frames that came meanwhile, used once the filter starts.
    startup_frames: Vec<FeatureFrame>,
    /// The filter's time, ns.
    pub(crate) stamp_ns: i64,
    /// The nominal state and its covariance.
    pub(crate) state: State,
    /// The first IMU sample's stamp, ns.
    pub(crate) start_ns: i64,
    /// The last frame of the first camera (the stillness test's images).
    pub(crate) last_frame_ns: Option<i64>,
    /// The last tick of the IMU-only stillness test.
    pub(crate) last_imu_tick_ns: Option<i64>,
    /// When the visual part last started over.
    pub(crate) last_restart_ns: Option<i64>,
    /// The last IMU reading and how many times in a row it has come
    /// again (see [`Filter::is_frozen`]).
    pub(crate) repeated: Option<(ImuSample, u32)>,
    /// The first and the last of the frames with tracks that have come
    /// without a gap (see `restart_vision_if_stuck`).
    pub(crate) tracked_frames: Option<(i64, i64)>,
    /// When the motion part last started over after an IMU gap.
    pub(crate) last_motion_restart_ns: Option<i64>,
    /// The length of the IMU gap the filter is restarting after, s,
    /// while it holds the window of readings the tilt is found from.
    pub(crate) restart_gap_s: Option<f64>,
    /// The velocity's largest σ just before the last IMU gap, while the
    /// states say `MOTION_RESTARTED`.
    pub(crate) restart_velocity_sigma: Option<f64>,
    /// While the images contradict the IMU's prediction
    /// ([`crate::contradiction`]).
    pub(crate) contradicted: Option<crate::contradiction::Contradicted>,
    /// The images' corrections of the current window ([`crate::drift`]).
    pub(crate) drift: crate::drift::DriftWindow,
    /// When the mountings' random walk was last applied.
    pub(crate) last_mount_walk_ns: Option<i64>,
    /// Every live track, by (camera, track id).
    pub(crate) tracks: HashMap<(u8, u64), Track>,
    /// The last frame whose camera update used any feature.
    pub(crate) last_vision_ns: Option<i64>,
    /// Reference points designated so far.
    pub(crate) references_ever: u64,
    /// The RANSAC's random stream.
    pub(crate) rng: u64,
    pub(crate) stats: FilterStats,
    pub(crate) last_imu_innovation: [f64; 6],
    pub(crate) last_camera: CameraUpdateReport,
    /// The camera priors the filter started from.
    pub(crate) priors: Vec<CameraPrior>,
    /// α̂ low-passed over `scale_lowpass_s`: vibration (a multicopter's
    /// rotors shake its IMU by ±0.7 m/s² at rest) moves nothing the
    /// camera could see.
    pub(crate) accel_lowpass: Vector3<f64>,
    /// Running mean of its square over `scale_window_s`, m²/s⁴: the
    /// excitation that makes the scale observable.
    pub(crate) accel_energy: f64,
    /// The jerk density the motion model uses, measured from the
    /// accelerometer.
    pub(crate) jerk_density: JerkDensity,
    /// What the readings say of the IMU's white noise.
    noise_bound: crate::noise_bound::ImuNoiseBound,
    /// Whether the body stands still, from the first camera and the IMU.
    pub(crate) stillness: Stillness,
    /// The learnt scales on the gyro's and the accelerometer's
    /// white-noise variance (see [`crate::adaptation`]).
    pub(crate) imu_scale: [ImuScale; 2],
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

    /// Yields between the steps of a camera update (see
    /// [`Filter::set_pause`]).
    pub(crate) fn pause(&self) {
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
                pixel_sigma_px: cfg.camera.pixel_sigma_px,
                pixel_frames_learnt: 0,
                translation_free: c.translation_sigma_m <= MOUNT_TRANSLATION_HELD_ABOVE_M,
                release_rad: (MOUNT_LEVER_ARM_RELEASE_M / c.translation_sigma_m.max(1e-6))
                    .min(std::f64::consts::FRAC_PI_2),
                last_rotation: None,
                last_turn_rad: 0.0,
            })
            .collect();
        let rng = cfg.seed ^ 0x5DEE_CE66;
        let noise_bound = crate::noise_bound::ImuNoiseBound::new(cfg.imu.rate_hz);
        let jerk_density = JerkDensity::new(
            cfg.motion.jerk_random_walk,
            cfg.motion.jerk_random_walk_max,
            cfg.motion.jerk_roughness_window_s,
            cfg.imu.accel_noise_density,
            cfg.imu.rate_hz,
        );
        let stillness = Stillness::new(StillnessConfig {
            min_window_s: cfg.stillness.window_s,
            min_tracks: cfg.stillness.min_tracks,
            imu_noise_factor: cfg.stillness.imu_noise_factor,
            gyro_sigma: cfg.imu.gyro_noise_density * cfg.imu.rate_hz.sqrt(),
            accel_sigma: cfg.imu.accel_noise_density * cfg.imu.rate_hz.sqrt(),
        });
        Filter {
            cfg,
            pause: None,
            initialized: false,
            startup_imu: Vec::new(),
            startup_frames: Vec::new(),
            stamp_ns: 0,
            state: State {
                mounts,
                ..State::default()
            },
            start_ns: 0,
            last_frame_ns: None,
            last_imu_tick_ns: None,
            last_restart_ns: None,
            last_motion_restart_ns: None,
            tracked_frames: None,
            repeated: None,
            restart_gap_s: None,
            restart_velocity_sigma: None,
            contradicted: None,
            drift: Default::default(),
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
            noise_bound,
            stillness,
            imu_scale: Default::default(),
        }
    }

    /// The camera-IMU time offset the filter estimates, ns: an image
    /// stamped `t` was taken at IMU time `t` plus this.
    pub fn time_offset_ns(&self) -> i64 {
        (self.state.time_offset_s * 1e9).round() as i64
    }

    /// The IMU time at which `frame`'s image was taken, as the filter
    /// estimates it: the time it must be put in order at with the IMU
    /// (see [`crate::runner::replay`]).
    pub fn frame_time_ns(&self, frame: &FeatureFrame) -> i64 {
        frame.stamp_ns.saturating_add(self.time_offset_ns())
    }

    /// Camera `camera`'s pixel noise as the filter has learnt it (or was
    /// given it), 1σ, px.
    pub fn pixel_sigma_px(&self, camera: u8) -> Option<f64> {
        self.state
            .mounts
            .iter()
            .find(|m| m.camera == camera)
            .map(|m| m.pixel_sigma_px)
    }

    /// The learnt scales on the gyro's and the accelerometer's
    /// white-noise σ (1 when not learnt).
    pub fn imu_noise_scale(&self) -> [f64; 2] {
        [
            self.imu_scale[0].variance_scale().sqrt(),
            self.imu_scale[1].variance_scale().sqrt(),
        ]
    }

    /// The configuration it runs with.
    pub fn config(&self) -> &FilterConfig {
        &self.cfg
    }

    /// Whether the first IMU sample has arrived.
    pub fn is_initialized(&self) -> bool {
        self.initialized && self.restart_gap_s.is_none()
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
        self.state.dim()
    }

    /// Number of points in the state.
    pub fn num_points(&self) -> usize {
        self.state.points.len()
    }

    /// Upper bounds on the IMU's white-noise densities from its readings
    /// so far (see [`crate::noise_bound`]); `None` until enough came.
    pub fn imu_noise_bounds(&self) -> Option<crate::noise_bound::ImuNoiseBounds> {
        self.noise_bound.bounds()
    }

    /// Whether the first camera and the IMU found the body standing still
    /// at the last frame.
    pub fn is_still(&self) -> bool {
        self.stillness.is_still()
    }

    /// Starts the filter at its first IMU sample: R(0) = I, T(0) = 0 held
    /// with zero covariance, gravity from the accelerometer (or known), the
    /// gyro bias from `still_gyro` (the gyro's mean over a still initial
    /// window) where the configuration allows it.
    fn initialize(
        &mut self,
        s: &ImuSample,
        mean_force: Option<(Vector3<f64>, f64)>,
        still_gyro: Option<Vector3<f64>>,
    ) {
        let cfg = &self.cfg;
        let a = Vector3::from(s.accel_m_s2);
        let (gravity, g_sigma) = match cfg.gravity.prior {
            GravityPrior::FromAccelerometer { sigma_m_s2 } => {
                // At rest the accelerometer reads −Rᵀγ with R = I.
                let (f, spread) = mean_force.unwrap_or((a, 0.0));
                let n = f.norm();
                let g = if n > 1.0 {
                    -f * (cfg.gravity.norm_m_s2 / n)
                } else {
                    Vector3::new(0.0, 0.0, -cfg.gravity.norm_m_s2)
                };
                (g, sigma_m_s2.max(spread))
            }
            GravityPrior::Known {
                gravity_world_m_s2,
                sigma_m_s2,
            } => (gravity_world_m_s2, sigma_m_s2),
        };
        self.state.gravity = gravity;
        let init = &cfg.initial;
        self.state.v = Vector3::from(init.velocity_m_s);
        self.state.bg = Vector3::from(init.gyro_bias_rad_s);
        // Standing still, the gyro reads its bias: a real one can be
        // several σ of the default prior, and read as a turn it tilts the
        // attitude before the standstill is seen (docs/experiments.md). A
        // mean beyond five σ of the prior is more likely a steady turn
        // than a bias.
        if let Some(w) = still_gyro.filter(|w| {
            init.gyro_bias_from_still_start
                && (w - self.state.bg).amax() <= 5.0 * init.gyro_bias_sigma_rad_s
        }) {
            self.state.bg = w;
            self.stats.gyro_bias_from_still_start = true;
        }
        self.state.ba = Vector3::from(init.accel_bias_m_s2);
        self.state.omega = Vector3::from(s.gyro_rad_s) - self.state.bg;
        // The accelerometer gives α − γ (plus its bias); with γ as above α
        // starts at what is left over.
        self.state.acc = self.state.gravity + a - self.state.ba;
        let n = CORE + MOUNT * self.state.mounts.len() + TIME_OFFSET;
        let mut cov = DMatrix::zeros(n, n);
        let mut set = |i: usize, sigma: f64| {
            for d in 0..3 {
                cov[(i + d, i + d)] = sigma * sigma;
            }
        };
        let gyro_sigma = cfg.imu.gyro_noise_density * cfg.imu.rate_hz.sqrt();
        set(VEL, cfg.initial.velocity_sigma_m_s);
        set(OMEGA, cfg.initial.gyro_bias_sigma_rad_s + 3.0 * gyro_sigma);
        set(ANG_ACC, 1.0);
        set(ACC, cfg.initial.accel_sigma_m_s2);
        set(JERK, 1.0);
        set(GRAV, g_sigma);
        set(BG, cfg.initial.gyro_bias_sigma_rad_s);
        set(BA, cfg.initial.accel_bias_sigma_m_s2);
        for (k, prior) in self.priors.iter().enumerate() {
            set(CORE + MOUNT * k, prior.rotation_sigma_rad);
            set(CORE + MOUNT * k + 3, prior.translation_sigma_m);
        }
        // α is γ + f − b_a at the first sample (R = I): its error is
        // gravity's less the bias's, not a third independent one. Taken as
        // independent, a start in motion (gravity off by the window's mean
        // acceleration) put the whole of gravity's error into the
        // accelerometer bias at many σ, and the gyro bias after it.
        let (gv, bv) = (g_sigma.powi(2), cfg.initial.accel_bias_sigma_m_s2.powi(2));
        for d in 0..3 {
            cov[(ACC + d, ACC + d)] += gv + bv;
            cov[(ACC + d, GRAV + d)] = gv;
            cov[(GRAV + d, ACC + d)] = gv;
            cov[(ACC + d, BA + d)] = -bv;
            cov[(BA + d, ACC + d)] = -bv;
        }
        let td = CORE + MOUNT * self.priors.len();
        cov[(td, td)] = cfg.time_offset.sigma_s.powi(2);
        self.state.time_offset_s = cfg.time_offset.initial_s;
        self.state.time_offset_free = cfg.time_offset.estimate;
        self.state.cov = Covariance::new(cov);
        self.start_ns = s.stamp_ns;
        self.stamp_ns = s.stamp_ns;
        self.initialized = true;
    }

    /// Of the next IMU sample and the next frame of two recorded streams,
    /// whether the sample goes first: a sample before a frame whose image
    /// was taken at its time or later, as [`crate::runner::replay`] feeds
    /// them.
    pub(crate) fn imu_goes_first(
        &self,
        imu: Option<&ImuSample>,
        frame: Option<&FeatureFrame>,
    ) -> bool {
        match (imu, frame) {
            (Some(a), Some(b)) => a.stamp_ns <= self.frame_time_ns(b),
            (Some(_), None) => true,
            _ => false,
        }
    }

    /// Takes a sample before the start: the filter starts at the first
    /// sample once gravity's initial window has filled (at once without
    /// one), then goes through the samples held. `false` for a sample not
    /// after the last held.
    fn start(&mut self, s: &ImuSample) -> bool {
        if self
            .startup_imu
            .last()
            .is_some_and(|l| s.stamp_ns <= l.stamp_ns)
        {
            self.stats.late_inputs += 1;
            return false;
        }
        self.startup_imu.push(*s);
        let g = &self.cfg.gravity;
        // A known gravity needs no window of readings to be found from;
        // after a gap the tilt does, whatever gravity's prior.
        let from_readings = matches!(g.prior, GravityPrior::FromAccelerometer { .. })
            || self.restart_gap_s.is_some();
        let window_s = if from_readings {
            g.initial_window_s
        } else {
            0.0
        };
        let moving_s = if from_readings {
            g.initial_window_moving_s
        } else {
            0.0
        };
        let window_ns = (window_s.max(0.0) * 1e9) as i64;
        let moving_ns = (moving_s.max(window_s).max(0.0) * 1e9) as i64;
        let first = self.startup_imu[0];
        let held_ns = s.stamp_ns - first.stamp_ns;
        if held_ns < window_ns {
            return true;
        }
        let accel_sigma = self.cfg.imu.accel_noise_density * self.cfg.imu.rate_hz.max(1.0).sqrt();
        if held_ns < moving_ns && moving(&self.startup_imu, accel_sigma) {
            return true;
        }
        let held = std::mem::take(&mut self.startup_imu);
        let frames = std::mem::take(&mut self.startup_frames);
        let mean_force = (held.len() > 1).then(|| mean_specific_force(&held, accel_sigma));
        match self.restart_gap_s.take() {
            Some(gap_s) => self.restart_motion(&first, gap_s, mean_force),
            None => {
                let gyro_sigma =
                    self.cfg.imu.gyro_noise_density * self.cfg.imu.rate_hz.max(1.0).sqrt();
                let still_gyro = still_gyro_mean(&held, accel_sigma, gyro_sigma);
                self.initialize(&first, mean_force, still_gyro)
            }
        }
        self.stats.imu_updates += 1;
        // What was held, in the order `runner::replay` gives.
        let (mut i, mut j) = (1, 0);
        while i < held.len() || j < frames.len() {
            let imu_first = self.imu_goes_first(held.get(i), frames.get(j));
            if imu_first {
                self.process_imu(&held[i]);
                i += 1;
            } else {
                self.process_frame(&frames[j]);
                j += 1;
            }
        }
        true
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
        if self.is_frozen(s) {
            self.stats.frozen_inputs += 1;
            return false;
        }
        if !self.initialized || self.restart_gap_s.is_some() {
            return self.start(s);
        }
        if s.stamp_ns <= self.stamp_ns {
            self.stats.late_inputs += 1;
            return false;
        }
        let dt = (s.stamp_ns - self.stamp_ns) as f64 * 1e-9;
        if self.is_input_gap(dt) {
            // Held like the first samples: the tilt after the gap comes
            // from a window of readings, as at the start.
            self.restart_gap_s = Some(dt);
            return self.start(s);
        }
        self.noise_bound.push(
            s.stamp_ns,
            Vector3::from(s.gyro_rad_s),
            Vector3::from(s.accel_m_s2),
        );
        self.predict_to(s.stamp_ns);
        // Rotated by the predicted attitude: its error changes little
        // from one sample to the next, and a second difference drops what
        // is constant or linear in time.
        self.jerk_density
            .push(s.stamp_ns, self.state.r * Vector3::from(s.accel_m_s2));
        self.imu_update(s);
        self.stillness
            .imu(&Vector3::from(s.gyro_rad_s), &Vector3::from(s.accel_m_s2));
        self.detect_stillness_without_images(s.stamp_ns);
        self.track_excitation(dt);
        self.stats.imu_updates += 1;
        true
    }

    /// Uses one frame of features. Frames must come in time order with the
    /// IMU at the time their images were taken, [`Filter::frame_time_ns`]
    /// (the stamp plus the camera-IMU time offset, as
    /// [`crate::runner::replay`] orders them); a frame older than the
    /// filter's time, or with a non-finite coordinate, is refused and
    /// counted.
    pub fn process_frame(&mut self, frame: &FeatureFrame) -> bool {
        // During gravity's initial window it waits for the start.
        if (!self.initialized || self.restart_gap_s.is_some()) && !self.startup_imu.is_empty() {
            self.startup_frames.push(frame.clone());
            return true;
        }
        let Some(k) = self.accept_frame(frame) else {
            return false;
        };
        // The image was taken at the IMU's time `stamp + offset`; a frame
        // that comes a little after the filter has passed that time (the
        // offset moved since it was put in order) is taken as of now.
        let at_ns = self.frame_time_ns(frame).max(self.stamp_ns);
        self.predict_to(at_ns);
        self.detect_stillness(k, frame);
        self.state.flush();
        self.pause();
        self.mount_random_walk(at_ns);
        self.restart_vision_if_stuck(frame, at_ns);
        self.release_lever_arms();
        let clone_id = self.maybe_clone();
        let tracks = self.update_tracks(k, frame, clone_id);
        self.fail_jumped_points(k, &tracks.jumped);
        let mut report = self.camera_update(k, &tracks.usable());
        self.pause();
        self.manage_points(k, &tracks.seen);
        self.pause();
        // After the point management: a track that has just entered the
        // state triangulated from its clones' rays is not used again here.
        let due = self.window_tracks_due(k, tracks.ended);
        report.window_tracks = self.window_update(&due).used;
        self.pause();
        self.record_camera_update(k, at_ns, report);
        self.settle_motion_restart();
        debug_assert!(
            self.state.cov.is_symmetric(),
            "the covariance lost its symmetry"
        );
        true
    }

    /// The index of the frame's camera, if the frame can be used; counts
    /// why not otherwise.
    fn accept_frame(&mut self, frame: &FeatureFrame) -> Option<usize> {
        if !self.initialized {
            // Before the first IMU sample there is no time to put it at.
            self.stats.late_inputs += 1;
            return None;
        }
        let Some(k) = self
            .state
            .mounts
            .iter()
            .position(|m| m.camera == frame.camera)
        else {
            self.stats.unknown_camera += 1;
            return None;
        };
        // A frame put in order with the offset of a moment ago may come
        // up to a few milliseconds late; older than that, it is refused.
        if self.frame_time_ns(frame) < self.stamp_ns - FRAME_LATE_TOLERANCE_NS {
            self.stats.late_inputs += 1;
            return None;
        }
        // A frame after an IMU gap would be propagated to across it, which
        // is what the motion restart of the next IMU sample is there to
        // avoid: without the IMU of that stretch it cannot be placed.
        let ahead_s = (self.frame_time_ns(frame) - self.stamp_ns) as f64 * 1e-9;
        if self.is_input_gap(ahead_s) {
            self.stats.frames_across_imu_gaps += 1;
            return None;
        }
        if frame
            .features
            .iter()
            .any(|f| !f.normalized.iter().chain(&f.pixel).all(|x| x.is_finite()))
        {
            self.stats.invalid_inputs += 1;
            return None;
        }
        Some(k)
    }

    /// At each frame of the first camera: whether the images and the IMU
    /// agree that the body stands still, and if so the zero-velocity
    /// update.
    fn detect_stillness(&mut self, k: usize, frame: &FeatureFrame) {
        if k != 0 {
            return;
        }
        self.last_frame_ns = Some(frame.stamp_ns);
        let feats: Vec<(u64, Vector2<f64>)> = frame
            .features
            .iter()
            .map(|f| (f.track_id, Vector2::new(f.normalized[0], f.normalized[1])))
            .collect();
        let still = self
            .stillness
            .frame(frame.stamp_ns, &feats, self.state.mounts[0].sigma_n());
        if still && self.cfg.stillness.zero_velocity_updates {
            self.zero_velocity_update();
        }
    }

    /// Frames with tracks keep coming, yet none has updated the state for
    /// `health.visual_restart_after_s`: the state has drifted beyond what
    /// the updates accept (a long dropout, a tracker that slid), and every
    /// point refused makes way for one entered from the drifted state. The
    /// visual part starts over: every point and track goes, and the
    /// velocity, which the IMU alone lets drift, is as uncertain as at the
    /// start; the calibration, gravity and the biases stay.
    fn restart_vision_if_stuck(&mut self, frame: &FeatureFrame, at_ns: i64) {
        let after = self.cfg.health.visual_restart_after_s;
        if frame.features.len() < self.cfg.stillness.min_tracks {
            self.tracked_frames = None;
            return;
        }
        // No frames, or frames without tracks (a dropout, a covered
        // lens), are not updates refused: the wait starts when tracks
        // came back, and a state the IMU carried well across the dropout
        // is not thrown away at the first frame after it.
        let lost = self.cfg.health.vision_lost_after_s;
        let run_start = match self.tracked_frames {
            Some((start, last)) if (at_ns - last) as f64 * 1e-9 <= lost => start,
            _ => at_ns,
        };
        self.tracked_frames = Some((run_start, at_ns));
        if after <= 0.0 {
            return;
        }
        let since = self
            .last_vision_ns
            .into_iter()
            .chain(self.last_restart_ns)
            .chain([run_start])
            .max()
            .unwrap_or(self.start_ns);
        // Before any vision at all, or since the motion started over,
        // the points are still entering: give them longer.
        let entering = self.last_vision_ns.is_none() || self.awaiting_vision_since_restart();
        let wait = if entering { 3.0 * after } else { after };
        if (at_ns - since) as f64 * 1e-9 < wait {
            return;
        }
        let all: Vec<usize> = (0..self.state.points.len()).collect();
        if !all.is_empty() {
            self.remove_points(&all);
        }
        self.tracks.clear();
        for m in &mut self.state.mounts {
            m.last_rotation = None;
        }
        let q = self.cfg.initial.velocity_sigma_m_s.powi(2);
        for d in 0..3 {
            self.state.cov.widen_core(VEL + d, q);
        }
        self.last_restart_ns = Some(at_ns);
        self.stats.visual_restarts += 1;
    }

    /// Forgets camera `camera`'s tracks and the points they held: its
    /// feature source started over (its publisher's sequence numbers went
    /// back), and a restarted tracker numbers its tracks from 0 again, so
    /// an id it sends next names another point than the one the filter
    /// holds under it. Calibration, gravity, the biases and the other
    /// cameras' points stay.
    pub fn forget_tracks(&mut self, camera: u8) {
        self.state.flush();
        let drop: Vec<usize> = self
            .state
            .points
            .iter()
            .enumerate()
            .filter(|(_, p)| p.camera == camera)
            .map(|(i, _)| i)
            .collect();
        if !drop.is_empty() {
            self.remove_points(&drop);
        }
        self.tracks.retain(|(cam, _), _| *cam != camera);
        for m in &mut self.state.mounts {
            if m.camera == camera {
                m.last_rotation = None;
            }
        }
        self.stats.feature_source_restarts += 1;
    }

    /// Sensor time without a camera update so far (gaps longer than
    /// `health.vision_lost_after_s`, the start and a gap still open
    /// included), s.
    pub fn blind_s(&self) -> f64 {
        let since = self.last_vision_ns.unwrap_or(self.start_ns);
        let open = (self.stamp_ns - since) as f64 * 1e-9;
        self.stats.blind_s
            + if open > self.cfg.health.vision_lost_after_s {
                open
            } else {
                0.0
            }
    }

    /// Without images for a while (an inertial-only run), the IMU's
    /// stillness test alone, at the frames' pace.
    fn detect_stillness_without_images(&mut self, stamp_ns: i64) {
        let o = &self.cfg.stillness;
        let since_frame = self.last_frame_ns.unwrap_or(self.start_ns);
        if (stamp_ns - since_frame) as f64 * 1e-9 < o.imu_only_after_s {
            return;
        }
        if self
            .last_imu_tick_ns
            .is_some_and(|t| stamp_ns - t < IMU_ONLY_TICK_NS)
        {
            return;
        }
        self.last_imu_tick_ns = Some(stamp_ns);
        if self.stillness.imu_only(stamp_ns) && o.zero_velocity_updates && self.rest_fits() {
            self.zero_velocity_update();
        }
    }

    /// A mounting translation held as a consider state is released once
    /// the body has turned far enough to make it observable (see
    /// [`MOUNT_LEVER_ARM_RELEASE_M`]).
    fn release_lever_arms(&mut self) {
        // R(0) = I: the body's rotation angle is how far it has turned.
        let turned = self.state.r.angle();
        for m in &mut self.state.mounts {
            if turned >= m.release_rad {
                m.translation_free = true;
            }
        }
    }

    /// Counts a camera update that used features, and remembers the
    /// body's rotation for the next frame's jump test.
    fn record_camera_update(&mut self, k: usize, stamp_ns: i64, report: CameraUpdateReport) {
        if report.inliers > 0 || report.window_tracks > 0 {
            self.stats.camera_updates += 1;
            let since = self.last_vision_ns.unwrap_or(self.start_ns);
            let gap = (stamp_ns - since) as f64 * 1e-9;
            if gap > self.cfg.health.vision_lost_after_s {
                if self.last_vision_ns.is_some() {
                    self.stats.vision_gaps += 1;
                }
                self.stats.blind_s += gap;
                self.stats.longest_blind_s = self.stats.longest_blind_s.max(gap);
            }
            self.last_vision_ns = Some(stamp_ns);
        }
        self.last_camera = report;
        // After the update: the next frame's turn is then the IMU's alone.
        self.state.mounts[k].last_rotation = Some(self.state.r);
    }

    /// Updates the measure of how much the body accelerates, for the
    /// `SCALE_UNOBSERVED` flag.
    fn track_excitation(&mut self, dt: f64) {
        let ewma = |tau: f64| (dt / tau.max(dt)).min(1.0);
        self.accel_lowpass +=
            ewma(self.cfg.health.scale_lowpass_s) * (self.state.acc - self.accel_lowpass);
        let w = ewma(self.cfg.health.scale_window_s);
        self.accel_energy += w * (self.accel_lowpass.norm_squared() - self.accel_energy);
    }
}

/// Whether the accelerometer's readings scatter more than its noise: the
/// body moves (or shakes).
fn moving(samples: &[ImuSample], accel_sigma: f64) -> bool {
    if samples.len() < 2 {
        return false;
    }
    let (_, spread) = mean_and_spread(samples.iter().map(|s| Vector3::from(s.accel_m_s2)));
    spread > 5.0 * accel_sigma * 3f64.sqrt()
}

/// The mean of 3-vectors and their RMS distance from it.
fn mean_and_spread(v: impl Iterator<Item = Vector3<f64>> + Clone) -> (Vector3<f64>, f64) {
    let n = v.clone().count().max(1) as f64;
    let mean = v.clone().sum::<Vector3<f64>>() / n;
    let spread = (v.map(|x| (x - mean).norm_squared()).sum::<f64>() / n).sqrt();
    (mean, spread)
}

/// The gyro's mean over a window in which the body stood still: neither
/// the accelerometer nor the gyro scattered beyond five times their white
/// noise. `None` for a window of one sample or one that moved.
///
/// A steady turn with a steady specific force passes the test; the caller
/// bounds the mean by the bias's prior.
fn still_gyro_mean(
    samples: &[ImuSample],
    accel_sigma: f64,
    gyro_sigma: f64,
) -> Option<Vector3<f64>> {
    if samples.len() < 2 || moving(samples, accel_sigma) {
        return None;
    }
    let (mean, spread) = mean_and_spread(samples.iter().map(|s| Vector3::from(s.gyro_rad_s)));
    (spread <= 5.0 * gyro_sigma * 3f64.sqrt()).then_some(mean)
}

/// The mean of the accelerometer's readings in the first sample's frame,
/// and how far it may be from gravity there beyond the prior's σ, m/s².
///
/// Moving, each reading is turned into the first sample's frame by the
/// gyro (a walk turns the body by degrees in half a second). Still (the
/// readings scatter no more than the accelerometer's noise), they are
/// not: the body does not turn, and turning them by the gyro's bias
/// (EuRoC's reaches 0.08 rad/s) would tilt the mean by a degree. The
/// readings' spread is not added to the σ: a smooth acceleration moves
/// the mean as much as it moves one reading while the spread stays
/// small, and a σ widened by a walk's shaking (metres per second
/// squared) is beyond what the filter can linearise about.
fn mean_specific_force(samples: &[ImuSample], accel_sigma: f64) -> (Vector3<f64>, f64) {
    let n = samples.len() as f64;
    if !moving(samples, accel_sigma) {
        let raw = samples
            .iter()
            .map(|s| Vector3::from(s.accel_m_s2))
            .sum::<Vector3<f64>>()
            / n;
        return (raw, 0.0);
    }
    let mut r = nalgebra::UnitQuaternion::identity();
    let mut sum = Vector3::zeros();
    for (k, s) in samples.iter().enumerate() {
        if k > 0 {
            let prev = &samples[k - 1];
            let dt = (s.stamp_ns - prev.stamp_ns) as f64 * 1e-9;
            let w = 0.5 * (Vector3::from(prev.gyro_rad_s) + Vector3::from(s.gyro_rad_s));
            r *= nalgebra::UnitQuaternion::from_scaled_axis(w * dt);
        }
        sum += r * Vector3::from(s.accel_m_s2);
    }
    (sum / n, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// 200 Hz readings of a body shaken along x at 2 Hz by 2 m/s²: far
    /// beyond the accelerometer's noise, so the start reads it as moving.
    fn shaken(seconds: f64) -> Vec<ImuSample> {
        (0..(seconds * 200.0) as i64)
            .map(|k| {
                let t = k as f64 / 200.0;
                ImuSample {
                    stamp_ns: k * 5_000_000,
                    gyro_rad_s: [0.0; 3],
                    accel_m_s2: [2.0 * (4.0 * std::f64::consts::PI * t).sin(), 0.0, 9.81],
                }
            })
            .collect()
    }

    /// The second at which the filter started, fed `samples`.
    fn started_after(cfg: FilterConfig, samples: &[ImuSample]) -> Option<f64> {
        let mut f = Filter::new(cfg, Vec::new());
        samples.iter().find_map(|s| {
            f.process_imu(s);
            f.is_initialized().then_some(s.stamp_ns as f64 * 1e-9)
        })
    }

    #[test]
    fn gravity_from_readings_in_motion_waits_for_the_longer_window() {
        let cfg = FilterConfig::default();
        let wait = cfg.gravity.initial_window_moving_s;
        let at = started_after(cfg, &shaken(wait + 1.0)).expect("started");
        assert!(
            (at - wait).abs() < 0.01,
            "started after {at} s, not {wait} s"
        );
    }

    /// Two seconds of 200 Hz readings of a body standing level, its gyro
    /// reading `rate` plus white noise at the configured density (seeded).
    fn standing(cfg: &FilterConfig, rate: Vector3<f64>) -> Vec<ImuSample> {
        use rand::{rngs::StdRng, Rng, SeedableRng};
        use rand_distr::StandardNormal;
        let mut rng = StdRng::seed_from_u64(11);
        let sg = cfg.imu.gyro_noise_density * 200f64.sqrt();
        let sa = cfg.imu.accel_noise_density * 200f64.sqrt();
        let mut noise = |s: f64| Vector3::from_fn(|_, _| s * rng.sample::<f64, _>(StandardNormal));
        (0..400)
            .map(|k| ImuSample {
                stamp_ns: k * 5_000_000,
                gyro_rad_s: (rate + noise(sg)).into(),
                accel_m_s2: (Vector3::new(0.0, 0.0, 9.81) + noise(sa)).into(),
            })
            .collect()
    }

    /// How far the attitude turned after `samples`, rad.
    fn turned(cfg: FilterConfig, samples: &[ImuSample]) -> (f64, Filter) {
        let mut f = Filter::new(cfg, Vec::new());
        for s in samples {
            f.process_imu(s);
        }
        (f.state.r.angle(), f)
    }

    #[test]
    fn a_still_start_reads_the_gyro_bias_from_its_window() {
        // A bias the size of EuRoC's, several σ of the default prior.
        let bias = Vector3::new(-0.002, 0.021, 0.076);
        let cfg = FilterConfig::default();
        let samples = standing(&cfg, bias);
        let (angle, f) = turned(cfg.clone(), &samples);
        assert!(f.stats.gyro_bias_from_still_start);
        assert!((f.state.bg - bias).amax() < 1e-3, "{:?}", f.state.bg);
        assert!(
            angle < 0.1f64.to_radians(),
            "turned {}°",
            angle.to_degrees()
        );
        let mut off = cfg;
        off.initial.gyro_bias_from_still_start = false;
        let (angle_off, f_off) = turned(off, &samples);
        assert!(!f_off.stats.gyro_bias_from_still_start);
        assert!(angle_off > 10.0 * angle, "{angle_off} rad against {angle}");
    }

    #[test]
    fn a_steady_turn_at_the_start_is_not_taken_for_a_bias() {
        // Beyond five σ of the bias's prior: a turn (a turntable), whatever
        // the still accelerometer says. Just after the start: without
        // images, a longer steady turn is later taken for a standstill.
        let cfg = FilterConfig::default();
        let rate = Vector3::new(0.0, 0.0, 6.0 * cfg.initial.gyro_bias_sigma_rad_s);
        let samples = standing(&cfg, rate);
        let (_, f) = turned(cfg, &samples[..60]);
        assert!(f.is_initialized());
        assert!(!f.stats.gyro_bias_from_still_start);
        assert!(f.state.bg.amax() < 0.2 * rate.z, "{:?}", f.state.bg);
    }

    #[test]
    fn a_start_in_motion_keeps_the_gyro_bias_prior() {
        let (_, f) = turned(FilterConfig::default(), &shaken(4.0));
        assert!(!f.stats.gyro_bias_from_still_start);
    }

    #[test]
    fn a_restarted_feature_source_leaves_no_point_under_its_old_ids() {
        use crate::tests::{add_three_points, first_camera, moving_filter_with, second_camera};
        let mut f = moving_filter_with(vec![first_camera(), second_camera()]);
        add_three_points(&mut f);
        f.add_point(1, 1, nalgebra::Vector2::new(0.05, 0.1), 3.0, 1.0);
        let (cam0, cam1) = (f.state.mounts[0].camera, f.state.mounts[1].camera);
        for cam in [cam0, cam1] {
            for id in 1..=3 {
                f.tracks.insert((cam, id), Default::default());
            }
        }
        f.forget_tracks(cam0);
        assert!(f.state.point_tracks(cam0).is_empty());
        assert_eq!(f.state.point_tracks(cam1).len(), 1);
        assert!(f.tracks.keys().all(|(cam, _)| *cam == cam1));
        assert_eq!(f.tracks.len(), 3);
        assert_eq!(f.state.cov.dim(), f.state.dim());
        assert_eq!(f.stats.feature_source_restarts, 1);
    }

    #[test]
    fn a_known_gravity_starts_at_the_first_sample_even_in_motion() {
        let mut cfg = FilterConfig::default();
        cfg.gravity.prior = GravityPrior::Known {
            gravity_world_m_s2: Vector3::new(0.0, 0.0, -9.81),
            sigma_m_s2: 0.01,
        };
        assert_eq!(started_after(cfg, &shaken(1.0)), Some(0.0));
    }
}
