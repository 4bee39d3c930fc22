//! `isfm run`: the filter over a dataset (or a simulation, in memory),
//! with its outputs and the summary of how it did.

use anyhow::bail;
use indicatif::{ProgressBar, ProgressStyle};
use isfm_dataset::tum::StampedPose;
use isfm_dataset::CalibPrior;
use isfm_dataset::CameraSensor;
use isfm_filter::runner::{merged, replay, Merged, Step};
use isfm_filter::startup::{HandEyeOptions, HandEyeStartup, StartupStep};
use isfm_filter::{Filter, FilterConfig, FilterStats, GravityPrior};
use isfm_proto::state::cov_index;
use isfm_proto::{FeatureFrame, ImuSample, StateEstimate, StatusFlags};
use isfm_validator::{ate, block_nees, calib_errors, gravity_dir_err_deg, Alignment};
use nalgebra::{Isometry3, Vector3};
use serde::Serialize;
use std::collections::HashMap;

use crate::input::RunInput;
use crate::truth::Truth;
use std::time::Instant;

/// How gravity starts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GravityStart {
    /// From the first accelerometer reading; its direction is estimated.
    Accel,
    /// From the ground truth, held nearly fixed ("known gravity").
    Truth,
}

impl std::str::FromStr for GravityStart {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "accel" => Ok(GravityStart::Accel),
            "truth" => Ok(GravityStart::Truth),
            other => Err(format!("{other:?}: expected accel or truth")),
        }
    }
}

/// How to run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Cameras to use.
    pub cams: Vec<u8>,
    /// Calibration prior.
    pub calib_prior: CalibPrior,
    /// Seed.
    pub seed: u64,
    /// Inertial only.
    pub no_vision: bool,
    /// How gravity starts.
    pub gravity: GravityStart,
    /// The hand-eye start-up of a wide rotation prior.
    pub startup: HandEyeOptions,
    /// The filter's tuning (its seed, the IMU noise of the input and the
    /// gravity start are set from the rest of the options).
    pub filter: FilterConfig,
    /// Keep `filter`'s IMU noise rather than take the input's (the user
    /// gave it).
    pub keep_imu_noise: bool,
    /// Draw a progress bar.
    pub progress: bool,
}

impl Default for RunOptions {
    /// Camera 0 from the truth, gravity from the accelerometer, the
    /// filter's defaults, seed 0, no progress bar.
    fn default() -> Self {
        RunOptions {
            cams: vec![0],
            calib_prior: CalibPrior::Truth,
            seed: 0,
            no_vision: false,
            gravity: GravityStart::Accel,
            startup: HandEyeOptions::default(),
            filter: FilterConfig::default(),
            keep_imu_noise: false,
            progress: false,
        }
    }
}

