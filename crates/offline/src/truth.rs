//! The ground truth as a function of time, in the filter's world.

use isfm_proto::GroundTruth;
use nalgebra::Isometry3;

/// Ground truth as a function of time (linear in position, slerp in
/// rotation between samples); `None` outside its span.
pub(crate) struct Truth<'a> {
    pub(crate) rows: &'a [GroundTruth],
}

impl Truth<'_> {
    /// The true pose at `stamp_ns`.
    pub(crate) fn pose(&self, stamp_ns: i64) -> Option<Isometry3<f64>> {
        let i = self.rows.partition_point(|g| g.stamp_ns < stamp_ns);
        let at = |j: usize| self.rows[j].world_from_body.to_nalgebra();
        if i < self.rows.len() && self.rows[i].stamp_ns == stamp_ns {
            return at(i);
        }
        if i == 0 || i >= self.rows.len() {
            return None;
        }
        let (a, b) = (at(i - 1)?, at(i)?);
        let (ta, tb) = (self.rows[i - 1].stamp_ns, self.rows[i].stamp_ns);
        if tb - ta > 100_000_000 {
            // A gap in the ground truth: no interpolation across it.
            return None;
        }
        let s = (stamp_ns - ta) as f64 / (tb - ta) as f64;
        Some(a.lerp_slerp(&b, s))
    }
}
