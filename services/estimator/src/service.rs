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
//! (`non_finite`, `implausible`, …); `dropped` — `late` (older than what the
//! filter has already used, or later than the reorder window allowed),
//! `unknown_camera` (a camera without a prior), `restart` (the filter was
//! started over).

use anyhow::Context;
use isfm_bus::{
    Event, Events, HealthCounters, LatestPublisher, Shutdown, TypedPublisher, TypedSubscriber,
    ZenohArgs,
};
use isfm_dataset::CalibPrior;
use isfm_filter::predictor::Predictor;
use isfm_filter::startup::{HandEyeOptions, HandEyeStartup, StartupStep};
use isfm_filter::{CameraPrior, Filter, FilterConfig, FilterStats};
use isfm_proto::{
    topics, CalibrationEstimate, CameraIntrinsics, FeatureFrame, ImuSample, StateEstimate,
    VehicleId,
};
use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::{Duration, Instant};

/// The service's name on its health topic.
pub const SERVICE: &str = "estimator";

/// A source whose time goes back by more than this has started over: the
/// filter starts over with it.
pub const RESET_AFTER_BACKWARDS: Duration = Duration::from_secs(1);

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
    /// Where to send [`Diagnostic`]s, if anywhere (`isfm demo`'s plots).
    pub diagnostics: Option<std::sync::mpsc::Sender<Diagnostic>>,
}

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

/// One input of the filter.
#[derive(Clone, Debug, PartialEq)]
pub enum Input {
    /// An IMU sample.
    Imu(ImuSample),
    /// A feature frame.
    Frame(FeatureFrame),
}

impl Input {
    /// Sensor time, ns.
    pub fn stamp_ns(&self) -> i64 {
        match self {
            Input::Imu(s) => s.stamp_ns,
            Input::Frame(f) => f.stamp_ns,
        }
    }

    /// At equal stamps the IMU sample goes first, as in
    /// [`isfm_filter::runner::replay`]: the filter refuses an IMU sample that is
    /// not after its time, and a frame sets that time.
    fn rank(&self) -> u8 {
        match self {
            Input::Imu(_) => 0,
            Input::Frame(_) => 1,
        }
    }
}

/// Heap entry: ordered by (stamp, rank, arrival).
struct Held {
    key: (i64, u8, u64),
    input: Input,
}

impl PartialEq for Held {
    fn eq(&self, other: &Self) -> bool {
        self.key == other.key
    }
}
impl Eq for Held {}
impl PartialOrd for Held {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Held {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        self.key.cmp(&other.key)
    }
}

/// The least margin [`CameraClock::margin_ns`] allows, ns.
const MIN_MARGIN_NS: f64 = 0.5e6;

/// When a camera's frames come.
#[derive(Clone, Copy, Debug)]
struct CameraClock {
    last_ns: i64,
    /// The frame interval, smoothed over the frames that came about on
    /// time (a gap of dropped frames is not a new rate).
    interval_ns: Option<f64>,
    /// Mean deviation of those intervals from it.
    jitter_ns: f64,
}

impl CameraClock {
    fn new(t: i64) -> CameraClock {
        CameraClock {
            last_ns: t,
            interval_ns: None,
            jitter_ns: 0.0,
        }
    }

    fn frame(&mut self, t: i64) {
        if t <= self.last_ns {
            return;
        }
        let d = (t - self.last_ns) as f64;
        self.last_ns = t;
        match self.interval_ns {
            None => self.interval_ns = Some(d),
            Some(i) if d < 0.5 * i => {
                // The camera got faster: start over from this interval.
                self.interval_ns = Some(d);
                self.jitter_ns = 0.0;
            }
            Some(i) if d <= 1.5 * i => {
                self.jitter_ns = 0.9 * self.jitter_ns + 0.1 * (d - i).abs();
                self.interval_ns = Some(0.9 * i + 0.1 * d);
            }
            Some(_) => {}
        }
    }

    /// How early before its expected stamp the next frame may come: four
    /// times the observed jitter, at least half a millisecond, at most a
    /// quarter of the interval. A frame earlier than that is refused as
    /// late and counted.
    fn margin_ns(&self, interval: f64) -> f64 {
        (4.0 * self.jitter_ns).clamp(MIN_MARGIN_NS, (0.25 * interval).max(MIN_MARGIN_NS))
    }
}