/// The figures of a run (`summary.json`). Error fields are present only
/// where ground truth or a reference exists.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Summary {
    /// Time span of the IMU data, s.
    pub duration_s: f64,
    /// Path length (ground truth where there is one), m.
    pub distance_m: f64,
    /// ATE RMSE of the position after SE(3) alignment (`evo_ape -a`), m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ate_rmse_m: Option<f64>,
    /// ATE RMSE of the orientation after SE(3) alignment, degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ate_rot_deg: Option<f64>,
    /// Position error at the end, without alignment (the filter's world is
    /// the IMU frame at start), m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub final_position_error_m: Option<f64>,
    /// Camera-IMU rotation error at the start (the prior), degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calib_rot_err_start_deg: Option<f64>,
    /// Camera-IMU translation error at the start (the prior), m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calib_trans_err_start_m: Option<f64>,
    /// Camera-IMU rotation error after the hand-eye calibration, when the
    /// prior was too wide for the filter, degrees (worst camera).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub handeye_rot_err_deg: Option<f64>,
    /// Hand-eye estimates refused for fitting worse than
    /// `startup.max_residual_rad`, and the best of their residuals,
    /// degrees.
    pub handeye_refused: u32,
    /// See `handeye_refused`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub handeye_best_refused_deg: Option<f64>,
    /// Camera-IMU rotation error at the end, degrees (worst camera).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calib_rot_err_deg: Option<f64>,
    /// Camera-IMU translation error at the end, m (worst camera).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub calib_trans_err_m: Option<f64>,
    /// The camera-IMU time offset at the end, s (an image stamped `t` was
    /// taken at IMU time `t` plus this).
    pub time_offset_s: f64,
    /// Its 1σ, s.
    pub time_offset_sigma_s: f64,
    /// Its error against the truth, s (simulation).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub time_offset_err_s: Option<f64>,
    /// The pixel noise the filter ended with (learnt, or as given), 1σ,
    /// px, worst camera.
    pub pixel_sigma_px: f64,
    /// The scale it learnt on the gyro's white noise σ (1: as given).
    pub gyro_noise_scale: f64,
    /// The scale it learnt on the accelerometer's white noise σ.
    pub accel_noise_scale: f64,
    /// Gravity direction error at the end, degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gravity_dir_err_deg: Option<f64>,
    /// Mean NEES of the position (3 dof: 3 when consistent).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nees_pos: Option<f64>,
    /// Mean NEES of the orientation (3 dof).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub nees_rot: Option<f64>,
    /// RMS error of the points in the state at the end (simulation), m.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub points_rms_m: Option<f64>,
    /// Camera frames that updated the state.
    pub camera_updates: u64,
    /// Mean camera step (prediction, update, point management), ms.
    pub mean_update_ms: f64,
    /// Mean IMU step (prediction and update), µs.
    pub mean_imu_update_us: f64,
    /// Data time over filter time.
    pub realtime_factor: f64,
    /// Sensor time without a camera update (gaps longer than the filter's
    /// `vision_lost_after_s`, the start included), s.
    pub blind_s: f64,
    /// Times vision came back after a gap.
    pub vision_gaps: u64,
    /// The longest gap without a camera update, s.
    pub longest_blind_s: f64,
    /// Times the visual part started over (see the filter's
    /// `visual_restart_after_s`).
    pub visual_restarts: u64,
    /// Times the motion part started over after an IMU gap longer than
    /// the filter's `input_gap_restart_s`.
    pub motion_restarts: u64,
    /// The longest such gap, s.
    pub longest_input_gap_s: f64,
    /// Times the images contradicted the IMU's prediction and the pose's
    /// uncertainty was widened for the map to pull it back.
    pub imu_contradictions: u64,
    /// Frames that contradicted it.
    pub contradicted_frames: u64,
    /// Times a bias had moved by more than its covariance allowed over a
    /// window of frames and was widened.
    pub bias_drifts: u64,
    /// Length of the estimated path, m.
    pub path_length_m: f64,
    /// Reference points handed over.
    pub reference_handovers: u64,
    /// Frames at which the body was found standing still and its velocity
    /// updated to zero.
    pub zero_velocity_updates: u64,
    /// Times the norm of gravity was measured (at the start, and when the
    /// filter's σ of it grew or the estimate left it).
    pub gravity_norm_updates: u64,
    /// Whether the gyro bias started from the gyro's mean over a still
    /// first window rather than from its prior.
    pub gyro_bias_from_still_start: bool,
    /// Upper bound on the gyro's white-noise density from the readings'
    /// second differences, rad/s/√Hz (see `isfm_filter::noise_bound`).
    pub gyro_noise_bound: Option<f64>,
    /// The same for the accelerometer, m/s²/√Hz.
    pub accel_noise_bound: Option<f64>,
    /// Tracks that jumped between two frames (a tracker catching a
    /// neighbouring point) and were started over.
    pub tracks_restarted: u64,
    /// Feature observations used and refused.
    pub features_used: u64,
    /// Feature observations refused (RANSAC, χ² gate).
    pub features_rejected: u64,
    /// Tracks not in the state used through the clone window (MSCKF).
    pub window_tracks_used: u64,
    /// Of those offered, refused by the window's χ² gate.
    pub window_tracks_gated: u64,
    /// Points that entered the state, and of those, how many took their
    /// depth from another camera's view (`window.stereo`).
    pub points_added: u64,
    /// See `points_added`.
    pub stereo_points: u64,
    /// Inputs the filter refused (late, non-finite, unknown camera).
    pub inputs_refused: u64,
    /// Quantities not converged at the end, from their σ (state flags).
    pub unconverged: Vec<String>,
}

