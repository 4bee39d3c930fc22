//! Feature management: what becomes a point in the state and what leaves
//! it.
//!
//! - [`track`], [`tracking`]: every track's history (age, last position,
//!   what the pose clones saw), and the check that it did not jump to a
//!   neighbouring point;
//! - [`triangulation`]: the depth a track's rays give, and whether it is
//!   precise enough to enter with;
//! - [`points`]: which tracks enter the state, how (triangulated, or at
//!   the depth prior anchored at a clone), and their removal;
//! - [`anchors`]: a point's change of anchor when its clone leaves;
//! - [`gauge`]: the three reference points that fix the gauge (§3).

pub mod anchors;
pub mod gauge;
pub mod points;
pub mod track;
pub mod tracking;
pub mod triangulation;

use crate::filter::Filter;
use std::collections::HashMap;

impl Filter {
    /// Drops points whose tracks ended or that keep failing, hands the
    /// reference role over when needed, and adds new points.
    pub(crate) fn manage_points(&mut self, k: usize, seen: &HashMap<u64, [f64; 2]>) {
        let cam = self.state.mounts[k].camera;
        let max_rej = self.cfg.camera.max_consecutive_rejections;
        let drop: Vec<usize> = self
            .state
            .points
            .iter()
            .enumerate()
            .filter(|(_, p)| {
                p.camera == cam && (!seen.contains_key(&p.track_id) || p.rejections >= max_rej)
            })
            .map(|(i, _)| i)
            .collect();
        if !drop.is_empty() {
            self.remove_points(&drop);
        }
        self.release_depths(k, seen);
        self.choose_references();
        self.add_points(k, seen);
    }
}
