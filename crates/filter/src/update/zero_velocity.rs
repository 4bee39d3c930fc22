//! The zero-velocity update: while the images and the IMU agree that the
//! body stands still ([`crate::stillness`]), its velocity and its angular
//! rate are measured as zero at each frame of the first camera (without
//! images, at the frames' pace, on the IMU's word alone).

use crate::filter::Filter;
use crate::state::layout::*;
use crate::stillness::CHI2_3_999;
use nalgebra::{Matrix3, SMatrix, SVector};

impl Filter {
    /// `v = 0`, while the body stands still (see [`crate::stillness`]): a
    /// core measurement, so it costs what an IMU update does.
    pub(crate) fn zero_velocity_update(&mut self) {
        let mut h = SMatrix::<f64, 6, CORE>::zeros();
        h.fixed_view_mut::<3, 3>(0, VEL)
            .copy_from(&Matrix3::identity());
        h.fixed_view_mut::<3, 3>(3, OMEGA)
            .copy_from(&Matrix3::identity());
        let mut r = SVector::<f64, 6>::zeros();
        r.fixed_rows_mut::<3>(0).copy_from(&(-self.state.v));
        r.fixed_rows_mut::<3>(3).copy_from(&(-self.state.omega));
        let (sv, sw) = (
            self.cfg.stillness.zero_velocity_sigma_m_s.powi(2),
            self.cfg.stillness.zero_rate_sigma_rad_s.powi(2),
        );
        let noise = SVector::<f64, 6>::from([sv, sv, sv, sw, sw, sw]);
        if self.core_update(&h, &r, &noise).is_some() {
            self.stats.zero_velocity_updates += 1;
        }
    }

    /// Whether rest fits the state's velocity: `v = 0` within χ²₃'s
    /// 99.9 % point of its covariance and the update's noise. The IMU's
    /// test alone passes any motion whose readings are constant (a
    /// constant velocity, a turn at a constant rate and speed); a state
    /// that knows it is moving, because vision told it until a moment
    /// ago, says which it is. Not the rate's rows: a real IMU at rest with
    /// its rotors on scatters the rate far beyond the update's σ.
    pub(crate) fn rest_fits(&self) -> bool {
        let p = self
            .state
            .cov
            .core()
            .fixed_view::<3, 3>(VEL, VEL)
            .into_owned()
            + Matrix3::identity() * self.cfg.stillness.zero_velocity_sigma_m_s.powi(2);
        let v = self.state.v;
        p.cholesky()
            .is_some_and(|c| v.dot(&c.solve(&v)) <= CHI2_3_999)
    }
}
