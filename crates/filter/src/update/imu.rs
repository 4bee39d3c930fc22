//! The IMU update: each sample measures the state (the paper's eq. 4), it
//! is not integrated. The gyro reads `ω + b_g`, the accelerometer the
//! specific force `Rᵀ(α − γ) + b_a`; the norm of gravity rides along as a
//! pseudo-measurement `‖γ‖ = g`.

use crate::filter::Filter;
use crate::model::predict_imu;
use crate::state::layout::*;
use isfm_proto::ImuSample;
use nalgebra::{Matrix3, SMatrix, SVector};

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
        let mut h = SMatrix::<f64, 7, CORE>::zeros();
        let mut r = SVector::<f64, 7>::zeros();
        for d in 0..3 {
            r[d] = s.gyro_rad_s[d] - pred.h[d];
            r[3 + d] = s.accel_m_s2[d] - pred.h[3 + d];
        }
        for d in 0..6 {
            self.last_imu_innovation[d] = r[d];
        }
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
        // The norm of gravity rides along as a seventh row: `‖γ‖ = g`.
        // It is linearised afresh at every sample, along the current
        // direction of γ̂; each application with a near-zero variance
        // therefore also pins γ across that direction a little, and as γ̂
        // turns, at every sample, the filter grew sure of a gravity
        // direction it had not measured. A per-sample σ of
        // `gravity.norm_sigma_m_s2` still holds the norm to under a mm/s²
        // within a second.
        let gn = self.state.gravity.norm().max(1e-9);
        h.fixed_view_mut::<1, 3>(6, GRAV)
            .copy_from(&(self.state.gravity.transpose() / gn));
        r[6] = self.cfg.gravity.norm_m_s2 - gn;
        let sg = self.cfg.imu.gyro_noise_density.powi(2)
            * self.cfg.imu.rate_hz
            * self.imu_scale[0].variance_scale();
        let sa = self.cfg.imu.accel_noise_density.powi(2)
            * self.cfg.imu.rate_hz
            * self.imu_scale[1].variance_scale();
        let sn = self.cfg.gravity.norm_sigma_m_s2.powi(2);
        let noise = SVector::<f64, 7>::from([sg, sg, sg, sa, sa, sa, sn]);
        let Some(s) = self.core_update(&h, &r, &noise) else {
            return;
        };
        if self.cfg.adapt.imu_noise {
            self.learn_imu_noise(&r, &s, [sg, sa]);
        }
    }

    /// The IMU noise's scales from this sample's innovation `r` and its
    /// covariance `s` (gyro rows 0–2, accelerometer 3–5; `r_var` each's
    /// noise variance), see [`crate::adaptation`].
    fn learn_imu_noise(&mut self, r: &SVector<f64, 7>, s: &SMatrix<f64, 7, 7>, r_var: [f64; 2]) {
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
        f.state.gravity = Vector3::new(0.3, 0.2, -9.5);
        for i in 1..=20 {
            f.process_imu(&ImuSample {
                stamp_ns: i * 5_000_000,
                gyro_rad_s: [0.0; 3],
                accel_m_s2: [0.0, 0.0, 9.81],
            });
        }
        assert!(
            (f.state.gravity.norm() - 9.81).abs() < 1e-3,
            "{}",
            f.state.gravity.norm()
        );
    }
}
