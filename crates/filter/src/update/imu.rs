//! The IMU update: each sample measures the state (the paper's eq. 4), it
//! is not integrated. The gyro reads `ω + b_g`, the accelerometer the
//! specific force `Rᵀ(α − γ) + b_a`. The norm of gravity is a
//! pseudo-measurement `‖γ‖ = g`, applied when the filter's own σ of it has
//! grown (at the start, after a restart) or when the estimate has left it,
//! not at every sample: see `Filter::hold_gravity_norm`.

use crate::filter::Filter;
use crate::model::{predict_imu, ImuPrediction};
use crate::state::layout::*;
use isfm_proto::ImuSample;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// The norm is measured again once the filter's σ of it has grown past
/// this many times the pseudo-measurement's.
const NORM_SIGMA_GROWTH: f64 = 2.0;
/// ... or once the estimate is this many σ off it.
const NORM_RESIDUAL_SIGMAS: f64 = 3.0;

/// The IMU reading's Jacobian on the core: the gyro rows on ω and its
/// bias, the accelerometer rows on δθ, α, γ and its bias. One function
/// for the update and for the rank test ([`crate::observability`]), so
/// that the test is of the rows the filter uses.
pub(crate) fn imu_jacobian(pred: &ImuPrediction) -> SMatrix<f64, 6, CORE> {
    let mut h = SMatrix::<f64, 6, CORE>::zeros();
    h.fixed_view_mut::<3, 3>(0, OMEGA)
        .copy_from(&Matrix3::identity());
    h.fixed_view_mut::<3, 3>(0, BG)
        .copy_from(&Matrix3::identity());
    h.fixed_view_mut::<3, 3>(3, TH)
        .copy_from(&pred.accel_by_theta);
    h.fixed_view_mut::<3, 3>(3, ACC)
        .copy_from(&pred.r_transpose);
    h.fixed_view_mut::<3, 3>(3, GRAV)
        .copy_from(&(-pred.r_transpose));
    h.fixed_view_mut::<3, 3>(3, BA)
        .copy_from(&Matrix3::identity());
    h
}

/// The Jacobian of `‖γ‖` on the core, at gravity `g` (shared likewise).
pub(crate) fn gravity_norm_jacobian(g: &Vector3<f64>) -> SMatrix<f64, 1, CORE> {
    let mut h = SMatrix::<f64, 1, CORE>::zeros();
    h.fixed_view_mut::<1, 3>(0, GRAV)
        .copy_from(&(g / g.norm().max(1e-9)).transpose());
    h
}

impl Filter {
    /// Updates the state with one IMU sample (the state already
    /// predicted to its stamp).
    pub(crate) fn imu_update(&mut self, s: &ImuSample) {
        let pred = predict_imu(
            &self.state.r,
            &self.state.omega,
            &self.state.acc,
            &self.state.gravity,
            &self.state.bg,
            &self.state.ba,
        );
        let h = imu_jacobian(&pred);
        let mut r = SVector::<f64, 6>::zeros();
        for d in 0..3 {
            r[d] = s.gyro_rad_s[d] - pred.h[d];
            r[3 + d] = s.accel_m_s2[d] - pred.h[3 + d];
        }
        self.last_imu_innovation.copy_from_slice(r.as_slice());
        let sg = self.cfg.imu.gyro_noise_density.powi(2)
            * self.cfg.imu.rate_hz
            * self.imu_scale[0].variance_scale();
        let sa = self.cfg.imu.accel_noise_density.powi(2)
            * self.cfg.imu.rate_hz
            * self.imu_scale[1].variance_scale();
        let noise = SVector::<f64, 6>::from([sg, sg, sg, sa, sa, sa]);
        let Some(s) = self.core_update(&h, &r, &noise) else {
            return;
        };
        if self.cfg.adapt.imu_noise {
            self.learn_imu_noise(&r, &s, [sg, sa]);
        }
        self.hold_gravity_norm();
    }

    /// The pseudo-measurement `‖γ‖ = g` with 1σ `gravity.norm_sigma_m_s2`,
    /// when the filter's σ of the norm exceeds twice that or the estimate
    /// is more than three σ off it.
    ///
    /// Not at every sample. It is linearised along the current direction
    /// of γ̂, and as γ̂ turns (every accelerometer reading turns it a
    /// little) each application pins γ across its direction too: applied
    /// at every sample, the filter grew sure of a gravity direction, hence
    /// of its attitude, that nothing had measured, and the more so the
    /// higher the IMU rate. The norm of a constant is known once; what the
    /// readings do to it after that is second order in the turn.
    pub(crate) fn hold_gravity_norm(&mut self) {
        let g = self.state.gravity;
        let gn = g.norm().max(1e-9);
        let dir = g / gn;
        let p = self
            .state
            .cov
            .core()
            .fixed_view::<3, 3>(GRAV, GRAV)
            .into_owned();
        let var = (dir.transpose() * p * dir)[(0, 0)];
        let sn = self.cfg.gravity.norm_sigma_m_s2.powi(2);
        let r = self.cfg.gravity.norm_m_s2 - gn;
        let sure = var <= NORM_SIGMA_GROWTH.powi(2) * sn;
        let on = r * r <= NORM_RESIDUAL_SIGMAS.powi(2) * (var + sn);
        if sure && on {
            return;
        }
        if self
            .core_update(
                &gravity_norm_jacobian(&g),
                &SVector::<f64, 1>::new(r),
                &SVector::<f64, 1>::new(sn),
            )
            .is_some()
        {
            self.stats.gravity_norm_updates += 1;
        }
    }

