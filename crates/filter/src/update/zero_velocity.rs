//! The zero-velocity update: while the images and the IMU agree that the
//! body stands still ([`crate::stillness`]), its velocity and its angular
//! rate are measured as zero at each frame of the first camera (without
//! images, at the frames' pace, on the IMU's word alone).

use crate::filter::Filter;
use crate::state::layout::*;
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
}