/// Why [`Reorderer::push`] refused an input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refused {
    /// Older than what was already released: the filter cannot use it.
    Late {
        /// How far behind the released time, ns.
        behind_ns: i64,
    },
}

/// Puts the IMU and feature streams back in time order within a bounded
/// window, releasing each input as soon as nothing older can still come.
///
/// The filter needs its inputs in time order, but two topics over a bus
/// arrive interleaved arbitrarily, and a tracker's frames come later than
/// the IMU samples of the same instant. Waiting a fixed window for every
/// input would delay every state by the window, so instead:
///
/// - a frame is released once an IMU sample at or after its stamp has
///   arrived (the IMU is the clock);
/// - an IMU sample is released unless a camera that is delivering may send
///   a frame at or before it (its last frame plus its interval, less a
///   margin for the jitter it has shown) — then it waits for that frame, so
///   that only the samples at or after a frame's instant wait, not the
///   ones before it;
/// - whatever waited `window` of sensor time behind the newest input is
///   released regardless, and a camera that has been silent for longer
///   than its interval plus the window no longer holds anything up (vision
///   lost: the IMU goes on alone).
///
/// Anything older than what was released is refused as late.
///
/// A frame's instant is its stamp plus the camera-IMU time offset
/// ([`Reorderer::set_frame_offset`]): the IMU time its image was taken.
/// The offset is applied when the frame is released, not when it comes
/// in, so that frames held while the filter's estimate of the offset moves
/// still go to the filter in the order it takes them.
pub struct Reorderer {
    window_ns: i64,
    imu: BinaryHeap<Reverse<Held>>,
    /// Keyed by their raw stamps (the offset moves all frames alike).
    frames: BinaryHeap<Reverse<Held>>,
    frame_offset_ns: i64,
    arrivals: u64,
    newest_ns: i64,
    imu_watermark_ns: i64,
    /// Each camera's clock, in raw stamps.
    cameras: BTreeMap<u8, CameraClock>,
    /// (instant, rank) of the last input released.
    released: Option<(i64, u8)>,
}

impl Reorderer {
    /// A reorderer that holds inputs at most `window` of sensor time.
    pub fn new(window: Duration) -> Reorderer {
        Reorderer {
            window_ns: i64::try_from(window.as_nanos()).unwrap_or(i64::MAX),
            imu: BinaryHeap::new(),
            frames: BinaryHeap::new(),
            frame_offset_ns: 0,
            arrivals: 0,
            newest_ns: i64::MIN,
            imu_watermark_ns: i64::MIN,
            cameras: BTreeMap::new(),
            released: None,
        }
    }

    /// Inputs waiting.
    pub fn len(&self) -> usize {
        self.imu.len() + self.frames.len()
    }

    /// Whether nothing waits.
    pub fn is_empty(&self) -> bool {
        self.imu.is_empty() && self.frames.is_empty()
    }

    /// The instant of the last input released, if any.
    pub fn released_ns(&self) -> Option<i64> {
        self.released.map(|(t, _)| t)
    }

    /// The camera-IMU time offset frames are released by from now on, ns
    /// (an image stamped `t` was taken at IMU time `t` plus this).
    pub fn set_frame_offset(&mut self, offset_ns: i64) {
        self.frame_offset_ns = offset_ns;
    }

    /// The instant an input is put in order at.
    fn instant(&self, input: &Input) -> i64 {
        match input {
            Input::Imu(s) => s.stamp_ns,
            Input::Frame(f) => f.stamp_ns.saturating_add(self.frame_offset_ns),
        }
    }

    /// Takes an input in; refuses it (and hands it back) if it is older
    /// than what was released.
    pub fn push(&mut self, input: Input) -> Result<(), (Refused, Input)> {
        let rank = input.rank();
        let t = self.instant(&input);
        if let Some((rt, rr)) = self.released {
            // Equal stamps: an IMU sample after a frame (or a second IMU
            // sample) at the same instant is as late as an older one.
            if (t, rank) < (rt, rr) || (t == rt && rank == 0) {
                let behind_ns = rt.saturating_sub(t);
                return Err((Refused::Late { behind_ns }, input));
            }
        }
        self.newest_ns = self.newest_ns.max(t);
        self.arrivals += 1;
        let stamp = input.stamp_ns();
        let held = Reverse(Held {
            key: (stamp, rank, self.arrivals),
            input,
        });
        match &held.0.input {
            Input::Imu(_) => {
                self.imu_watermark_ns = self.imu_watermark_ns.max(t);
                self.imu.push(held);
            }
            Input::Frame(f) => {
                self.cameras
                    .entry(f.camera)
                    .or_insert_with(|| CameraClock::new(stamp))
                    .frame(stamp);
                self.frames.push(held);
            }
        }
        Ok(())
    }

