//! The low-latency state: the filter's last state carried forward by
//! strapdown integration of the IMU samples that came after it.
//!
//! The filter takes its inputs in time order, so an IMU sample stamped
//! after a frame's instant waits until that frame has been tracked and
//! applied: the filtered state stream lags by the tracker's latency plus a
//! camera update. A controller wants the pose of *now*, so the service
//! also publishes, the moment each IMU sample arrives, the last filtered
//! state integrated through the samples it has not used yet (as
//! VINS-Fusion's `imu_propagate` and OpenVINS' IMU-rate odometry do). The
//! gap is a few samples, so the integration error is far below the
//! filter's own σ; the covariance is propagated with the same strapdown
//! model and the IMU noise, so it stays honest about the extra time.
//!
//! Pure math, no threads: the service shares one [`Predictor`] between
//! the filter's task and the IMU subscription behind a mutex.

use crate::so3::{exp, right_jacobian, skew};
use isfm_proto::state::cov_index as ci;
use isfm_proto::{ImuNoise, ImuSample, Pose, StateEstimate, StatusFlags};
use nalgebra::{DMatrix, Matrix3, UnitQuaternion, Vector3};
use std::collections::VecDeque;

/// How many samples a predictor keeps past its base before it stops
/// predicting: 200 ms at 200 Hz, far more than a tracker's latency plus a
/// camera update. A filter further behind is in its warm-up, stalled, or
/// fed flat out by a replay; a dead-reckoned pose that old is not what a
/// controller should steer by, and integrating it afresh after every new
/// base would cost a step per sample behind.
pub const MAX_AHEAD: usize = 40;

/// The longest step between two samples the predictor integrates, ns: a
/// longer one is a gap in the stream, which the filter starts its motion
/// over after (`health.input_gap_restart_s`); carried across it, the
/// prediction would be the divergence the filter avoids. The predictor
/// then waits for the filter's first state after the gap.
pub const MAX_STEP_NS: i64 = 100_000_000;

/// The last filtered state and the IMU samples after it.
#[derive(Clone, Debug)]
pub struct Predictor {
    noise: ImuNoise,
    base: Option<StateEstimate>,
    /// Samples stamped after the base, in order.
    ahead: VecDeque<ImuSample>,
    /// The base carried through every sample of `ahead`.
    latest: Option<StateEstimate>,
    newest_ns: i64,
}

impl Predictor {
    /// A predictor with no filtered state yet.
    pub fn new(noise: ImuNoise) -> Predictor {
        Predictor {
            noise,
            base: None,
            ahead: VecDeque::new(),
            latest: None,
            newest_ns: i64::MIN,
        }
    }

    /// Forgets everything (the filter started over).
    pub fn reset(&mut self) {
        *self = Predictor::new(self.noise);
    }

    /// A new filtered state. Samples at or before its stamp are used up;
    /// the ones after it are integrated again from it at the next sample.
    pub fn set_base(&mut self, est: StateEstimate) {
        let t = est.stamp_ns;
        while self.ahead.front().is_some_and(|s| s.stamp_ns <= t) {
            self.ahead.pop_front();
        }
        self.base = Some(est);
        self.latest = None;
    }

    /// Takes an IMU sample as it arrives and returns the state at its
    /// stamp (the filtered one itself if the filter was there first), or
    /// `None` when there is no filtered state yet, the sample is older than
    /// it or not newer than the last one (a duplicate or the clock going back:
    /// the filter's own path counts those), the filter is more than
    /// [`MAX_AHEAD`] samples behind, the sample is not finite, or it comes
    /// after a gap of more than [`MAX_STEP_NS`] (until the next base).
    pub fn on_imu(&mut self, s: &ImuSample) -> Option<StateEstimate> {
        let finite = s
            .gyro_rad_s
            .iter()
            .chain(&s.accel_m_s2)
            .all(|v| v.is_finite());
        if !finite || s.stamp_ns <= self.newest_ns {
            return None;
        }
        self.newest_ns = s.stamp_ns;
        let base = self.base.as_ref()?;
        if s.stamp_ns == base.stamp_ns {
            // The filter had its copy of the sample first.
            return Some(base.clone());
        }
        if s.stamp_ns < base.stamp_ns {
            return None;
        }
        let prev_ns = self.ahead.back().map_or(base.stamp_ns, |p| p.stamp_ns);
        if s.stamp_ns - prev_ns > MAX_STEP_NS {
            self.base = None;
            self.ahead.clear();
            self.latest = None;
            return None;
        }
        self.ahead.push_back(*s);
        if self.ahead.len() > MAX_AHEAD {
            self.ahead.pop_front();
            self.latest = None;
            return None;
        }
        let next = match self.latest.take() {
            Some(prev) => step(&prev, s, &self.noise),
            None => {
                let mut st = base.clone();
                for x in &self.ahead {
                    st = step(&st, x, &self.noise)?;
                }
                Some(st)
            }
        }?;
        self.latest = Some(next.clone());
        Some(next)
    }

