//! Stochastic cloning: past body poses kept in the state, so that a new
//! point is triangulated from a baseline that is the filter's own
//! estimate, correlated with everything else, and so that a point whose
//! depth is still unknown can be held relative to a pose in the state.

use crate::filter::Filter;
use crate::state::layout::{CLONE, POS, TH};
use crate::state::PoseClone;
use nalgebra::DMatrix;

/// Frames of several cameras this close in the filter's time are of one
/// instant, and share its clone, ns.
const SAME_INSTANT_NS: i64 = 1_000_000;

impl Filter {
    /// Every `clones.interval_s`, a copy of the body pose joins the state
    /// (the oldest beyond `clones.window` leaves). Returns the id of the
    /// clone taken at this instant, if any (a second camera's frame of the
    /// same instant shares it). Needs a flushed filter.
    pub(crate) fn maybe_clone(&mut self) -> Option<u64> {
        debug_assert!(self.state.cov.is_flushed());
        if self.cfg.clones.window == 0 {
            return None;
        }
        if let Some(last) = self.state.clones.last() {
            // The first camera's update of this instant moved the time
            // offset by microseconds, and with it the time the next
            // camera's frame is put at: still the same instant.
            if (self.stamp_ns - last.stamp_ns).abs() < SAME_INSTANT_NS {
                return Some(last.id);
            }
            let age = (self.stamp_ns - last.stamp_ns) as f64 * 1e-9;
            if age < self.cfg.clones.interval_s {
                return None;
            }
        }
        if self.state.clones.len() >= self.cfg.clones.window {
            let gone = self.state.clones[0].id;
            self.reanchor(0);
            let cb = self.state.clone_base();
            self.state.cov.marginalise(cb..cb + CLONE);
            self.state.clones.remove(0);
            for t in self.tracks.values_mut() {
                t.at_clones.retain(|o| o.0 != gone);
            }
        }
        // The new clone's error is the pose's at the image's time: the
        // pose's now, moved by the body's motion over the time offset's
        // error (`ω·δt`, `v·δt`); its rows and columns go before the
        // points.
        let at = self.state.point_base();
        let td = self.state.time_offset_index();
        let cols = [TH, TH + 1, TH + 2, POS, POS + 1, POS + 2, td];
        let mut a = DMatrix::zeros(CLONE, cols.len());
        a.view_mut((0, 0), (CLONE, CLONE)).fill_with_identity();
        for d in 0..3 {
            a[(d, CLONE)] = self.state.omega[d];
            a[(3 + d, CLONE)] = self.state.v[d];
        }
        self.state.cov.augment_linear(at, &cols, &a);
        let id = self.state.next_clone_id;
        self.state.next_clone_id += 1;
        self.state.clones.push(PoseClone {
            id,
            stamp_ns: self.stamp_ns,
            r: self.state.r,
            p: self.state.p,
        });
        Some(id)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::*;

    #[test]
    fn clones_come_and_go_with_their_window() {
        let mut f = moving_filter();
        let dt = (f.cfg.clones.interval_s * 1e9) as i64;
        for step in 1..=20 {
            f.stamp_ns = step * dt;
            f.state.flush();
            let id = f.maybe_clone().expect("due");
            assert_eq!(id, step as u64 - 1);
            // The same instant (another camera's frame) shares it, also
            // put microseconds later by a time offset that moved.
            assert_eq!(f.maybe_clone(), Some(id));
            f.stamp_ns += 3_000;
            assert_eq!(f.maybe_clone(), Some(id));
            f.stamp_ns -= 3_000;
            assert_eq!(
                f.state.clones.len(),
                (step as usize).min(f.cfg.clones.window)
            );
            assert_eq!(f.dim(), CORE + 6 + 1 + 6 * f.state.clones.len());
        }
        // A clone is the pose at the image's time: the pose's error moved
        // by the time offset's, `δc = δpose + (ω, v)·δt`.
        let j = f.state.clone_base() + 6 * (f.state.clones.len() - 1);
        let td = f.state.time_offset_index();
        let rate = [f.state.omega, f.state.v];
        for d in 0..6 {
            let src = [TH, TH + 1, TH + 2, POS, POS + 1, POS + 2][d];
            let w = rate[d / 3][d % 3];
            for x in [src, td, VEL, BG] {
                let want = f.state.cov.get(src, x) + w * f.state.cov.get(td, x);
                let got = f.state.cov.get(j + d, x);
                assert!(
                    (got - want).abs() <= 1e-12 * want.abs().max(1e-12),
                    "{got} {want}"
                );
            }
        }
        assert!(f.state.cov.is_symmetric());
        f.stamp_ns += dt / 2;
        assert_eq!(f.maybe_clone(), None, "not due yet");
    }
}
