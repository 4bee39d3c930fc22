//! Stochastic cloning: past body poses kept in the state, so that a new
//! point is triangulated from a baseline that is the filter's own
//! estimate, correlated with everything else, and so that a point whose
//! depth is still unknown can be held relative to a pose in the state.

use crate::filter::Filter;
use crate::state::layout::{CLONE, POS, TH};
use crate::state::PoseClone;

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
            if last.stamp_ns == self.stamp_ns {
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
                t.at_clones.retain(|(id, _)| *id != gone);
            }
        }
        // The new clone's error is the pose's: its rows and columns are
        // copies of (δθ, δp), inserted before the points.
        let at = self.state.point_base();
        let pose = [TH, TH + 1, TH + 2, POS, POS + 1, POS + 2];
        self.state.cov.augment_copy(at, &pose);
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
            // The same instant (another camera's frame) shares it.
            assert_eq!(f.maybe_clone(), Some(id));
            assert_eq!(
                f.state.clones.len(),
                (step as usize).min(f.cfg.clones.window)
            );
            assert_eq!(f.dim(), CORE + 6 + 6 * f.state.clones.len());
        }
        // A clone copies the pose's error: same variance, full correlation.
        let j = f.state.clone_base() + 6 * (f.state.clones.len() - 1);
        for d in 0..6 {
            let src = [TH, TH + 1, TH + 2, POS, POS + 1, POS + 2][d];
            assert_eq!(f.state.cov.get(j + d, j + d), f.state.cov.get(src, src));
            assert_eq!(f.state.cov.get(j + d, src), f.state.cov.get(src, src));
        }
        f.stamp_ns += dt / 2;
        assert_eq!(f.maybe_clone(), None, "not due yet");
    }
}