/// A run's products.
pub struct RunResult {
    /// The figures.
    pub summary: Summary,
    /// IMU pose in the filter's world at every IMU sample.
    pub trajectory: Vec<StampedPose>,
    /// The state at 20 Hz.
    pub states: Vec<StateEstimate>,
    /// Ground truth in the filter's world at the same times as
    /// `trajectory` (where there is ground truth).
    pub groundtruth: Vec<StampedPose>,
    /// The last estimate.
    pub last: StateEstimate,
    /// What the filter did and refused, over the run.
    pub stats: FilterStats,
    /// The filter's configuration as it ran (the options' with the
    /// input's IMU noise and the gravity start).
    pub config: FilterConfig,
    /// The cameras used, with their reference calibration.
    pub cameras: Vec<(u8, CameraSensor)>,
    /// The pose error against ground truth and its σ at 20 Hz (empty
    /// without ground truth): the samples the NEES means average.
    pub consistency: Vec<ConsistencySample>,
}

/// The pose error at one time against ground truth, with the filter's σ
/// for it, for consistency plots.
#[derive(Clone, Debug, PartialEq)]
pub struct ConsistencySample {
    /// Time, ns.
    pub stamp_ns: i64,
    /// True minus estimated position, world frame, m.
    pub position_error_m: [f64; 3],
    /// 1σ of the position, per world axis, m.
    pub position_sigma_m: [f64; 3],
    /// Rotation error `log(R̂ᵀR)`, body frame, rad.
    pub rotation_error_rad: [f64; 3],
    /// 1σ of the rotation, per body axis, rad.
    pub rotation_sigma_rad: [f64; 3],
    /// NEES of the position (3 dof).
    pub nees_pos: f64,
    /// NEES of the rotation (3 dof).
    pub nees_rot: f64,
}

/// A filter ready to run over an input, and what the run measures it
/// against.
pub struct Prepared {
    /// The filter, configured and with its camera priors (after the
    /// hand-eye start-up where the prior needed it).
    pub filter: Filter,
    /// The cameras used, with their reference calibration.
    pub cameras: Vec<(u8, CameraSensor)>,
    /// The worst camera's rotation error after the hand-eye start-up,
    /// degrees, when there was one.
    pub handeye_err_deg: Option<f64>,
    /// Hand-eye estimates refused, and the best refused residual, degrees.
    pub handeye_refused: (u32, Option<f64>),
    /// The worst camera's rotation (degrees) and translation (m) error of
    /// the prior the run was given, before the hand-eye start-up or any
    /// update moved it.
    pub prior_calib_err: Option<(f64, f64)>,
    /// The filter's world (the IMU frame at the first sample) from the
    /// ground truth's, where there is ground truth then.
    pub world_from_gt: Option<Isometry3<f64>>,
    /// Gravity in the filter's world, where there is ground truth.
    pub gravity_truth: Option<Vector3<f64>>,
}

