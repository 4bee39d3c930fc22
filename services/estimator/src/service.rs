//! The estimator on the bus: `isfm estimator`.
//!
//! Subscribes to `isfm/{vehicle}/imu` and `isfm/{vehicle}/cam/*/features`,
//! puts both streams back in time order ([`Reorderer`]), feeds the
//! [`Filter`] and publishes
//!
//! - [`StateEstimate`] on `state` after every `state_decimation`-th IMU
//!   sample the filter used,
//! - [`StateEstimate`] on `state/fast` the moment each IMU sample arrives:
//!   the last filtered state carried forward by the samples the filter has
//!   not used yet ([`isfm_filter::predictor`]). The filter must hold the samples
//!   after a frame's instant until the tracker has delivered that frame and
//!   the camera update is done; this stream is published from Zenoh's
//!   receive callback instead, so neither delays it,
//! - [`CalibrationEstimate`] on `calibration` once per second of sensor
//!   time (not wall time, so a flat-out run records as many as a real-time
//!   one),
//! - [`isfm_proto::Health`] on `health/estimator` about once a second.
//!
//! When no features arrive the filter goes on with the IMU alone; the
//! `VISION_LOST` / `INERTIAL_ONLY` flags of the state come from the filter
//! itself. A new process starts from scratch on its first IMU sample; a
//! source that starts over (its time jumps back by more than
//! [`RESET_AFTER_BACKWARDS`]) starts the filter over too, instead of
//! refusing every sample from then on as late.
//!
//! A camera rotation prior wider than [`HandEyeOptions::above_rad`] starts with a
//! hand-eye warm-up (see `Warmup`): inputs are held until the mounting
//! rotation is found from them, then the filter runs through them.
//!
//! Health causes: `invalid` — the decoder's causes and [`isfm_proto::Validate`]'s
//! (`non_finite`, `implausible`, …), `future_stamp` / `past_stamp` (an
//! IMU sample off the clock that the next did not confirm, a frame far
//! ahead of the IMU: [`crate::clock`]); `dropped` — `late` (older than what the
//! filter has already used, or later than the reorder window allowed),
//! `unknown_camera` (a camera without a prior), `restart` (the filter was
//! started over), `input_gap` (an IMU gap longer than the filter's
//! `input_gap_restart_s`: the motion part started over, calibration,
//! gravity and biases kept), `imu_gap` (a frame after such a gap, which
//! nothing can place), `feature_source_restart` (a camera's feature
//! source started over, its sequence numbers back to an earlier one: a
//! restarted tracker numbers its tracks from 0 again, so the filter
//! forgets that camera's tracks and points before its first frame),
//! `gap` (messages lost on the way, from the sequence numbers),
//! `frozen_imu` (an IMU reading repeated to the bit beyond the filter's
//! `frozen_imu_repeats`: a frozen driver, refused as if the IMU had
//! stopped),
//! `imu_contradicted` (an episode of the images contradicting the IMU's
//! prediction: the pose widened for the map to pull it back, the states
//! flagged `IMU_CONTRADICTED`).

pub use crate::cli::{run_cli, EstimatorArgs, ServiceOptions};
use crate::clock::{ClockStep, ImuClock};
use crate::pace::PaceMeter;
pub use crate::pace::SlowReaders;
use crate::reorder::{Input, Refused, Reorderer};
use isfm_bus::{
    Event, Events, HealthCounters, LatestPublisher, Shutdown, TypedPublisher, TypedSubscriber,
};
use isfm_filter::predictor::Predictor;
use isfm_filter::startup::{HandEyeOptions, HandEyeStartup, StartupStep};
use isfm_filter::{CameraPrior, Filter, FilterConfig, FilterStats};
use isfm_proto::{
    topics, CalibrationEstimate, CameraIntrinsics, FeatureFrame, ImuSample, MapPoint, MapPoints,
    StateEstimate, VehicleId,
};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// The service's name on its health topic.
pub const SERVICE: &str = "estimator";

/// A source whose time goes back by more than this has started over: the
/// filter starts over with it.
pub const RESET_AFTER_BACKWARDS: Duration = Duration::from_secs(1);

/// A jump of the IMU clock of more than [`RESET_AFTER_BACKWARDS`] either
/// way is believed only when the next sample goes on from it.
fn jump_bound_ns() -> i64 {
    i64::try_from(RESET_AFTER_BACKWARDS.as_nanos()).unwrap_or(i64::MAX)
}

