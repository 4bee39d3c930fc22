//! The zero-velocity update: while the images and the IMU agree that the
//! body stands still ([`crate::stillness`]), its velocity is measured as
//! zero at each frame of the first camera.

use crate::filter::Filter;
use crate::state::layout::*;
use nalgebra::{Matrix3, SMatrix, SVector};

impl Filter {
    /// `v = 0`, while the body stands still (see [`crate::stillness`]): a
    /// core measurement, so it costs what an IMU update does.
    pub(crate) fn zero_velocity_update(&mut self) {
        let mut h = SMatrix::<f64, 3, CORE>::zeros();
        h.fixed_view_mut::<3, 3>(0, VEL)
            .copy_from(&Matrix3::identity());
        let r = -self.state.v;
        let noise = SVector::<f64, 3>::repeat(self.cfg.stillness.zero_velocity_sigma_m_s.powi(2));
        if self.core_update(&h, &r, &noise) {
            self.stats.zero_velocity_updates += 1;
        }
    }
}