    /// Whether a camera that is delivering may still send a frame at an
    /// instant before `t`: its next frame is expected one interval after
    /// the last, give or take its jitter. Samples before that go at once,
    /// so that only the IMU samples at or after a frame's instant wait for
    /// it.
    fn frame_due_before(&self, t: i64) -> bool {
        let offset = self.frame_offset_ns as f64;
        self.cameras.values().any(|c| {
            let Some(interval) = c.interval_ns else {
                return false;
            };
            let silent_too_long = (self.newest_ns as f64 - (c.last_ns as f64 + offset))
                > interval + self.window_ns as f64;
            let expected_early = c.last_ns as f64 + offset + interval - c.margin_ns(interval);
            !silent_too_long && expected_early < t as f64
        })
    }

    /// Which queue holds the next input in time order, and its instant:
    /// `true` for the IMU. At equal instants the IMU sample goes first.
    fn head(&self) -> Option<(bool, i64)> {
        let imu = self.imu.peek().map(|h| h.0.key.0);
        let frame = self
            .frames
            .peek()
            .map(|h| h.0.key.0.saturating_add(self.frame_offset_ns));
        match (imu, frame) {
            (Some(a), Some(b)) if a <= b => Some((true, a)),
            (Some(a), None) => Some((true, a)),
            (_, Some(b)) => Some((false, b)),
            (None, None) => None,
        }
    }

    /// Takes back an input released earlier that the caller could not
    /// use yet (what the hand-eye warm-up held), without the lateness
    /// check: it goes out again in time order with what waits.
    pub fn push_back(&mut self, input: Input) {
        let rank = input.rank();
        let stamp = input.stamp_ns();
        self.arrivals += 1;
        let held = Reverse(Held {
            key: (stamp, rank, self.arrivals),
            input,
        });
        match &held.0.input {
            Input::Imu(_) => self.imu.push(held),
            Input::Frame(_) => self.frames.push(held),
        }
    }

    /// The next input that may go to the filter, if any.
    pub fn pop_ready(&mut self) -> Option<Input> {
        let (is_imu, t) = self.head()?;
        let waited_enough = self.newest_ns.saturating_sub(t) >= self.window_ns;
        let ready = waited_enough
            || if is_imu {
                !self.frame_due_before(t)
            } else {
                self.imu_watermark_ns >= t
            };
        if ready {
            self.pop()
        } else {
            None
        }
    }

    /// The oldest input, ready or not (end of stream, shutdown).
    pub fn pop(&mut self) -> Option<Input> {
        let (is_imu, t) = self.head()?;
        let Reverse(held) = if is_imu {
            self.imu.pop()?
        } else {
            self.frames.pop()?
        };
        self.released = Some((t, held.key.1));
        Some(held.input)
    }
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
    states: TypedPublisher<StateEstimate>,
    calibration: TypedPublisher<CalibrationEstimate>,
    imu_used: u64,
    last_calibration_ns: Option<i64>,
    last: Option<StateEstimate>,
    warmup: Option<Warmup>,
    /// Shared with the `state/fast` callback.
    predictor: Arc<Mutex<Predictor>>,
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