    /// How many samples the last prediction is ahead of the filter.
    pub fn samples_ahead(&self) -> usize {
        self.ahead.len()
    }
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::from(a)
}

/// One strapdown step from `prev` to the stamp of `s`, with the biases of
/// `prev` and the mean of the two readings (the state's own angular
/// velocity and acceleration stand for the reading at `prev`). `None` if
/// time does not go forward or the state is unusable.
fn step(prev: &StateEstimate, s: &ImuSample, noise: &ImuNoise) -> Option<StateEstimate> {
    let dt = (s.stamp_ns - prev.stamp_ns) as f64 * 1e-9;
    if dt <= 0.0 {
        return None;
    }
    let pose = prev.world_from_body.to_nalgebra()?;
    let r0 = pose.rotation;
    let p0 = pose.translation.vector;
    let v0 = v3(prev.velocity_world_m_s);
    let g = v3(prev.gravity_world_m_s2);
    let bg = v3(prev.gyro_bias_rad_s);
    let ba = v3(prev.accel_bias_m_s2);
    let w0 = v3(prev.angular_velocity_body_rad_s);
    let a0 = v3(prev.acceleration_world_m_s2);

    let w1 = v3(s.gyro_rad_s) - bg;
    let phi = 0.5 * (w0 + w1) * dt;
    let r1: UnitQuaternion<f64> = r0 * exp(&phi);
    let f1 = v3(s.accel_m_s2) - ba;
    let a1 = r1 * f1 + g;
    let a_mid = 0.5 * (a0 + a1);
    let v1 = v0 + a_mid * dt;
    let p1 = p0 + v0 * dt + 0.5 * a_mid * dt * dt;

    let mut next = prev.clone();
    next.stamp_ns = s.stamp_ns;
    next.world_from_body = Pose::from_nalgebra(&nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::from(p1),
        r1,
    ));
    next.velocity_world_m_s = v1.into();
    next.angular_velocity_body_rad_s = w1.into();
    next.acceleration_world_m_s2 = a1.into();
    next.flags.set(StatusFlags::PREDICTED, true);
    next.covariance.data = propagate(prev, &r1, &f1, &phi, dt, noise)?;
    Some(next)
}

