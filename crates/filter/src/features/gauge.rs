//! The gauge (§3, footnote 2): three reference points have their `y0`
//! frozen as Schmidt consider states — never updated, their covariance
//! and cross-covariances kept — which pins three directions in space.
//! When a reference point leaves the view, another long-lived point is
//! frozen in its place; freezing changes no number in the state or the
//! covariance, so the hand-over cannot make the filter jump.

use crate::filter::Filter;

impl Filter {
    /// Tops the reference points up to three, from the long-lived points
    /// with the best-known depth.
    pub(crate) fn choose_references(&mut self) {
        let have = self.state.points.iter().filter(|p| p.reference).count();
        if have >= 3 {
            return;
        }
        let base = self.state.point_base();
        // Long-lived, well-localised points make stable references; a
        // point anchored at a clone would pin a direction relative to that
        // clone, not in the world.
        let mut cands: Vec<(usize, f64)> = self
            .state
            .points
            .iter()
            .enumerate()
            .filter(|(_, p)| !p.reference && p.updates >= 5 && p.anchor_clone.is_none())
            .map(|(i, _)| (i, self.state.cov.get(base + 3 * i + 2, base + 3 * i + 2)))
            .collect();
        cands.sort_by(|a, b| a.1.total_cmp(&b.1));
        for (i, _) in cands.into_iter().take(3 - have) {
            self.state.points[i].reference = true;
            self.references_ever += 1;
            if self.references_ever > 3 {
                self.stats.reference_handovers += 1;
            }
        }
    }
}