/// What the filter reports besides the state, for plots (in-process only:
/// innovations are not part of the bus contract).
#[derive(Clone, Debug, PartialEq)]
pub enum Diagnostic {
    /// An IMU update: innovation (gyro rad/s, accel m/s²).
    Imu {
        /// Sensor time, ns.
        stamp_ns: i64,
        /// Innovation, gyro then accelerometer.
        innovation: [f64; 6],
    },
    /// A camera update.
    Camera {
        /// Sensor time, ns.
        stamp_ns: i64,
        /// Camera index.
        camera: u8,
        /// RMS innovation of the inliers before the update, px.
        rms_innovation_px: f64,
        /// Observations of points in the state.
        observed: usize,
        /// Observations used.
        inliers: usize,
    },
}

/// What [`run`] does.
#[derive(Clone, Debug)]
pub struct EstimatorConfig {
    /// The vehicle whose topics are read and written.
    pub vehicle: VehicleId,
    /// The filter's tuning.
    pub filter: FilterConfig,
    /// The hand-eye start-up of a wide rotation prior.
    pub startup: HandEyeOptions,
    /// One prior per camera; frames of other cameras are dropped.
    pub cameras: Vec<CameraPrior>,
    /// Intrinsics to copy into the calibration messages, by camera.
    pub intrinsics: Vec<(u8, CameraIntrinsics)>,
    /// How long (sensor time) a message may wait for older ones of another
    /// stream before it is used anyway; anything older than what was used
    /// is then late and dropped.
    pub reorder_window: Duration,
    /// Publish the state after every N-th IMU sample (1 = IMU rate).
    pub state_decimation: u32,
    /// Publish `state/fast` as well.
    pub fast_state: bool,
    /// Sensor time between two calibration messages.
    pub calibration_period: Duration,
    /// Sensor time between two messages of the points in the state
    /// ([`isfm_proto::MapPoints`], after the frame that ends the period);
    /// `None` publishes none.
    pub points_period: Option<Duration>,
    /// What the state and calibration publishers do with a reader that
    /// cannot keep up.
    pub slow_readers: SlowReaders,
    /// State messages kept for readers that missed them (a base station
    /// cut off by a partition asks for them back): 0 keeps none.
    pub state_cache: usize,
    /// Where to checkpoint the latest state, every 50 ms of sensor time
    /// ([`crate::resume`]).
    pub checkpoint: Option<PathBuf>,
    /// The pose in the world of a previous run at which this run's world
    /// starts (resumed from its checkpoint): every state is expressed in
    /// the old world, so that it goes on where the old one stopped.
    pub old_from_new: Option<nalgebra::Isometry3<f64>>,
    /// Gravity from the checkpoint, for a first sample close to it.
    pub resumed_gravity: Option<crate::resume::ResumedGravity>,
    /// Where to send [`Diagnostic`]s, if anywhere (`isfm demo`'s plots).
    pub diagnostics: Option<std::sync::mpsc::Sender<Diagnostic>>,
}

/// [`EstimatorConfig::points_period`]'s default: a viewer's rate, and
/// every point of the state each time.
pub const DEFAULT_POINTS_PERIOD: Duration = Duration::from_millis(100);

/// [`EstimatorConfig::state_cache`]'s default, in states: at the IMU's
/// rate, long enough for a partition of several seconds and the
/// reconnection after it. Each state carries its full covariance, so the
/// cache's memory is this many times a whole state message.
pub const DEFAULT_STATE_CACHE: usize = 4_000;

impl EstimatorConfig {
    /// A configuration with the service defaults: 100 ms reorder window,
    /// state at IMU rate and `state/fast` too, calibration at 1 Hz, no
    /// diagnostics.
    pub fn new(vehicle: VehicleId, filter: FilterConfig, cameras: Vec<CameraPrior>) -> Self {
        EstimatorConfig {
            vehicle,
            filter,
            startup: HandEyeOptions::default(),
            cameras,
            intrinsics: Vec::new(),
            reorder_window: Duration::from_millis(100),
            state_decimation: 1,
            fast_state: true,
            calibration_period: Duration::from_secs(1),
            points_period: Some(DEFAULT_POINTS_PERIOD),
            slow_readers: SlowReaders::Auto,
            state_cache: DEFAULT_STATE_CACHE,
            checkpoint: None,
            old_from_new: None,
            resumed_gravity: None,
            diagnostics: None,
        }
    }
}

