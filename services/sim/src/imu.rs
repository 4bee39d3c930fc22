//! IMU synthesis: angular velocity and specific force in the body frame,
//! with white noise and bias random walks in the EuRoC/Kalibr convention.

use crate::motion::Motion;
use isfm_dataset::ImuNoise;
use isfm_proto::{GroundTruth, ImuSample, Pose, Quat};
use nalgebra::{Isometry3, Translation3, Vector3};
use rand::Rng;
use rand_distr::StandardNormal;

/// Gravity in the sim's world, m/s².
pub const GRAVITY_WORLD_M_S2: [f64; 3] = [0.0, 0.0, -9.81];

/// The i-th sample time of a clock at `rate_hz` starting at 0, in ns.
/// Rounding each stamp separately keeps a non-integer period from
/// drifting.
pub fn stamp_ns(i: u64, rate_hz: f64) -> i64 {
    (i as f64 * 1e9 / rate_hz).round() as i64
}

fn gaussian3(rng: &mut impl Rng) -> Vector3<f64> {
    Vector3::new(
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
        rng.sample(StandardNormal),
    )
}

/// Everything [`synthesize`] needs besides the motion.
pub struct ImuSpec {
    /// Sample rate, Hz.
    pub rate_hz: f64,
    /// Number of samples (the last at `(count − 1) / rate`).
    pub count: u64,
    /// Noise densities; zeroed for a noiseless run.
    pub noise: ImuNoise,
    /// Bias at the first sample.
    pub gyro_bias: Vector3<f64>,
    /// Bias at the first sample.
    pub accel_bias: Vector3<f64>,
    /// Added to every stamp, ns.
    pub start_stamp_ns: i64,
    /// Vibration the IMU feels (see [`Vibration`]).
    pub vibration: Vibration,
}

/// What a multicopter's rotors add to its IMU's readings: far more than
/// the datasheet's white noise, and at high frequency only (a real
/// flight's is measured in `docs/experiments.md`).
///
/// Each axis gets `rms · (w_k − w_{k−1}) / √2` with `w` white and of unit
/// variance: high-passed (its spectrum rises as `sin(πf/f_s)`: half its
/// power above a third of the Nyquist frequency), zero-mean, and its sum
/// over any span bounded, so it moves no bias and integrates to no drift.
/// The body's own motion at that frequency is micrometres: the ground
/// truth does not carry it.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Vibration {
    /// RMS per axis added to the accelerometer, m/s².
    pub accel_rms_m_s2: f64,
    /// RMS per axis added to the gyro, rad/s.
    pub gyro_rms_rad_s: f64,
    /// Its own random stream, apart from the white noise's, so that a
    /// seed's other draws do not change with it.
    pub seed: u64,
}

/// Samples the IMU and the ground truth (same stamps, the true biases of
/// each sample).
///
/// Sample k reads `ω(t_k) + b_g,k + n_g` and `R(t_k)ᵀ (a(t_k) − g) + b_a,k
/// + n_a` with `n ~ N(0, (density · √rate)²)` per axis; then
/// `b_{k+1} = b_k + N(0, (random_walk / √rate)²)`.
pub fn synthesize(
    motion: &Motion,
    spec: &ImuSpec,
    rng: &mut impl Rng,
    progress: &mut dyn FnMut(f64),
) -> (Vec<ImuSample>, Vec<GroundTruth>) {
    let sqrt_rate = spec.rate_hz.sqrt();
    let sg = spec.noise.gyro_noise_density * sqrt_rate;
    let sa = spec.noise.accel_noise_density * sqrt_rate;
    let rg = spec.noise.gyro_random_walk / sqrt_rate;
    let ra = spec.noise.accel_random_walk / sqrt_rate;
    let g = Vector3::from(GRAVITY_WORLD_M_S2);
    let (mut bg, mut ba) = (spec.gyro_bias, spec.accel_bias);
    let mut imu = Vec::with_capacity(spec.count as usize);
    let mut gt = Vec::with_capacity(spec.count as usize);
    let every = (spec.count / 100).max(1);
    let vib = spec.vibration;
    let shaking = vib.accel_rms_m_s2 > 0.0 || vib.gyro_rms_rad_s > 0.0;
    let mut vib_rng = {
        use rand::SeedableRng;
        let mut r = rand_chacha::ChaCha8Rng::seed_from_u64(vib.seed);
        r.set_stream(7);
        r
    };
    let mut last_w = (gaussian3(&mut vib_rng), gaussian3(&mut vib_rng));
    let mut shake = || {
        if !shaking {
            return (Vector3::zeros(), Vector3::zeros());
        }
        let w = (gaussian3(&mut vib_rng), gaussian3(&mut vib_rng));
        let d = (
            (w.0 - last_w.0) * (vib.gyro_rms_rad_s / std::f64::consts::SQRT_2),
            (w.1 - last_w.1) * (vib.accel_rms_m_s2 / std::f64::consts::SQRT_2),
        );
        last_w = w;
        d
    };
    for k in 0..spec.count {
        let rel = stamp_ns(k, spec.rate_hz);
        let t = rel as f64 * 1e-9;
        let m = motion.eval(t);
        let (vg, va) = shake();
        let gyro = m.angular_velocity_body + bg + gaussian3(rng) * sg + vg;
        let accel = m.rotation.inverse() * (m.acceleration - g) + ba + gaussian3(rng) * sa + va;
        let stamp = spec.start_stamp_ns + rel;
        imu.push(ImuSample {
            stamp_ns: stamp,
            gyro_rad_s: gyro.into(),
            accel_m_s2: accel.into(),
        });
        gt.push(GroundTruth {
            stamp_ns: stamp,
            world_from_body: Pose {
                translation: m.position.into(),
                rotation: Quat::from_nalgebra(&m.rotation),
            },
            velocity_world_m_s: m.velocity.into(),
            angular_velocity_body_rad_s: m.angular_velocity_body.into(),
            gyro_bias_rad_s: bg.into(),
            accel_bias_m_s2: ba.into(),
            gravity_world_m_s2: GRAVITY_WORLD_M_S2,
        });
        bg += gaussian3(rng) * rg;
        ba += gaussian3(rng) * ra;
        if k % every == 0 {
            progress(k as f64 / spec.count as f64);
        }
    }
    (imu, gt)
}

/// The `world_from_body` isometry of a motion at `t`.
pub fn pose_at(motion: &Motion, t: f64) -> Isometry3<f64> {
    let m = motion.eval(t);
    Isometry3::from_parts(Translation3::from(m.position), m.rotation)
}
