//! What comes before the filter (OpenVINS's `ov_init` has the same job):
//! a camera rotation prior too wide for the filter's linearisation is
//! first found by hand-eye calibration ([`handeye`]), the gyro against the
//! visual rotations of the first seconds.
//!
//! [`HandEyeStartup`] is the policy, the same live (the estimator service
//! holds its inputs meanwhile, then starts the filter on them) and offline
//! (`isfm run` finds the priors, then runs the filter from the start): it
//! watches the inputs in time order, tries once the frames span
//! [`HandEyeOptions::window_s`], again every [`HandEyeOptions::retry_s`],
//! and gives up after [`HandEyeOptions::give_up_s`] (the filter then
//! starts from the wide prior, flagged unconverged, as it then is). Only
//! data already seen is used, so a live run stays causal.

pub mod handeye;

use crate::config::CameraPrior;
use handeye::HandEye;
use isfm_proto::{FeatureFrame, ImuSample};

/// How the hand-eye start-up works.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HandEyeOptions {
    /// A camera whose rotation prior σ is wider than this, rad, starts
    /// with hand-eye calibration.
    pub above_rad: f64,
    /// Frames the two frames of a pair are apart.
    pub pair_gap_frames: usize,
    /// A pair starts every this many frames.
    pub pair_stride_frames: usize,
    /// A pair counts when the body turns by at least this between its
    /// frames, rad.
    pub min_turn_rad: f64,
    /// Sensor time after the first frame before the first try, s.
    pub window_s: f64,
    /// Sensor time between tries, s.
    pub retry_s: f64,
    /// Sensor time after the first input after which the start-up gives
    /// up and the filter starts from the prior, s.
    pub give_up_s: f64,
    /// An estimate whose axes fit worse than this (RMS, rad) is refused,
    /// and the start-up tries again later: a bad rotation accepted is
    /// worse than a start a few seconds late.
    pub max_residual_rad: f64,
    /// The camera-IMU time offset is searched within ± this, s, with the
    /// rotation (0: taken as zero); the filter starts its own estimate
    /// there.
    pub time_offset_range_s: f64,
}

impl Default for HandEyeOptions {
    fn default() -> Self {
        HandEyeOptions {
            above_rad: 5f64.to_radians(),
            pair_gap_frames: 10,
            pair_stride_frames: 2,
            min_turn_rad: 3f64.to_radians(),
            window_s: 8.0,
            retry_s: 4.0,
            give_up_s: 30.0,
            max_residual_rad: 5f64.to_radians(),
            time_offset_range_s: 0.1,
        }
    }
}

/// What one camera's hand-eye estimate found.
#[derive(Clone, Debug)]
pub struct HandEyeFound {
    /// The camera.
    pub camera: u8,
    /// The estimate.
    pub estimate: HandEye,
}

/// Where the start-up stands after an input.
#[derive(Clone, Debug)]
pub enum StartupStep {
    /// Still watching.
    Waiting,
    /// Every camera that needed it has its rotation: the priors are ready
    /// ([`HandEyeStartup::priors`]).
    Found(Vec<HandEyeFound>),
    /// Too little rotation for too long: the filter starts from the
    /// priors as they were.
    GaveUp,
}

/// The hand-eye start-up of a run (see the module docs).
#[derive(Clone, Debug)]
pub struct HandEyeStartup {
    options: HandEyeOptions,
    pixel_sigma_px: f64,
    priors: Vec<CameraPrior>,
    imu: Vec<ImuSample>,
    frames: Vec<FeatureFrame>,
    first_ns: Option<i64>,
    first_frame_ns: Option<i64>,
    next_try_ns: i64,
    done: bool,
    refused: u32,
    best_refused_rad: Option<f64>,
}

/// Nanoseconds of a span in seconds (saturating).
fn ns(s: f64) -> i64 {
    (s * 1e9).clamp(0.0, i64::MAX as f64) as i64
}

impl HandEyeStartup {
    /// The start-up for these priors, or `None` when no camera's rotation
    /// prior is wide enough to need it. `pixel_sigma_px` is the tracker's
    /// noise, for the essential matrices' inlier threshold.
    pub fn new(
        priors: Vec<CameraPrior>,
        pixel_sigma_px: f64,
        options: HandEyeOptions,
    ) -> Option<HandEyeStartup> {
        if !priors
            .iter()
            .any(|p| p.rotation_sigma_rad > options.above_rad)
        {
            return None;
        }
        Some(HandEyeStartup {
            options,
            pixel_sigma_px,
            priors,
            imu: Vec::new(),
            frames: Vec::new(),
            first_ns: None,
            first_frame_ns: None,
            next_try_ns: i64::MAX,
            done: false,
            refused: 0,
            best_refused_rad: None,
        })
    }