/// What a run ended with.
#[derive(Clone, Debug)]
pub struct EstimatorReport {
    /// State messages published.
    pub states_published: u64,
    /// The last estimate, if the filter ever started.
    pub last: Option<StateEstimate>,
    /// The filter's counters (of the last filter, after a restart).
    pub stats: FilterStats,
    /// The final health counters.
    pub health: isfm_proto::Health,
}

impl std::fmt::Display for EstimatorReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} states published; {}",
            self.states_published,
            self.health.summary()
        )
    }
}

/// Why the estimator failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EstimatorError {
    /// The bus failed.
    #[error(transparent)]
    Bus(#[from] isfm_bus::BusError),
    /// The configuration is unusable.
    #[error("{0}")]
    Config(String),
}

/// The hand-eye warm-up of a run whose camera rotation prior is too wide
/// for the filter ([`HandEyeStartup`]): the released inputs are held
/// (nothing is published) until the gyro against the visual rotations of
/// the held frames gives the mounting rotation; then the filter starts
/// from the first held input with that prior and catches up through
/// everything held. Only data already received is used, so the run stays
/// causal: the first states come out a warm-up late, not from the future.
struct Warmup {
    startup: HandEyeStartup,
    held: Vec<Input>,
}

impl Warmup {
    /// The warm-up the configuration needs, if any.
    fn new(config: &EstimatorConfig) -> Option<Warmup> {
        let startup = HandEyeStartup::new(
            config.cameras.clone(),
            config.filter.camera.pixel_sigma_px,
            config.startup.clone(),
        )?;
        Some(Warmup {
            startup,
            held: Vec::new(),
        })
    }
}

/// The estimator's state of work: the filter, the reorderer and the
/// publishers, so that the receive loop stays readable.
struct Worker {
    config: EstimatorConfig,
    counters: HealthCounters,
    filter: Filter,
    reorder: Reorderer,
    /// The IMU clock that stamps far from it are judged by.
    clock: ImuClock,
    states: TypedPublisher<StateEstimate>,
    calibration: TypedPublisher<CalibrationEstimate>,
    points: TypedPublisher<MapPoints>,
    imu_used: u64,
    last_calibration_ns: Option<i64>,
    last_points_ns: Option<i64>,
    last: Option<StateEstimate>,
    warmup: Option<Warmup>,
    /// Shared with the `state/fast` callback.
    predictor: Arc<Mutex<Predictor>>,
    /// How fast the inputs come, for [`SlowReaders::Auto`].
    pace: PaceMeter,
    checkpoint: Option<crate::resume::Checkpoint>,
    /// The last sequence number of each camera's feature frames.
    feature_seq: HashMap<u8, u64>,
    /// Cameras whose feature source started over, and the stamp of its
    /// first frame: the filter forgets their tracks at the first frame
    /// from then on (the old source's frames still held come first).
    forget_from: HashMap<u8, i64>,
    /// Sensors whose configured noise was found contradicted (warned once).
    noise_warned: std::collections::HashSet<&'static str>,
}

/// IMU samples between two checks of the noise densities against the
/// readings (10 s at 200 Hz).
const NOISE_CHECK_EVERY: u64 = 2000;

/// An input as it comes off the bus: a frame with its publisher's
/// sequence number, which tells a restarted feature source.
enum Received {
    Imu(ImuSample),
    Frame(FeatureFrame, u64),
}

impl Worker {
    fn new_filter(config: &EstimatorConfig) -> Filter {
        let mut f = Filter::new(config.filter.clone(), config.cameras.clone());
        // On a two-core machine a camera update would otherwise hold up
        // the bus threads that deliver `state/fast` by up to a scheduler
        // slice (measured: p99 2 ms instead of 1).
        f.set_pause(std::thread::yield_now);
        f
    }