    /// Takes an input from the bus; starts over if the source did.
    fn take(&mut self, input: Input) {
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
                tracing::warn!(
                    "hand-eye: too little rotation in {} s; starting from the prior",
                    self.config.startup.give_up_s
                );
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
                if due_state || due_calibration || fast {
                    let est = self.filter.estimate();
                    if fast {
                        self.predictor().set_base(est.clone());
                    }
                    if due_state {
                        self.states.put(&est).await?;
                    }
                    if due_calibration {
                        self.last_calibration_ns = Some(s.stamp_ns);
                        let cal = CalibrationEstimate::from_state(&est, &self.config.intrinsics);
                        self.calibration.put(&cal).await?;
                        self.counters.set_status(status_line(&est));
                    }
                    self.last = Some(est);
                }
                self.counters.stamp(s.stamp_ns);
            }
            Input::Frame(f) => {
                if !self.filter.process_frame(&f) {
                    self.count_refusal(&before);
                    return Ok(());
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
            }
        }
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
        .input(imu, |e| Input::Imu(e.payload))
        .input(features, |e| Input::Frame(e.payload))
        .every(idle);
    let predictor = Arc::new(Mutex::new(Predictor::new(config.filter.imu)));
    let _fast = if config.fast_state {
        Some(fast_state(session, &v, predictor.clone()).await?)
    } else {
        None
    };
    let mut worker = Worker {
        predictor,
        filter: Worker::new_filter(&config),
        reorder: Reorderer::new(config.reorder_window),
        states: TypedPublisher::new(session, topics::state(&v))
            .await?
            .with_counters(&counters),
        calibration: TypedPublisher::new(session, topics::calibration(&v))
            .await?
            .with_counters(&counters),
        counters: counters.clone(),
        config,
        imu_used: 0,
        last_calibration_ns: None,
        last: None,
        warmup: None,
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
async fn receive(worker: &mut Worker, mut events: Events<Input>) -> Result<(), EstimatorError> {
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
    worker.drain(true).await?;
    // The end of the input (not a pause, which only drains): a warm-up
    // that has not found the rotation yet goes on with the prior it has.
    worker.end_warmup(false).await?;
    worker.drain(true).await
}

/// Arguments of `isfm estimator`.
#[derive(Clone, Debug, clap::Args)]
pub struct EstimatorArgs {
    /// An EuRoC dataset (real or simulated) whose `mav0/cam*/sensor.yaml`
    /// give the reference calibration of every camera, and whose
    /// `imu0/sensor.yaml` (when present) the IMU noise.
    #[arg(long, value_name = "DIR", conflicts_with = "calib")]
    pub dataset: Option<PathBuf>,
    /// A calibration file instead of --dataset: a EuRoC camera
    /// `sensor.yaml`, a Kalibr or OpenVINS camchain (all its cameras), or
    /// isfm's own `calibration.yaml`; repeat for more cameras, in order.
    #[arg(long, value_name = "FILE")]
    pub calib: Vec<PathBuf>,
    /// Where the camera-IMU calibration starts, relative to the reference:
    /// truth (held nearly fixed), identity (no idea of the mounting),
    /// perturbed:DEG,M (rotated DEG degrees and moved M metres, seeded), or
    /// file:PATH (another calibration file). A rotation prior wider than
    /// 5° starts with a hand-eye warm-up: nothing is published until the
    /// gyro against the frames' visual rotations gives the mounting
    /// rotation (about 8 s of turning), then the filter catches up from the
    /// first sample.
    #[arg(long, default_value = "truth", value_name = "PRIOR")]
    pub calib_prior: CalibPrior,
    /// Seed of the perturbation and of the filter's RANSAC.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// How long, in sensor time, an input may wait for older ones of the
    /// other stream before it is used; older inputs are then dropped as
    /// late [default: the configuration's, 100].
    #[arg(long, value_name = "MS")]
    pub reorder_window_ms: Option<f64>,
    /// Publish the state after every N-th IMU sample (1: at IMU rate)
    /// [default: the configuration's, 1].
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u32).range(1..))]
    pub state_decimation: Option<u32>,
    /// The IMU's rate, Hz (sets the filter's discrete measurement noise)
    /// [default: the IMU noise file's, else 200].
    #[arg(long, value_name = "HZ")]
    pub imu_rate: Option<f64>,
    /// The filter's configuration (--config FILE, --imu FILE).
    #[command(flatten)]
    pub settings: crate::ConfigArgs,
    /// Do not publish `state/fast` (the IMU-rate prediction sent as each
    /// sample arrives): a recording then holds only what a replay
    /// reproduces.
    #[arg(long)]
    pub no_fast_state: bool,
    /// How to reach the bus.
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// The estimator service's own options (the `[estimator]` section of a
/// configuration file).
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServiceOptions {
    /// How long, in sensor time, an input may wait for older ones of the
    /// other stream before it is used, ms.
    pub reorder_window_ms: f64,
    /// Publish the state after every N-th IMU sample (1: at IMU rate).
    pub state_decimation: u32,
    /// Publish `state/fast`.
    pub fast_state: bool,
    /// Sensor time between two calibration messages, s.
    pub calibration_period_s: f64,
}

impl Default for ServiceOptions {
    fn default() -> Self {
        ServiceOptions {
            reorder_window_ms: 100.0,
            state_decimation: 1,
            fast_state: true,
            calibration_period_s: 1.0,
        }
    }
}