/// The filter `run` would run over `input`: its configuration from the
/// options and the input's IMU noise, its priors from the input's
/// reference calibration, the hand-eye start-up done.
pub fn prepare(input: &RunInput, opts: &RunOptions) -> anyhow::Result<Prepared> {
    let Some(first) = input.imu.first() else {
        bail!("no IMU samples");
    };
    let t0 = first.stamp_ns;
    let truth = Truth {
        rows: &input.groundtruth,
    };
    // The filter's world is the IMU frame at the first sample: find the
    // ground-truth pose there to express the truth in that world.
    let world_from_gt: Option<Isometry3<f64>> = truth.pose(t0).map(|p| p.inverse());
    let gravity_truth: Option<Vector3<f64>> = world_from_gt.and_then(|w| {
        input
            .groundtruth
            .first()
            .map(|g| w.rotation * Vector3::from(g.gravity_world_m_s2))
    });
    let mut cfg = FilterConfig {
        seed: opts.seed,
        ..opts.filter.clone()
    };
    if let Some(n) = input.noise.filter(|_| !opts.keep_imu_noise) {
        cfg.imu = n;
    }
    if opts.gravity == GravityStart::Truth {
        let Some(g) = gravity_truth else {
            bail!("--gravity truth needs ground truth at the first IMU sample");
        };
        cfg.gravity.prior = GravityPrior::Known {
            gravity_world_m_s2: g,
            sigma_m_s2: 1e-3,
        };
    }
    let mut cameras = Vec::new();
    for &c in &opts.cams {
        let Some((_, sensor)) = input.cameras.iter().find(|(i, _)| *i == c) else {
            bail!("camera {c} is not in the dataset");
        };
        cameras.push((c, sensor.clone()));
    }
    let mut priors = isfm_estimator::camera_priors(&cameras, &opts.calib_prior, opts.seed)?;
    let prior_calib_err = worst_calib_err(&cameras, |c| {
        priors
            .iter()
            .find(|p| p.camera == c)
            .map(|p| p.body_from_camera)
    });
    // A rotation prior wider than a few degrees is beyond the filter's
    // linearisation: the start-up finds the rotation first, gyro against
    // the visual rotations of the first seconds, as the estimator service
    // does live; then the filter runs from the start (starting after the
    // window instead would start in motion, where the accelerometer no
    // longer gives gravity).
    let mut handeye_err: Option<f64> = None;
    let mut handeye_refused = (0, None);
    let startup = (!opts.no_vision)
        .then(|| {
            HandEyeStartup::new(
                priors.clone(),
                cfg.camera.pixel_sigma_px,
                opts.startup.clone(),
            )
        })
        .flatten();
    if let Some(mut startup) = startup {
        let mut outcome = StartupStep::GaveUp;
        for next in merged(&input.imu, &input.frames) {
            let step = match next {
                Merged::Imu(_, s) => startup.imu(s),
                Merged::Frame(_, f) => startup.frame(f),
            };
            if !matches!(step, StartupStep::Waiting) {
                outcome = step;
                break;
            }
        }
        handeye_refused = (
            startup.refused(),
            startup.best_refused_residual_rad().map(f64::to_degrees),
        );
        match outcome {
            StartupStep::Found(found) => {
                for f in &found {
                    let he = &f.estimate;
                    let err = cameras
                        .iter()
                        .find(|(c, _)| *c == f.camera)
                        .map(|(_, sensor)| {
                            he.body_from_camera
                                .angle_to(&sensor.body_from_camera.rotation)
                                .to_degrees()
                        });
                    tracing::info!(
                        camera = f.camera,
                        pairs = he.pairs,
                        residual_deg = he.residual_rad.to_degrees(),
                        one_axis = he.unresolved_axis.is_some(),
                        error_deg = err,
                        "hand-eye rotation"
                    );
                    if let Some(err) = err {
                        handeye_err = Some(handeye_err.map_or(err, |e: f64| e.max(err)));
                    }
                }
                priors = startup.priors().to_vec();
                if let Some(t) = HandEyeStartup::time_offset_s(&found) {
                    tracing::info!(time_offset_ms = t * 1e3, "hand-eye time offset");
                    cfg.time_offset.initial_s = t;
                }
            }
            _ if handeye_refused.0 > 0 => tracing::warn!(
                refused = handeye_refused.0,
                best_residual_deg = handeye_refused.1,
                max_residual_deg = opts.startup.max_residual_rad.to_degrees(),
                "hand-eye: every estimate fitted worse than the bound and was refused; the \
                 filter starts from the prior"
            ),
            _ => tracing::warn!(
                "hand-eye: too little rotation for the start-up; the filter starts from the prior"
            ),
        }
    }
    Ok(Prepared {
        filter: Filter::new(cfg, priors),
        cameras,
        handeye_err_deg: handeye_err,
        handeye_refused,
        prior_calib_err,
        world_from_gt,
        gravity_truth,
    })
}