    fn predictor(&self) -> std::sync::MutexGuard<'_, Predictor> {
        // The predictor holds no invariant a panic elsewhere could break.
        self.predictor
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
    }

    /// What the state and calibration publishers do now with a reader
    /// that cannot keep up.
    fn congestion(&self) -> isfm_bus::Congestion {
        match self.config.slow_readers {
            SlowReaders::Wait => isfm_bus::Congestion::Block,
            SlowReaders::Drop => isfm_bus::Congestion::Drop,
            SlowReaders::Auto if self.pace.faster_than_real_time() => isfm_bus::Congestion::Block,
            SlowReaders::Auto => isfm_bus::Congestion::Drop,
        }
    }

    /// Takes an input from the bus, refusing a stamp far from the IMU's
    /// clock that nothing confirms (see [`crate::clock`]).
    fn take(&mut self, input: Received) {
        let frame = match input {
            Received::Imu(s) => {
                self.resume_gravity(s.stamp_ns);
                let pass = match self.clock.take(s) {
                    ClockStep::Pass(pass) => pass,
                    ClockStep::Held => Vec::new(),
                    ClockStep::Refused { ahead, pass } => {
                        self.refuse_stamp(ahead);
                        pass
                    }
                };
                for s in pass {
                    self.take_in_order(Input::Imu(s));
                }
                return;
            }
            Received::Frame(f, seq) => {
                self.note_feature_seq(&f, seq);
                f
            }
        };
        // Only a frame ahead is refused here: one behind is late, and the
        // reorderer counts it so.
        let ahead = self
            .clock
            .now_ns()
            .is_some_and(|now| frame.stamp_ns > now && !self.clock.near(frame.stamp_ns));
        if ahead {
            self.refuse_stamp(true);
        } else {
            self.take_in_order(Input::Frame(frame));
        }
    }

    /// Warns, once per sensor, where a configured IMU noise density is
    /// above what the readings allow (see `isfm_filter::noise_bound`).
    fn check_imu_noise(&mut self) {
        let Some(b) = self.filter.imu_noise_bounds() else {
            return;
        };
        for c in b.contradictions(&self.config.filter.imu) {
            if self.noise_warned.insert(c.sensor) {
                tracing::warn!("{c}");
            }
        }
    }

    /// A frame whose publisher's number went back comes from a feature
    /// source that started over (a tracker killed and started again):
    /// it numbers its tracks from 0 again, and an id the filter holds
    /// would name another point.
    fn note_feature_seq(&mut self, f: &FeatureFrame, seq: u64) {
        let last = self.feature_seq.insert(f.camera, seq);
        if last.is_some_and(|last| seq <= last) {
            tracing::warn!(
                camera = f.camera,
                seq,
                "the feature source started over: its tracks are forgotten"
            );
            self.forget_from.entry(f.camera).or_insert(f.stamp_ns);
        }
    }

    /// At the first IMU sample of a resumed run: gravity from the
    /// checkpoint when the sample is close to it, so that the filter
    /// starts at once with the tilt it had instead of waiting for the
    /// accelerometer's window.
    fn resume_gravity(&mut self, stamp_ns: i64) {
        let Some(g) = self.config.resumed_gravity.take() else {
            return;
        };
        if self.filter.is_initialized() {
            return;
        }
        match g.prior(stamp_ns) {
            Some(prior) => {
                if let isfm_filter::GravityPrior::Known { sigma_m_s2, .. } = &prior {
                    tracing::info!(
                        sigma_m_s2,
                        after_s = (stamp_ns - g.stamp_ns) as f64 * 1e-9,
                        "resuming with the checkpoint's gravity"
                    );
                }
                self.config.filter.gravity.prior = prior;
                self.filter = Self::new_filter(&self.config);
            }
            None => tracing::info!(
                gap_s = (stamp_ns - g.stamp_ns) as f64 * 1e-9,
                "the checkpoint is too old for its gravity: from the accelerometer"
            ),
        }
    }

    /// Counts an input whose stamp is far from the IMU's clock.
    fn refuse_stamp(&self, ahead: bool) {
        let cause = if ahead { "future_stamp" } else { "past_stamp" };
        if self.counters.invalid(cause) {
            tracing::warn!(
                cause,
                clock_ns = self.clock.now_ns(),
                "refusing an input stamped far from the IMU's clock (logged once per cause)"
            );
        }
    }

    /// The end of the input: a sample held off the clock goes in, since
    /// nothing came to refute it.
    fn release_held(&mut self) {
        if let Some(s) = self.clock.release() {
            self.take_in_order(Input::Imu(s));
        }
    }

    /// Puts an input in time order; starts over if the source did.
    fn take_in_order(&mut self, input: Input) {
        let stamp = input.stamp_ns();
        let is_imu = matches!(input, Input::Imu(_));
        self.reorder.set_frame_offset(self.filter.time_offset_ns());
        match self.reorder.push(input) {
            Ok(()) => {}
            Err((Refused::Late { behind_ns }, input)) => {
                let reset = i64::try_from(RESET_AFTER_BACKWARDS.as_nanos()).unwrap_or(i64::MAX);
                if is_imu && behind_ns > reset {
                    tracing::warn!(
                        stamp_ns = stamp,
                        behind_s = behind_ns as f64 * 1e-9,
                        "IMU time went back: the source started over, so does the filter"
                    );
                    self.counters.dropped("restart");
                    self.filter = Self::new_filter(&self.config);
                    self.predictor().reset();
                    if self.warmup.is_some() {
                        self.warmup = Warmup::new(&self.config);
                    }
                    self.reorder = Reorderer::new(self.config.reorder_window);
                    self.imu_used = 0;
                    self.last_calibration_ns = None;
                    // A fresh reorderer accepts anything.
                    let _ = self.reorder.push(input);
                } else if self.counters.dropped("late") {
                    tracing::warn!(
                        stamp_ns = stamp,
                        behind_ms = behind_ns as f64 * 1e-6,
                        "dropping input older than the filter's time (logged once)"
                    );
                }
            }
        }
    }

    /// Feeds every input that is ready.
    async fn drain(&mut self, everything: bool) -> Result<(), EstimatorError> {
        loop {
            // The filter's offset of now: the last frame's update moved it.
            self.reorder.set_frame_offset(self.filter.time_offset_ns());
            let next = if everything {
                self.reorder.pop()
            } else {
                self.reorder.pop_ready()
            };
            let Some(input) = next else { return Ok(()) };
            self.accept(input).await?;
            // Flat out, input is always ready and the filter would hold
            // its runtime thread for the whole run: let the other tasks
            // (in `isfm demo`, the logger and validator) in between.
            tokio::task::yield_now().await;
        }
    }

    /// Feeds an input to the filter, or holds it while the hand-eye
    /// warm-up runs.
    async fn accept(&mut self, input: Input) -> Result<(), EstimatorError> {
        let Some(w) = &mut self.warmup else {
            return self.feed(input).await;
        };
        let step = match &input {
            Input::Imu(s) => w.startup.imu(s),
            Input::Frame(f) => w.startup.frame(f),
        };
        w.held.push(input);
        match step {
            StartupStep::Waiting => Ok(()),
            StartupStep::Found(found) => {
                for f in &found {
                    tracing::info!(
                        camera = f.camera,
                        pairs = f.estimate.pairs,
                        residual_deg = f.estimate.residual_rad.to_degrees(),
                        one_axis = f.estimate.unresolved_axis.is_some(),
                        "hand-eye rotation found"
                    );
                }
                self.config.cameras = w.startup.priors().to_vec();
                if let Some(t) = HandEyeStartup::time_offset_s(&found) {
                    tracing::info!(time_offset_ms = t * 1e3, "hand-eye time offset");
                    self.config.filter.time_offset.initial_s = t;
                }
                self.end_warmup(true).await
            }
            StartupStep::GaveUp => {
                let refused = w.startup.refused();
                if refused > 0 {
                    tracing::warn!(
                        refused,
                        best_residual_deg =
                            w.startup.best_refused_residual_rad().map(f64::to_degrees),
                        "hand-eye: every estimate in {} s fitted worse than the bound and was \
                         refused; starting from the prior",
                        self.config.startup.give_up_s
                    );
                } else {
                    tracing::warn!(
                        "hand-eye: too little rotation in {} s; starting from the prior",
                        self.config.startup.give_up_s
                    );
                }
                self.counters.dropped("handeye_failed");
                self.end_warmup(false).await
            }
        }
    }

    /// Ends the warm-up: a fresh filter (with the hand-eye rotation when
    /// `found`) takes everything held, in order, as the drain goes on.
    async fn end_warmup(&mut self, found: bool) -> Result<(), EstimatorError> {
        let Some(w) = self.warmup.take() else {
            return Ok(());
        };
        if !found && w.held.is_empty() {
            return Ok(());
        }
        self.filter = Self::new_filter(&self.config);
        self.predictor().reset();
        self.counters.set_status(if found {
            "hand-eye rotation found; catching up"
        } else {
            "no hand-eye rotation; from the prior"
        });
        // The inputs held go back to the reorderer, which releases them
        // (they are old: at once) in the order the new filter takes them:
        // each frame at the IMU time of its image, by the filter's offset
        // of the moment it is released, which moves as the catch-up goes.
        for input in w.held {
            self.reorder.push_back(input);
        }
        Ok(())
    }

    /// Counts what the filter refused, by the counter it moved.
    fn count_refusal(&self, before: &FilterStats) {
        let after = self.filter.stats();
        let cause = if after.unknown_camera > before.unknown_camera {
            "unknown_camera"
        } else if after.invalid_inputs > before.invalid_inputs {
            "non_finite"
        } else if after.frozen_inputs > before.frozen_inputs {
            "frozen_imu"
        } else if after.frames_across_imu_gaps > before.frames_across_imu_gaps {
            "imu_gap"
        } else {
            "late"
        };
        if cause == "non_finite" {
            self.counters.invalid(cause);
        } else if self.counters.dropped(cause) {
            tracing::warn!(cause, "the filter refused an input (logged once per cause)");
        }
    }

    async fn feed(&mut self, input: Input) -> Result<(), EstimatorError> {
        let before = self.filter.stats().clone();
        match input {
            Input::Imu(s) => {
                if !self.filter.process_imu(&s) {
                    self.count_refusal(&before);
                    return Ok(());
                }
                if self.filter.stats().motion_restarts > before.motion_restarts
                    && self.counters.dropped("input_gap")
                {
                    tracing::warn!(
                        stamp_ns = s.stamp_ns,
                        gap_s = self.filter.stats().longest_input_gap_s,
                        "IMU gap: the motion started over, calibration and gravity kept (logged once)"
                    );
                }
                // Held for gravity's initial window: no state yet.
                if !self.filter.is_initialized() {
                    self.counters.stamp(s.stamp_ns);
                    return Ok(());
                }
                if let Some(tx) = &self.config.diagnostics {
                    let _ = tx.send(Diagnostic::Imu {
                        stamp_ns: s.stamp_ns,
                        innovation: self.filter.last_imu_innovation(),
                    });
                }
                self.imu_used += 1;
                if self.imu_used.is_multiple_of(NOISE_CHECK_EVERY) {
                    self.check_imu_noise();
                }
                self.pace.imu(s.stamp_ns);
                let due_state = self
                    .imu_used
                    .is_multiple_of(u64::from(self.config.state_decimation.max(1)));
                let period =
                    i64::try_from(self.config.calibration_period.as_nanos()).unwrap_or(i64::MAX);
                let due_calibration = self
                    .last_calibration_ns
                    .is_none_or(|t| s.stamp_ns.saturating_sub(t) >= period);
                // The base of `state/fast` follows every sample, whatever
                // the decimation of `state`.
                let fast = self.config.fast_state;
                let due_checkpoint = self.checkpoint.as_ref().is_some_and(|c| c.due(s.stamp_ns));
                if due_state || due_calibration || fast || due_checkpoint {
                    let mut est = self.filter.estimate();
                    if let Some(t) = &self.config.old_from_new {
                        crate::resume::reframe(&mut est, t);
                    }
                    // Before the state goes out: whoever has a state
                    // knows the checkpoint is at most a period older.
                    if due_checkpoint {
                        if let Some(c) = &mut self.checkpoint {
                            c.write(&est);
                        }
                    }
                    if fast {
                        self.predictor().set_base(est.clone());
                    }
                    if due_state {
                        self.states.put_as(&est, self.congestion()).await?;
                    }
                    if due_calibration {
                        self.last_calibration_ns = Some(s.stamp_ns);
                        let cal = CalibrationEstimate::from_state(&est, &self.config.intrinsics);
                        self.calibration.put_as(&cal, self.congestion()).await?;
                        self.counters.set_status(status_line(&est));
                    }
                    self.last = Some(est);
                }
                self.counters.stamp(s.stamp_ns);
            }
            Input::Frame(f) => {
                if self
                    .forget_from
                    .get(&f.camera)
                    .is_some_and(|&from| f.stamp_ns >= from)
                {
                    self.forget_from.remove(&f.camera);
                    self.filter.forget_tracks(f.camera);
                    // What the old source's tracks had still to give.
                    self.counters.dropped("feature_source_restart");
                }
                if !self.filter.process_frame(&f) {
                    self.count_refusal(&before);
                    return Ok(());
                }
                if self.filter.stats().imu_contradictions > before.imu_contradictions
                    && self.counters.dropped("imu_contradicted")
                {
                    tracing::warn!(
                        stamp_ns = f.stamp_ns,
                        "the images contradict the IMU's prediction: the pose widened for the map \
                         to pull it back (logged once)"
                    );
                }
                let drifts = self.filter.stats().bias_drifts;
                if drifts > before.bias_drifts {
                    // Learnt, not refused: the bias's σ widened for the
                    // images to move it (see `[filter.adapt]`).
                    tracing::info!(
                        stamp_ns = f.stamp_ns,
                        drifts,
                        "a bias moved by more than its random walk allows: widened"
                    );
                }
                if let Some(tx) = &self.config.diagnostics {
                    let r = self.filter.last_camera_update();
                    let _ = tx.send(Diagnostic::Camera {
                        stamp_ns: f.stamp_ns,
                        camera: f.camera,
                        rms_innovation_px: r.rms_innovation_px,
                        observed: r.observed,
                        inliers: r.inliers,
                    });
                }
                self.publish_points(f.stamp_ns).await?;
            }
        }
        Ok(())
    }

    /// The points in the state after the frame at `stamp_ns`, when a
    /// [`EstimatorConfig::points_period`] has passed since the last ones.
    async fn publish_points(&mut self, stamp_ns: i64) -> Result<(), EstimatorError> {
        let Some(period) = self.config.points_period else {
            return Ok(());
        };
        let period = i64::try_from(period.as_nanos()).unwrap_or(i64::MAX);
        if self
            .last_points_ns
            .is_some_and(|t| stamp_ns.saturating_sub(t) < period)
        {
            return Ok(());
        }
        self.last_points_ns = Some(stamp_ns);
        let old_from_new = self.config.old_from_new;
        let points = self
            .filter
            .points()
            .into_iter()
            .map(|(camera, track_id, p, sigma)| {
                // In the world the states are expressed in.
                let p = match &old_from_new {
                    Some(t) => t.transform_point(&p.into()).coords,
                    None => p,
                };
                MapPoint {
                    camera,
                    track_id,
                    position_world_m: p.into(),
                    log_depth_sigma: sigma,
                }
            })
            .collect();
        let msg = MapPoints { stamp_ns, points };
        self.points.put_as(&msg, self.congestion()).await?;
        Ok(())
    }
}