impl EstimatorArgs {
    /// The service configuration these arguments describe.
    pub fn config(&self) -> anyhow::Result<EstimatorConfig> {
        let settings = self.settings.settings()?;
        let mut service: ServiceOptions = settings.file.section("estimator")?;
        if let Some(ms) = self.reorder_window_ms {
            service.reorder_window_ms = ms;
        }
        if let Some(n) = self.state_decimation {
            service.state_decimation = n;
        }
        service.fast_state &= !self.no_fast_state;
        let (sensors, noise) = match &self.dataset {
            Some(dir) => {
                let d = isfm_dataset::euroc::Dataset::open(dir)
                    .with_context(|| format!("opening the dataset {}", dir.display()))?;
                (d.cameras, d.imu_noise)
            }
            None => {
                let mut cams = Vec::new();
                for path in &self.calib {
                    let read = isfm_dataset::calibration::read_cameras(path, 0.0)
                        .with_context(|| format!("reading the calibration {}", path.display()))?;
                    for c in read {
                        let n = u8::try_from(cams.len()).context("too many cameras")?;
                        cams.push((n, c.sensor));
                    }
                }
                (cams, None)
            }
        };
        if sensors.is_empty() {
            tracing::warn!("no camera calibration (--dataset or --calib): inertial only");
        }
        let cameras = crate::camera_priors(&sensors, &self.calib_prior, self.seed)?;
        let mut filter = FilterConfig {
            seed: self.seed,
            ..settings.filter.clone()
        };
        if let Some(n) = noise.filter(|_| !settings.imu_given) {
            filter.imu = n;
        }
        if let Some(hz) = self.imu_rate {
            anyhow::ensure!(
                hz.is_finite() && hz > 0.0,
                "--imu-rate {hz} must be a positive number"
            );
            filter.imu.rate_hz = hz;
        }
        let window = Duration::try_from_secs_f64(service.reorder_window_ms * 1e-3)
            .with_context(|| format!("reorder window {} ms", service.reorder_window_ms))?;
        let period = Duration::try_from_secs_f64(service.calibration_period_s)
            .with_context(|| format!("calibration period {} s", service.calibration_period_s))?;
        anyhow::ensure!(
            service.state_decimation >= 1,
            "state_decimation must be 1 or more"
        );
        let mut config = EstimatorConfig::new(self.zenoh.vehicle.clone(), filter, cameras);
        config.intrinsics = sensors.iter().map(|(n, s)| (*n, s.intrinsics)).collect();
        config.reorder_window = window;
        config.state_decimation = service.state_decimation;
        config.fast_state = service.fast_state;
        config.calibration_period = period;
        config.startup = settings.startup;
        Ok(config)
    }
}