/// The worst camera's rotation (degrees) and translation (m) error of the
/// mountings `mount` gives against the cameras' references; `None` when a
/// camera has none.
fn worst_calib_err(
    cameras: &[(u8, CameraSensor)],
    mount: impl Fn(u8) -> Option<Isometry3<f64>>,
) -> Option<(f64, f64)> {
    let mut worst: Option<(f64, f64)> = None;
    for (c, sensor) in cameras {
        let (r, t) = calib_errors(&mount(*c)?, &sensor.body_from_camera);
        worst = Some(match worst {
            None => (r, t),
            Some((wr, wt)) => (wr.max(r), wt.max(t)),
        });
    }
    worst
}

/// What [`run_observed`] shows its observer after each IMU sample that
/// gave a state.
pub struct Observed<'a> {
    /// The filter, after the sample.
    pub filter: &'a Filter,
    /// The sample's time, ns.
    pub stamp_ns: i64,
    /// The IMU pose then (what `trajectory.tum` gets).
    pub world_from_body: &'a Isometry3<f64>,
    /// The ground truth then, in the filter's world, where there is one.
    pub truth_world_from_body: Option<Isometry3<f64>>,
    /// The whole estimate, at the samples the run records it (every
    /// tenth).
    pub estimate: Option<&'a StateEstimate>,
}

/// Runs the filter over `input`.
pub fn run(input: &RunInput, opts: &RunOptions) -> anyhow::Result<RunResult> {
    run_observed(input, opts, &mut |_| {})
}