/// One line for the health topic's `status`.
fn status_line(est: &StateEstimate) -> String {
    let names = est.flags.names();
    format!(
        "{} points; {}",
        est.num_points,
        if names.is_empty() {
            "converged".to_owned()
        } else {
            names.join(", ")
        }
    )
}

/// Estimates until `shutdown` (or the session closing), then uses what is
/// still waiting in the reorder buffer and publishes a last health message.
pub async fn run(
    session: &isfm_bus::Session,
    config: EstimatorConfig,
    shutdown: Shutdown,
) -> Result<EstimatorReport, EstimatorError> {
    if config.cameras.is_empty() {
        tracing::warn!("no camera prior: every feature frame will be dropped (inertial only)");
    }
    let counters = HealthCounters::new(SERVICE);
    let v = config.vehicle.clone();
    // Subscribers first, then health: a first health message means the
    // estimator is listening.
    let imu = TypedSubscriber::<ImuSample>::new(session, topics::imu(&v), &counters)
        .await?
        .validated();
    let features =
        TypedSubscriber::<FeatureFrame>::new(session, topics::features_all(&v), &counters)
            .await?
            .validated();
    let idle = config.reorder_window.max(Duration::from_millis(20));
    let events = Events::new(shutdown)
        .input(imu, |e| Received::Imu(e.payload))
        .input(features, |e| Received::Frame(e.payload, e.header.seq))
        .every(idle);
    let predictor = Arc::new(Mutex::new(Predictor::new(config.filter.imu)));
    let _fast = if config.fast_state {
        Some(fast_state(session, &v, predictor.clone()).await?)
    } else {
        None
    };
    let state_cache = isfm_bus::PublicationCache::new(config.state_cache);
    let _cache_server = AbortOnDrop(state_cache.serve(session, &topics::state(&v)).await?);
    let mut worker = Worker {
        predictor,
        filter: Worker::new_filter(&config),
        reorder: Reorderer::new(config.reorder_window),
        clock: ImuClock::new(jump_bound_ns()),
        states: TypedPublisher::adaptive(session, topics::state(&v))
            .await?
            .with_counters(&counters)
            .with_cache(&state_cache),
        calibration: TypedPublisher::adaptive(session, topics::calibration(&v))
            .await?
            .with_counters(&counters),
        points: TypedPublisher::adaptive(session, topics::points(&v))
            .await?
            .with_counters(&counters),
        pace: PaceMeter::default(),
        checkpoint: config
            .checkpoint
            .clone()
            .map(crate::resume::Checkpoint::new),
        counters: counters.clone(),
        config,
        imu_used: 0,
        last_calibration_ns: None,
        last_points_ns: None,
        last: None,
        warmup: None,
        feature_seq: HashMap::new(),
        forget_from: HashMap::new(),
        noise_warned: Default::default(),
    };
    counters.set_status("waiting for IMU");
    worker.warmup = Warmup::new(&worker.config);
    if worker.warmup.is_some() {
        counters.set_status("hand-eye: waiting for rotation");
    }
    isfm_bus::with_health(
        session,
        &v,
        &counters,
        receive(&mut worker, events),
        |r| match r {
            Ok(()) => "stopped".to_owned(),
            Err(e) => format!("failed: {e}"),
        },
    )
    .await?;
    let last = worker.last.take().or_else(|| {
        worker
            .filter
            .is_initialized()
            .then(|| worker.filter.estimate())
    });
    Ok(EstimatorReport {
        states_published: worker.states.next_seq(),
        last,
        stats: worker.filter.stats().clone(),
        health: counters.snapshot(),
    })
}