    /// The priors: as given until the start-up has found the rotations,
    /// with them after.
    pub fn priors(&self) -> &[CameraPrior] {
        &self.priors
    }

    /// Estimates refused so far for fitting worse than
    /// [`HandEyeOptions::max_residual_rad`].
    pub fn refused(&self) -> u32 {
        self.refused
    }

    /// The smallest residual (RMS, rad) of the estimates refused so far:
    /// how far from the bound the start-up came.
    pub fn best_refused_residual_rad(&self) -> Option<f64> {
        self.best_refused_rad
    }

    /// The camera-IMU time offset the estimates found (their mean), s,
    /// once found.
    pub fn time_offset_s(found: &[HandEyeFound]) -> Option<f64> {
        (!found.is_empty()).then(|| {
            found.iter().map(|f| f.estimate.time_offset_s).sum::<f64>() / found.len() as f64
        })
    }

    /// The next IMU sample, in time order with the frames.
    pub fn imu(&mut self, s: &ImuSample) -> StartupStep {
        let step = self.step(s.stamp_ns);
        self.imu.push(*s);
        step
    }

    /// The next frame, in time order with the IMU.
    pub fn frame(&mut self, f: &FeatureFrame) -> StartupStep {
        let step = self.step(f.stamp_ns);
        if self.first_frame_ns.is_none() {
            self.first_frame_ns = Some(f.stamp_ns);
            self.next_try_ns = f.stamp_ns.saturating_add(ns(self.options.window_s));
        }
        self.frames.push(f.clone());
        step
    }

    /// The step for an input stamped `t`, before it is kept: once an input
    /// comes after the window, everything up to its end has been seen.
    fn step(&mut self, t: i64) -> StartupStep {
        if self.done {
            return StartupStep::Waiting;
        }
        let first = *self.first_ns.get_or_insert(t);
        if let Some(from) = self.first_frame_ns.filter(|_| t > self.next_try_ns) {
            let to = self.next_try_ns;
            self.next_try_ns = to.saturating_add(ns(self.options.retry_s));
            if let Some(found) = self.try_estimate(from, to) {
                self.done = true;
                return StartupStep::Found(found);
            }
        }
        if t.saturating_sub(first) >= ns(self.options.give_up_s) {
            self.done = true;
            return StartupStep::GaveUp;
        }
        StartupStep::Waiting
    }

    /// One hand-eye estimate for every camera that needs it, from what was
    /// seen between `from_ns` and `to_ns`; the priors change only when
    /// every such camera got one.
    fn try_estimate(&mut self, from_ns: i64, to_ns: i64) -> Option<Vec<HandEyeFound>> {
        let o = &self.options;
        let mut found = Vec::new();
        for (k, p) in self.priors.iter().enumerate() {
            if p.rotation_sigma_rad <= o.above_rad {
                continue;
            }
            let pairs = handeye::PairOptions {
                gap: o.pair_gap_frames,
                stride: o.pair_stride_frames,
                min_angle_rad: o.min_turn_rad,
                sigma_n: self.pixel_sigma_px / p.intrinsics.fx.max(1.0),
                time_offset_range_s: o.time_offset_range_s,
            };
            let estimate = handeye::estimate(
                &self.imu,
                &self.frames,
                p.camera,
                from_ns,
                to_ns,
                &pairs,
                &p.body_from_camera.rotation,
            )?;
            if estimate.residual_rad > o.max_residual_rad {
                self.refused += 1;
                self.best_refused_rad = Some(
                    self.best_refused_rad
                        .map_or(estimate.residual_rad, |b| b.min(estimate.residual_rad)),
                );
                return None;
            }
            found.push((k, estimate));
        }
        for (k, he) in &found {
            he.apply_to(&mut self.priors[*k]);
        }
        // What was kept for the estimate is not needed any more.
        self.imu = Vec::new();
        self.frames = Vec::new();
        Some(
            found
                .into_iter()
                .map(|(k, estimate)| HandEyeFound {
                    camera: self.priors[k].camera,
                    estimate,
                })
                .collect(),
        )
    }
}
