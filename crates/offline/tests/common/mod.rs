//! Runs the filter on simulated data and measures it against the truth.
#![allow(dead_code)]

use isfm_filter::runner::{replay, Step};
use isfm_filter::{CameraPrior, Filter, FilterConfig, GravityPrior};
use isfm_sim::{simulate, Scenario, SimConfig, SimOutput};
use nalgebra::{Isometry3, Vector3};

/// What a run gave, against the truth in the filter's world (the IMU frame
/// at the first sample).
pub struct Outcome {
    pub final_position_error_m: f64,
    pub rms_position_error_m: f64,
    pub mean_nees_pos: f64,
    pub mean_nees_rot: f64,
    pub calib_rot_err_deg: f64,
    pub calib_trans_err_m: f64,
    pub gravity_dir_err_deg: f64,
    pub filter: Filter,
}

pub fn priors_from_truth(sim: &SimOutput) -> Vec<CameraPrior> {
    sim.cameras
        .iter()
        .enumerate()
        .map(|(k, c)| CameraPrior {
            camera: k as u8,
            body_from_camera: c.body_from_camera,
            rotation_sigma_rad: 1e-4,
            translation_sigma_m: 1e-4,
            intrinsics: c.intrinsics,
        })
        .collect()
}

pub fn sim(scenario: Scenario, duration_s: f64, seed: u64) -> SimOutput {
    simulate(&SimConfig::new(scenario, duration_s, seed)).expect("simulation")
}

fn gt_pose(sim: &SimOutput, i: usize) -> Isometry3<f64> {
    sim.groundtruth[i]
        .world_from_body
        .to_nalgebra()
        .expect("finite truth")
}

/// Gravity in the filter's world.
pub fn true_gravity(sim: &SimOutput) -> Vector3<f64> {
    let w0 = gt_pose(sim, 0);
    w0.rotation.inverse() * Vector3::from(sim.gravity_world_m_s2)
}

pub fn known_gravity(sim: &SimOutput, cfg: &mut FilterConfig) {
    cfg.gravity = GravityPrior::Known {
        gravity_world_m_s2: true_gravity(sim),
        sigma_m_s2: 1e-3,
    };
}

pub fn run(sim: &SimOutput, cfg: FilterConfig, priors: Vec<CameraPrior>, vision: bool) -> Outcome {
    run_with(sim, cfg, priors, vision, |_, _| {})
}

/// As [`run`], calling `observe(t, flags)` at 10 Hz.
pub fn run_observing(
    sim: &SimOutput,
    cfg: FilterConfig,
    priors: Vec<CameraPrior>,
    observe: impl FnMut(f64, isfm_proto::StatusFlags),
) -> Outcome {
    run_with(sim, cfg, priors, true, observe)
}

/// The mounting of every camera rotated by `deg` about a fixed axis and
/// moved by `m` metres, with a prior σ covering it.
pub fn perturbed_priors(sim: &SimOutput, deg: f64, m: f64) -> Vec<CameraPrior> {
    let axis = Vector3::new(0.3, -0.8, 0.5).normalize();
    let dir = Vector3::new(-0.6, 0.2, 0.77).normalize();
    priors_from_truth(sim)
        .into_iter()
        .map(|mut p| {
            p.body_from_camera = Isometry3::from_parts(
                nalgebra::Translation3::from(p.body_from_camera.translation.vector + dir * m),
                nalgebra::UnitQuaternion::from_scaled_axis(axis * deg.to_radians())
                    * p.body_from_camera.rotation,
            );
            p.rotation_sigma_rad = deg.to_radians();
            p.translation_sigma_m = m;
            p
        })
        .collect()
}

fn run_with(
    sim: &SimOutput,
    cfg: FilterConfig,
    priors: Vec<CameraPrior>,
    vision: bool,
    mut observe: impl FnMut(f64, isfm_proto::StatusFlags),
) -> Outcome {
    let mut filter = Filter::new(cfg, priors);
    let w0_inv = gt_pose(sim, 0).inverse();
    assert_eq!(sim.imu.len(), sim.groundtruth.len());
    let mut sq = 0.0;
    let mut n = 0usize;
    let mut nees_p = 0.0;
    let mut nees_r = 0.0;
    let mut nn = 0usize;
    let mut last_err = 0.0;
    let frames: &[isfm_proto::FeatureFrame] = if vision { &sim.frames } else { &[] };
    let timing = replay(&mut filter, &sim.imu, frames, |f, step| {
        let Step::Imu { index, .. } = step else {
            return;
        };
        if index % 20 != 0 {
            return;
        }
        let est = f.estimate();
        if index % 20 == 0 {
            observe(index as f64 / 200.0, est.flags);
        }
        let gt = w0_inv * gt_pose(sim, index);
        let e = est.world_from_body.to_nalgebra().expect("finite estimate");
        let dp = e.translation.vector - gt.translation.vector;
        // Right perturbation: R_true = R_est · Exp(δθ).
        let dth = (e.rotation.inverse() * gt.rotation).scaled_axis();
        last_err = dp.norm();
        sq += dp.norm_squared();
        n += 1;
        let c = &est.covariance;
        let d = c.dim as usize;
        let block = |o: usize| nalgebra::Matrix3::from_fn(|i, j| c.data[(o + i) * d + o + j]);
        if index > 0 {
            if let Some(pi) = block(3).try_inverse() {
                nees_p += (dp.transpose() * pi * dp)[(0, 0)];
            }
            if let Some(ri) = block(0).try_inverse() {
                nees_r += (dth.transpose() * ri * dth)[(0, 0)];
            }
            nn += 1;
        }
    });
    eprintln!(
        "timing: imu {:.1} µs, camera {:.3} ms",
        timing.mean_imu_us(),
        timing.mean_camera_ms()
    );
    let est = filter.estimate();
    let (mut rot_err, mut trans_err) = (0.0, 0.0);
    if let Some(c) = est.cameras.first() {
        let e = c.body_from_camera.to_nalgebra().expect("finite");
        let t = sim.cameras[0].body_from_camera;
        rot_err = e.rotation.angle_to(&t.rotation).to_degrees();
        trans_err = (e.translation.vector - t.translation.vector).norm();
    }
    let g = Vector3::from(est.gravity_world_m_s2);
    let gdir = g.angle(&true_gravity(sim)).to_degrees();
    Outcome {
        final_position_error_m: last_err,
        rms_position_error_m: (sq / n.max(1) as f64).sqrt(),
        mean_nees_pos: nees_p / nn.max(1) as f64,
        mean_nees_rot: nees_r / nn.max(1) as f64,
        calib_rot_err_deg: rot_err,
        calib_trans_err_m: trans_err,
        gravity_dir_err_deg: gdir,
        filter,
    }
}

pub fn print(name: &str, o: &Outcome) {
    eprintln!(
        "{name}: final {:.3} m, rms {:.3} m, NEES pos {:.2} rot {:.2}, calib {:.3}° {:.4} m, gravity {:.3}°, stats {:?}",
        o.final_position_error_m,
        o.rms_position_error_m,
        o.mean_nees_pos,
        o.mean_nees_rot,
        o.calib_rot_err_deg,
        o.calib_trans_err_m,
        o.gravity_dir_err_deg,
        o.filter.stats()
    );
}