/// Publishes `state/fast` from Zenoh's receive callback of the IMU topic:
/// there it runs on Zenoh's own thread, so a camera update in progress on
/// the filter's thread does not delay it, nor does a wake-up of the async
/// runtime.
async fn fast_state(
    session: &isfm_bus::Session,
    v: &VehicleId,
    predictor: Arc<Mutex<Predictor>>,
) -> Result<isfm_bus::CallbackSubscriber, EstimatorError> {
    use isfm_proto::{Envelope, Validate};
    let publisher = LatestPublisher::<StateEstimate>::new(session, topics::state_fast(v)).await?;
    let logged = std::sync::Once::new();
    let sub =
        isfm_bus::subscribe_callback(session, topics::imu(v), move |env: Envelope<ImuSample>| {
            // Invalid samples are the filter subscription's to count.
            if env.payload.validate().is_err() {
                return;
            }
            let est = predictor
                .lock()
                .unwrap_or_else(PoisonError::into_inner)
                .on_imu(&env.payload);
            if let Some(est) = est {
                if let Err(e) = publisher.put(&est) {
                    logged.call_once(
                        || tracing::warn!(error = %e, "state/fast: put failed (logged once)"),
                    );
                }
            }
        })
        .await?;
    Ok(sub)
}

/// The receive loop: every input into the reorderer and on to the filter
/// as soon as it may go.
async fn receive(worker: &mut Worker, mut events: Events<Received>) -> Result<(), EstimatorError> {
    // When the inputs stop (a paced source at its end, or killed), what
    // waits for a frame that will not come must still be used: after a
    // window of wall time without input, everything is released (the
    // event stream ticks at that period).
    let idle = worker.config.reorder_window.max(Duration::from_millis(20));
    let mut last_input = Instant::now();
    while let Some(event) = events.next().await {
        match event {
            Event::Input(input) => {
                worker.take(input);
                last_input = Instant::now();
                worker.drain(false).await?;
            }
            Event::Tick => {
                if last_input.elapsed() >= idle && !worker.reorder.is_empty() {
                    worker.drain(true).await?;
                }
            }
            Event::Stop => break,
        }
    }
    worker.release_held();
    worker.drain(true).await?;
    // The end of the input (not a pause, which only drains): a warm-up
    // that has not found the rotation yet goes on with the prior it has.
    worker.end_warmup(false).await?;
    worker.drain(true).await
}