/// `F P Fᵀ + Q` for the strapdown step, in the published error
/// convention (`R = R̂·Exp(δθ)` in the body frame, the rest additive).
fn propagate(
    prev: &StateEstimate,
    r1: &UnitQuaternion<f64>,
    f1: &Vector3<f64>,
    phi: &Vector3<f64>,
    dt: f64,
    noise: &ImuNoise,
) -> Option<Vec<f64>> {
    let n = prev.covariance.dim as usize;
    if n < ci::CAMERAS || prev.covariance.data.len() != n * n {
        return None;
    }
    let p = DMatrix::from_row_slice(n, n, &prev.covariance.data);
    let mut f = DMatrix::<f64>::identity(n, n);
    let r = *r1.to_rotation_matrix().matrix();
    let r_f = r * skew(f1);
    let mut set = |row: usize, col: usize, m: &Matrix3<f64>| {
        f.fixed_view_mut::<3, 3>(row, col).copy_from(m);
    };
    // δθ₁ = Exp(φ)ᵀ δθ₀ − J_r(φ) dt δb_g
    let exp_t: Matrix3<f64> = exp(phi).to_rotation_matrix().matrix().transpose();
    set(ci::ROTATION, ci::ROTATION, &exp_t);
    set(ci::ROTATION, ci::GYRO_BIAS, &(-right_jacobian(phi) * dt));
    // δv₁ = δv₀ − R[f]ₓ dt δθ − R dt δb_a + dt δγ
    set(ci::VELOCITY, ci::ROTATION, &(-r_f * dt));
    set(ci::VELOCITY, ci::ACCEL_BIAS, &(-r * dt));
    set(ci::VELOCITY, ci::GRAVITY, &(Matrix3::identity() * dt));
    // δp₁ = δp₀ + dt δv₀ + ½dt² (the same acceleration terms)
    let h = 0.5 * dt * dt;
    set(ci::POSITION, ci::VELOCITY, &(Matrix3::identity() * dt));
    set(ci::POSITION, ci::ROTATION, &(-r_f * h));
    set(ci::POSITION, ci::ACCEL_BIAS, &(-r * h));
    set(ci::POSITION, ci::GRAVITY, &(Matrix3::identity() * h));
    // The published ω is now the reading less the bias.
    set(
        ci::ANGULAR_VELOCITY,
        ci::ANGULAR_VELOCITY,
        &Matrix3::zeros(),
    );
    set(ci::ANGULAR_VELOCITY, ci::GYRO_BIAS, &(-Matrix3::identity()));
    let mut next = &f * p * f.transpose();
    let mut add = |at: usize, var: f64| {
        for d in 0..3 {
            next[(at + d, at + d)] += var;
        }
    };
    let (g2, a2) = (
        noise.gyro_noise_density.powi(2),
        noise.accel_noise_density.powi(2),
    );
    add(ci::ROTATION, g2 * dt);
    add(ci::VELOCITY, a2 * dt);
    add(ci::POSITION, a2 * dt * dt * dt / 3.0);
    // One reading's white noise: density² × rate.
    add(ci::ANGULAR_VELOCITY, g2 / dt);
    add(ci::GYRO_BIAS, noise.gyro_random_walk.powi(2) * dt);
    add(ci::ACCEL_BIAS, noise.accel_random_walk.powi(2) * dt);
    let sym = 0.5 * (&next + next.transpose());
    // Row-major, as on the wire.
    Some(sym.transpose().as_slice().to_vec())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::Filter;

    fn noise() -> ImuNoise {
        ImuNoise {
            gyro_noise_density: 1.7e-4,
            accel_noise_density: 2.0e-3,
            gyro_random_walk: 1.9e-5,
            accel_random_walk: 3.0e-3,
            rate_hz: 200.0,
        }
    }

    fn pos(e: &StateEstimate) -> Vector3<f64> {
        v3(e.world_from_body.translation)
    }

    fn cov(e: &StateEstimate, i: usize) -> f64 {
        e.covariance.get(i, i).unwrap_or(f64::NAN)
    }

    /// A vehicle turning at a constant rate while accelerating along its
    /// own x axis, measured by a perfect IMU: the prediction follows the
    /// closed form far closer than any σ the filter would report.
    #[test]
    fn follows_a_turning_accelerating_body() {
        let g = Vector3::new(0.0, 0.0, -9.81);
        let w = Vector3::new(0.0, 0.0, 0.8);
        let fwd = 0.5; // m/s², along body x
        let truth = |t: f64| {
            let r = exp(&(w * t));
            let a_world = r * Vector3::new(fwd, 0.0, 0.0);
            (r, a_world)
        };
        let dim = ci::CAMERAS;
        let mut base = StateEstimate {
            stamp_ns: 0,
            world_from_body: Pose::IDENTITY,
            velocity_world_m_s: [0.0; 3],
            angular_velocity_body_rad_s: w.into(),
            acceleration_world_m_s2: [fwd, 0.0, 0.0],
            gravity_world_m_s2: g.into(),
            gyro_bias_rad_s: [0.0; 3],
            accel_bias_m_s2: [0.0; 3],
            cameras: vec![],
            time_offset_s: 0.0,
            time_offset_sigma_s: 0.0,
            covariance: isfm_proto::Covariance {
                dim: dim as u32,
                data: DMatrix::<f64>::identity(dim, dim)
                    .scale(1e-6)
                    .as_slice()
                    .to_vec(),
            },
            num_points: 0,
            flags: StatusFlags::empty(),
        };
        base.flags.set(StatusFlags::GAUGE_FREE, true);
        let mut pr = Predictor::new(noise());
        pr.set_base(base);
        let mut last = None;
        for k in 1..=40 {
            let t = k as f64 * 0.005;
            let (r, a_world) = truth(t);
            let s = ImuSample {
                stamp_ns: k * 5_000_000,
                gyro_rad_s: w.into(),
                accel_m_s2: (r.inverse() * (a_world - g)).into(),
            };
            last = pr.on_imu(&s);
            assert!(last.is_some(), "sample {k}");
        }
        let e = last.expect("a prediction");
        // Closed form of x'' = fwd·(cos wt, sin wt) from rest.
        let (t, wz): (f64, f64) = (0.2, 0.8);
        let vx = fwd * (wz * t).sin() / wz;
        let vy = fwd * (1.0 - (wz * t).cos()) / wz;
        let px = fwd * (1.0 - (wz * t).cos()) / (wz * wz);
        let py = fwd * (t - (wz * t).sin() / wz) / wz;
        let v = v3(e.velocity_world_m_s);
        assert!((v - Vector3::new(vx, vy, 0.0)).norm() < 1e-6, "v {v}");
        // Second order: the jerk (0.4 m/s³) costs ≈ 0.2 µm over 0.2 s.
        let dp = (pos(&e) - Vector3::new(px, py, 0.0)).norm();
        assert!(dp < 1e-6, "position off by {dp} m");
        let yaw = e
            .world_from_body
            .to_nalgebra()
            .expect("pose")
            .rotation
            .euler_angles()
            .2;
        assert!((yaw - wz * t).abs() < 1e-9);
        assert!(e
            .flags
            .contains(StatusFlags::PREDICTED | StatusFlags::GAUGE_FREE));
        // The covariance grew, stayed symmetric, and position now
        // depends on the rotation error.
        assert!(cov(&e, ci::POSITION) > 1e-6 && cov(&e, ci::ROTATION) > 1e-6);
        let n = dim;
        for i in 0..n {
            for j in 0..n {
                let (a, b) = (e.covariance.data[i * n + j], e.covariance.data[j * n + i]);
                assert!((a - b).abs() <= 1e-15 * a.abs().max(1.0));
            }
        }
        assert!(
            e.covariance
                .get(ci::POSITION + 1, ci::ROTATION + 2)
                .unwrap_or(0.0)
                .abs()
                > 0.0
        );
    }

    #[test]
    fn nothing_before_a_base_nor_for_old_or_broken_samples() {
        let mut pr = Predictor::new(noise());
        let s = |ms: i64| ImuSample {
            stamp_ns: ms * 1_000_000,
            gyro_rad_s: [0.0; 3],
            accel_m_s2: [0.0, 0.0, 9.81],
        };
        assert!(pr.on_imu(&s(5)).is_none());
        let mut filter = Filter::new(crate::tests::fixtures::started_at_once(), vec![]);
        for ms in [0, 5, 10] {
            assert!(filter.process_imu(&s(ms)));
        }
        let base = filter.estimate();
        let t0 = base.stamp_ns / 1_000_000;
        pr.set_base(base);
        let same = pr.on_imu(&s(t0)).expect("the base itself");
        assert!(!same.flags.contains(StatusFlags::PREDICTED));
        assert!(pr.on_imu(&s(t0 - 5)).is_none(), "before the base");
        assert!(pr.on_imu(&s(t0 + 5)).is_some());
        assert!(pr.on_imu(&s(t0 + 5)).is_none(), "a duplicate");
        assert!(pr.on_imu(&s(t0 + 4)).is_none(), "back in time");
        let mut bad = s(t0 + 10);
        bad.accel_m_s2[1] = f64::NAN;
        assert!(pr.on_imu(&bad).is_none());
        assert!(pr.on_imu(&s(t0 + 15)).is_some());
        // Across a gap: nothing until the filter's next state.
        assert!(pr.on_imu(&s(t0 + 1_015)).is_none(), "across a gap");
        assert!(pr.on_imu(&s(t0 + 1_020)).is_none());
        pr.reset();
        assert!(pr.on_imu(&s(t0 + 1_025)).is_none());
    }
}
