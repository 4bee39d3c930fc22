//! What the filter remembers of a track, and of a frame's tracks.

use nalgebra::{Vector2, Vector3};
use std::collections::{HashMap, HashSet};

/// What the filter remembers of a track.
#[derive(Clone, Debug, Default)]
pub(crate) struct Track {
    pub(crate) frames: u32,
    pub(crate) last_pixel: [f64; 2],
    /// Normalised coordinates at the camera's previous frame.
    pub(crate) last_z: Option<Vector2<f64>>,
    /// The move from the frame before that to the previous one, the
    /// camera's rotation taken out (see `Filter::find_jumps`).
    pub(crate) last_flow: Option<Vector2<f64>>,
    /// What the track saw at each pose clone still in the state (clone id,
    /// the index of the camera that saw it, normalised coordinates),
    /// oldest first, and no update has used: with the current ray, a
    /// triangulation of the depth of a new point, or the window update's
    /// constraint ([`crate::update::window`]). Empty while the track is a
    /// point in the state (the camera update uses what it sees). With
    /// `window.stereo` another camera's views of the point join the first
    /// camera's track.
    pub(crate) at_clones: crate::update::window::WindowTrack,
    /// Where the camera was (estimated) when the track began, and the ray
    /// it saw, in the world: not information (the pose is taken as exact)
    /// but a check that a static point explains the whole track, from its
    /// first frame, before a clone may have seen it.
    pub(crate) first_ray: Option<(Vector3<f64>, Vector3<f64>)>,
}

/// A frame's tracks after the bookkeeping: what each one sees, and which
/// jumped.
pub(crate) struct FrameTracks {
    /// Every track of the frame: track id → normalised coordinates.
    pub(crate) seen: HashMap<u64, [f64; 2]>,
    /// The tracks that jumped (see [`Filter::find_jumps`]), started over.
    pub(crate) jumped: HashSet<u64>,
    /// What the clones saw of the tracks that ended at this frame and were
    /// not points in the state: for the window update.
    pub(crate) ended: Vec<crate::update::window::WindowTrack>,
}

impl FrameTracks {
    /// The observations an update may use: those of the tracks that did
    /// not jump.
    pub(crate) fn usable(&self) -> std::borrow::Cow<'_, HashMap<u64, [f64; 2]>> {
        if self.jumped.is_empty() {
            return std::borrow::Cow::Borrowed(&self.seen);
        }
        std::borrow::Cow::Owned(
            self.seen
                .iter()
                .filter(|(id, _)| !self.jumped.contains(id))
                .map(|(id, z)| (*id, *z))
                .collect(),
        )
    }
}