/// `isfm estimator`: estimates until ctrl-c.
pub fn run_cli(args: EstimatorArgs) -> anyhow::Result<()> {
    let config = args.config()?;
    isfm_bus::run_cli(&args.zenoh, SERVICE, |session, shutdown| async move {
        run(&session, config, shutdown).await
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn imu(ms: i64) -> Input {
        Input::Imu(ImuSample {
            stamp_ns: ms * 1_000_000,
            gyro_rad_s: [0.0; 3],
            accel_m_s2: [0.0, 0.0, 9.81],
        })
    }

    fn frame(ms: i64) -> Input {
        Input::Frame(FeatureFrame {
            stamp_ns: ms * 1_000_000,
            camera: 0,
            features: vec![],
        })
    }

    fn drain(r: &mut Reorderer) -> Vec<(i64, bool)> {
        std::iter::from_fn(|| r.pop_ready())
            .map(|i| (i.stamp_ns() / 1_000_000, matches!(i, Input::Imu(_))))
            .collect()
    }

    #[test]
    fn imu_goes_straight_through_without_cameras() {
        let mut r = Reorderer::new(Duration::from_millis(100));
        for t in [0, 5, 10] {
            r.push(imu(t)).unwrap();
            assert_eq!(drain(&mut r), vec![(t, true)]);
        }
    }

    #[test]
    fn a_frame_waits_for_the_imu_and_the_imu_for_a_due_frame() {
        let mut r = Reorderer::new(Duration::from_millis(100));
        // Frames at 0 and 50 ms set the camera's interval.
        r.push(imu(0)).unwrap();
        r.push(frame(0)).unwrap();
        assert_eq!(drain(&mut r), vec![(0, true), (0, false)]);
        // The frame arrives before the IMU sample of its instant: it waits.
        r.push(frame(50)).unwrap();
        assert!(drain(&mut r).is_empty());
        r.push(imu(50)).unwrap();
        assert_eq!(drain(&mut r), vec![(50, true), (50, false)]);
        // IMU before the next frame's instant passes at once…
        r.push(imu(80)).unwrap();
        assert_eq!(drain(&mut r), vec![(80, true)]);
        r.push(imu(95)).unwrap();
        assert_eq!(drain(&mut r), vec![(95, true)]);
        // …at and after it, it waits for the frame.
        r.push(imu(100)).unwrap();
        r.push(imu(105)).unwrap();
        assert!(drain(&mut r).is_empty());
        r.push(frame(100)).unwrap();
        assert_eq!(drain(&mut r), vec![(100, true), (100, false), (105, true)]);
        // Older than what was used: late.
        assert!(matches!(r.push(frame(99)), Err((Refused::Late { .. }, _))));
        assert!(matches!(r.push(imu(100)), Err((Refused::Late { .. }, _))));
    }

    #[test]
    fn frames_go_at_the_offset_of_their_release() {
        let mut r = Reorderer::new(Duration::from_millis(100));
        r.push(imu(0)).unwrap();
        r.push(frame(0)).unwrap();
        assert_eq!(drain(&mut r), vec![(0, true), (0, false)]);
        // A frame stamped 50 comes in while the offset is zero…
        r.push(frame(50)).unwrap();
        for t in [40, 45, 50, 55, 60] {
            r.push(imu(t)).unwrap();
        }
        // …and the filter's offset then moves to −8 ms: the frame's image
        // was taken at IMU time 42, so it goes after the sample at 40 and
        // before the one at 45, none of which is refused.
        r.set_frame_offset(-8_000_000);
        let out: Vec<(i64, bool)> = std::iter::from_fn(|| r.pop_ready())
            .map(|i| (i.stamp_ns() / 1_000_000, matches!(i, Input::Imu(_))))
            .collect();
        assert_eq!(
            out,
            vec![
                (40, true),
                (50, false),
                (45, true),
                (50, true),
                (55, true),
                (60, true)
            ]
        );
        assert!(r.push(imu(61)).is_ok());
    }

    #[test]
    fn a_jittery_camera_holds_the_imu_earlier_than_a_regular_one() {
        // Frames every 50 ms, one camera exact, the other ±3 ms.
        let stamps = |jitter: i64| -> Vec<i64> {
            (0..20)
                .map(|k| 50 * k + if k % 2 == 0 { 0 } else { jitter })
                .collect()
        };
        let held_at = |jitter: i64| -> bool {
            let mut r = Reorderer::new(Duration::from_millis(100));
            let frames = stamps(jitter);
            for &t in &frames {
                r.push(imu(t)).unwrap();
                r.push(frame(t)).unwrap();
                drain(&mut r);
            }
            // The next frame is expected near 1000 ms: a sample 4 ms
            // before it goes past a regular camera, not a jittery one.
            r.push(imu(996)).unwrap();
            drain(&mut r).is_empty()
        };
        assert!(!held_at(0));
        assert!(held_at(3));
    }

    #[test]
    fn a_silent_camera_holds_the_imu_only_for_the_window() {
        let mut r = Reorderer::new(Duration::from_millis(100));
        for t in [0, 50] {
            r.push(imu(t)).unwrap();
            r.push(frame(t)).unwrap();
        }
        drain(&mut r);
        // The camera goes quiet: samples wait, then go once the window
        // has passed behind the newest one.
        let mut out = Vec::new();
        for t in (55..=400).step_by(5) {
            r.push(imu(t)).unwrap();
            out.extend(drain(&mut r));
        }
        assert!(out.iter().all(|(_, is_imu)| *is_imu));
        let first = out.first().copied().unwrap();
        assert_eq!(first.0, 55);
        // Once the camera counts as lost, nothing waits any more.
        assert_eq!(out.last().copied().unwrap().0, 400);
        // A frame that finally comes, too old, is refused.
        assert!(r.push(frame(100)).is_err());
        // A new frame is used and the camera holds the IMU again.
        r.push(frame(405)).unwrap();
        r.push(imu(405)).unwrap();
        assert_eq!(drain(&mut r), vec![(405, true), (405, false)]);
    }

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