/// A background task that ends with its owner.
struct AbortOnDrop(tokio::task::JoinHandle<()>);

impl Drop for AbortOnDrop {
    fn drop(&mut self) {
        self.0.abort();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn calibration_sigmas_come_from_the_covariance() {
        // Started at its first sample (no gravity window), so that one
        // sample gives a state.
        let mut cfg = FilterConfig::default();
        cfg.gravity.initial_window_s = 0.0;
        let mut f = Filter::new(
            cfg,
            vec![CameraPrior {
                camera: 3,
                body_from_camera: nalgebra::Isometry3::identity(),
                rotation_sigma_rad: 0.1,
                translation_sigma_m: 0.2,
                intrinsics: isfm_proto::camera::CameraIntrinsics::euroc_cam0(),
            }],
        );
        assert!(f.process_imu(&ImuSample {
            stamp_ns: 1,
            gyro_rad_s: [0.0; 3],
            accel_m_s2: [0.0, 0.0, 9.81],
        }));
        let cal = CalibrationEstimate::from_state(&f.estimate(), &[]);
        assert_eq!(cal.cameras.len(), 1);
        assert_eq!(cal.cameras[0].camera, 3);
        assert!((cal.cameras[0].rotation_sigma_rad[0] - 0.1).abs() < 1e-9);
        assert!((cal.cameras[0].translation_sigma_m[2] - 0.2).abs() < 1e-9);
    }
}