    /// The IMU noise's scales from this sample's innovation `r` and its
    /// covariance `s` (gyro rows 0–2, accelerometer 3–5; `r_var` each's
    /// noise variance), see [`crate::adaptation`].
    fn learn_imu_noise(&mut self, r: &SVector<f64, 6>, s: &SMatrix<f64, 6, 6>, r_var: [f64; 2]) {
        let a = &self.cfg.adapt;
        let batch = (a.imu_window_s * self.cfg.imu.rate_hz / 10.0).max(1.0) as usize;
        let gain = 0.1;
        for (part, at) in [(0, 0), (1, 3)] {
            let block: Matrix3<f64> = s.fixed_view::<3, 3>(at, at).into_owned();
            let Some(inv) = block.try_inverse() else {
                continue;
            };
            let rp = r.fixed_rows::<3>(at).into_owned();
            let nu = (rp.transpose() * inv * rp)[(0, 0)];
            let share = 3.0 * r_var[part] / block.trace().max(1e-300);
            self.imu_scale[part].push(nu, share, batch, gain, a.imu_scale_max);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::*;

    #[test]
    fn gravity_norm_is_held() {
        let mut f = Filter::new(crate::tests::fixtures::started_at_once(), vec![]);
        let rest = ImuSample {
            stamp_ns: 0,
            gyro_rad_s: [0.0; 3],
            accel_m_s2: [0.0, 0.0, 9.81],
        };
        f.process_imu(&rest);
        // Taken off the sphere after the start (as a wrong update could):
        // the estimate is brought back to within the residual's bound.
        f.state.gravity = Vector3::new(0.3, 0.2, -9.5);
        for i in 1..=20 {
            f.process_imu(&ImuSample {
                stamp_ns: i * 5_000_000,
                gyro_rad_s: [0.0; 3],
                accel_m_s2: [0.0, 0.0, 9.81],
            });
        }
        let sigma = f.cfg.gravity.norm_sigma_m_s2;
        let off = (f.state.gravity.norm() - 9.81).abs();
        assert!(off < 4.0 * sigma, "{off}");
    }

    /// `n` samples at `rate` Hz of a body turning at a constant rate in
    /// place, with the configured white noise (seeded).
    fn turning(rate: f64, n: i64) -> Filter {
        use rand::{rngs::StdRng, Rng, SeedableRng};
        use rand_distr::StandardNormal;
        let mut rng = StdRng::seed_from_u64(3);
        let mut c = crate::tests::fixtures::started_at_once();
        let sg = c.imu.gyro_noise_density * rate.sqrt();
        let sa = c.imu.accel_noise_density * rate.sqrt();
        c.imu.rate_hz = rate;
        let mut f = Filter::new(c, vec![]);
        let w = Vector3::new(0.4, -0.3, 0.6);
        let step = (1e9 / rate) as i64;
        for k in 0..n {
            let t = (k * step) as f64 * 1e-9;
            let up = exp(&(w * t)).inverse() * Vector3::new(0.0, 0.0, 9.81);
            let mut noise =
                |s: f64| Vector3::from_fn(|_, _| s * rng.sample::<f64, _>(StandardNormal));
            f.process_imu(&ImuSample {
                stamp_ns: k * step,
                gyro_rad_s: (w + noise(sg)).into(),
                accel_m_s2: (up + noise(sa)).into(),
            });
        }
        f
    }

    #[test]
    fn the_norm_of_gravity_is_not_measured_at_every_sample() {
        // Measured at every sample, the norm pinned γ across its turning
        // direction too, the more so the higher the rate (see
        // docs/experiments.md). Now it is measured at the start and when
        // it is needed, at any rate.
        for rate in [200.0, 800.0] {
            let held = turning(rate, (4.0 * rate) as i64);
            let n = held.stats.gravity_norm_updates;
            assert!((1..=5).contains(&n), "{rate} Hz: {n} norm updates");
            let off = (held.state.gravity.norm() - 9.81).abs();
            assert!(off < 0.04, "{rate} Hz: norm {off} off");
        }
    }
}