/// [`run`], calling `observe` after every IMU sample that gave a state
/// (a live view, pacing): what it does there the filter waits for.
pub fn run_observed(
    input: &RunInput,
    opts: &RunOptions,
    observe: &mut dyn FnMut(Observed<'_>),
) -> anyhow::Result<RunResult> {
    let Prepared {
        mut filter,
        cameras,
        handeye_err_deg: handeye_err,
        handeye_refused,
        prior_calib_err,
        world_from_gt,
        gravity_truth,
    } = prepare(input, opts)?;
    let imu: &[ImuSample] = &input.imu;
    // `prepare` refuses an input without IMU samples.
    let t0 = imu.first().map_or(0, |s| s.stamp_ns);
    let truth = Truth {
        rows: &input.groundtruth,
    };
    let calib_err = |est: &StateEstimate| -> Option<(f64, f64)> {
        worst_calib_err(&cameras, |c| {
            est.cameras
                .iter()
                .find(|e| e.camera == c)?
                .body_from_camera
                .to_nalgebra()
        })
    };
    let frames: &[FeatureFrame] = if opts.no_vision { &[] } else { &input.frames };
    let bar = if opts.progress {
        let b = ProgressBar::new(imu.len() as u64);
        b.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {percent}% {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        b
    } else {
        ProgressBar::hidden()
    };
    let mut trajectory = Vec::with_capacity(input.imu.len());
    let mut gt_traj = Vec::new();
    // The estimate at the stamps where there is ground truth, paired with it.
    let mut est_paired = Vec::new();
    let mut states = Vec::new();
    let (mut nees_p, mut nees_r, mut n_nees) = (0.0, 0.0, 0usize);
    let mut consistency = Vec::new();
    let wall = Instant::now();
    let frames = &frames[frames.partition_point(|f| f.stamp_ns < t0)..];
    let timing = replay(&mut filter, imu, frames, |f, step| {
        let Step::Imu { index, accepted } = step else {
            return;
        };
        // Before the filter starts (gravity's initial window) there is no
        // state to record.
        if !accepted || !f.is_initialized() {
            return;
        }
        let stamp = imu[index].stamp_ns;
        let r = f.estimate_pose();
        trajectory.push(StampedPose {
            stamp_ns: stamp,
            world_from_body: r,
        });
        let truth_now = world_from_gt.zip(truth.pose(stamp)).map(|(w, g)| w * g);
        if let Some(g) = truth_now {
            gt_traj.push(StampedPose {
                stamp_ns: stamp,
                world_from_body: g,
            });
            est_paired.push(StampedPose {
                stamp_ns: stamp,
                world_from_body: r,
            });
        }
        let observed = |estimate| Observed {
            filter: f,
            stamp_ns: stamp,
            world_from_body: &r,
            truth_world_from_body: truth_now,
            estimate,
        };
        if index % 10 != 0 {
            observe(observed(None));
            return;
        }
        let est = f.estimate();
        observe(observed(Some(&est)));
        if index > 0 {
            if let (Some(w), Some(g)) = (world_from_gt, truth.pose(stamp)) {
                let e = isfm_validator::pose_error(&r, &(w * g));
                let cov = &est.covariance;
                let np = block_nees(cov, cov_index::POSITION, e.position_world_m.as_slice());
                let nr = block_nees(cov, cov_index::ROTATION, e.rotation_body_rad.as_slice());
                if let (Some(np), Some(nr)) = (np, nr) {
                    consistency.push(ConsistencySample {
                        stamp_ns: stamp,
                        position_error_m: e.position_world_m.into(),
                        position_sigma_m: cov.sigma3(cov_index::POSITION),
                        rotation_error_rad: e.rotation_body_rad.into(),
                        rotation_sigma_rad: cov.sigma3(cov_index::ROTATION),
                        nees_pos: np,
                        nees_rot: nr,
                    });
                    nees_p += np;
                    nees_r += nr;
                    n_nees += 1;
                }
            }
        }
        states.push(est);
        if index % 200 == 0 {
            bar.set_position(index as u64);
        }
    });
    let filter_time = wall.elapsed();
    bar.finish_and_clear();
    let last = filter.estimate();
    let duration_s = (imu[imu.len() - 1].stamp_ns - t0) as f64 * 1e-9;
    let path_len = |t: &[StampedPose]| {
        t.windows(2)
            .map(|w| {
                (w[1].world_from_body.translation.vector - w[0].world_from_body.translation.vector)
                    .norm()
            })
            .sum::<f64>()
    };
    let noise_bounds = filter.imu_noise_bounds();
    let mut summary = Summary {
        duration_s,
        distance_m: if gt_traj.is_empty() {
            path_len(&trajectory)
        } else {
            path_len(&gt_traj)
        },
        camera_updates: filter.stats().camera_updates,
        mean_update_ms: timing.mean_camera_ms(),
        mean_imu_update_us: timing.mean_imu_us(),
        realtime_factor: duration_s / filter_time.as_secs_f64().max(1e-9),
        blind_s: filter.blind_s(),
        vision_gaps: filter.stats().vision_gaps,
        longest_blind_s: filter.stats().longest_blind_s,
        visual_restarts: filter.stats().visual_restarts,
        motion_restarts: filter.stats().motion_restarts,
        longest_input_gap_s: filter.stats().longest_input_gap_s,
        imu_contradictions: filter.stats().imu_contradictions,
        bias_drifts: filter.stats().bias_drifts,
        contradicted_frames: filter.stats().contradicted_frames,
        path_length_m: path_len(&trajectory),
        reference_handovers: filter.stats().reference_handovers,
        zero_velocity_updates: filter.stats().zero_velocity_updates,
        gravity_norm_updates: filter.stats().gravity_norm_updates,
        gyro_bias_from_still_start: filter.stats().gyro_bias_from_still_start,
        gyro_noise_bound: noise_bounds.map(|b| b.gyro_density),
        accel_noise_bound: noise_bounds.map(|b| b.accel_density),
        tracks_restarted: filter.stats().tracks_restarted,
        features_used: filter.stats().features_used,
        features_rejected: filter.stats().features_rejected,
        window_tracks_used: filter.stats().window_tracks_used,
        window_tracks_gated: filter.stats().window_tracks_gated,
        points_added: filter.stats().points_added,
        stereo_points: filter.stats().stereo_points,
        inputs_refused: filter.stats().late_inputs
            + filter.stats().invalid_inputs
            + filter.stats().frozen_inputs
            + filter.stats().unknown_camera,
        unconverged: StatusFlags::NAMES
            .iter()
            .filter(|(f, _)| last.flags.contains(*f))
            .map(|(_, n)| n.to_string())
            .collect(),
        ..Summary::default()
    };
    if let Some(b) = noise_bounds {
        for c in b.contradictions(&filter.config().imu) {
            tracing::warn!("{c}");
        }
    }
    // A run that was to use the cameras but never updated on one is
    // inertial dead reckoning: its ATE would read as a result.
    let blind_run = !opts.no_vision && summary.camera_updates == 0;
    if blind_run {
        tracing::warn!("no camera frame updated the filter: no ATE or NEES for this run");
    }
    if gt_traj.len() >= 3 && !blind_run {
        // A straight-line trajectory leaves the SE(3) alignment
        // undetermined: the run still has its other figures.
        match ate(&gt_traj, &est_paired, Alignment::Se3) {
            Ok(a) => {
                summary.ate_rmse_m = Some(a.translation_m.rmse);
                summary.ate_rot_deg = Some(a.rotation_deg.rmse);
            }
            Err(e) => tracing::warn!(error = %e, "no ATE"),
        }
        if let (Some(e), Some(g)) = (est_paired.last(), gt_traj.last()) {
            summary.final_position_error_m = Some(
                (e.world_from_body.translation.vector - g.world_from_body.translation.vector)
                    .norm(),
            );
        }
    }
    if n_nees > 0 && !blind_run {
        summary.nees_pos = Some(nees_p / n_nees as f64);
        summary.nees_rot = Some(nees_r / n_nees as f64);
    }
    if let Some((r, t)) = prior_calib_err {
        summary.calib_rot_err_start_deg = Some(r);
        summary.calib_trans_err_start_m = Some(t);
    }
    summary.handeye_rot_err_deg = handeye_err;
    (summary.handeye_refused, summary.handeye_best_refused_deg) = handeye_refused;
    summary.pixel_sigma_px = cameras
        .iter()
        .filter_map(|(c, _)| filter.pixel_sigma_px(*c))
        .fold(0.0, f64::max);
    [summary.gyro_noise_scale, summary.accel_noise_scale] = filter.imu_noise_scale();
    summary.time_offset_s = last.time_offset_s;
    summary.time_offset_sigma_s = last.time_offset_sigma_s;
    summary.time_offset_err_s = input.time_offset_s.map(|t| (last.time_offset_s - t).abs());
    if let Some((r, t)) = calib_err(&last) {
        summary.calib_rot_err_deg = Some(r);
        summary.calib_trans_err_m = Some(t);
    }
    if let Some(g) = gravity_truth {
        summary.gravity_dir_err_deg =
            gravity_dir_err_deg(&Vector3::from(last.gravity_world_m_s2), &g);
    }
    if let (Some((pts, map)), Some(w)) = (&input.points, world_from_gt) {
        let truth_of: HashMap<u64, [f64; 3]> = pts.iter().map(|p| (p.id, p.world_m)).collect();
        let errs: Vec<f64> = filter
            .points()
            .iter()
            .filter_map(|(_, track, est, _)| {
                let pid = (*map.get(track)?)?;
                let t = truth_of.get(&pid)?;
                let t = w * nalgebra::Point3::from(Vector3::from(*t));
                Some((t.coords - est).norm_squared())
            })
            .collect();
        if !errs.is_empty() {
            summary.points_rms_m = Some((errs.iter().sum::<f64>() / errs.len() as f64).sqrt());
        }
    }
    Ok(RunResult {
        summary,
        trajectory,
        states,
        groundtruth: gt_traj,
        last,
        stats: filter.stats().clone(),
        config: filter.config().clone(),
        cameras,
        consistency,
    })
}
