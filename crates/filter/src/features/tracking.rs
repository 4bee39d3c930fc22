//! Track bookkeeping: each track's age, last position, the ray it was
//! first seen along and what each pose clone saw of it; and the check
//! that a track did not let go of its point and catch a neighbour.

use crate::features::track::{FrameTracks, Track};
use crate::filter::Filter;
use crate::state::layout::POSE_MOUNT;
use isfm_proto::FeatureFrame;
use nalgebra::{Vector2, Vector3};
use std::collections::{HashMap, HashSet};

/// A track jumped when, the camera's rotation taken out, its move between
/// two frames differs from its move between the two before by more than
/// this many pixel σ (the second difference of three noisy positions has
/// σ √6 per axis)…
pub(crate) const JUMP_SIGMAS: f64 = 12.0;
/// …plus this fraction of its move before: the parallax of a close point
/// in fast motion changes by many σ from one frame to the next (without
/// it, hand-held motion restarted hundreds of clean tracks a minute),
/// while a jump is still tens of pixels.
pub(crate) const JUMP_FLOW_FRACTION: f64 = 0.5;
/// …and never less than this many pixels: what a static point's flow
/// changes by between frames in fast motion does not shrink with the
/// pixel noise, and with the noise learnt down to a third of a pixel the
/// σ-bound alone restarted clean tracks of close points.
pub(crate) const JUMP_MIN_PX: f64 = 8.0;

impl Filter {
    /// Each track of camera `k`'s frame one frame older: its age and last
    /// position, the ray it was first seen along, what the clone taken at
    /// this instant (if any) saw of it; a track that jumped starts over,
    /// and the tracks that ended are forgotten.
    pub(crate) fn update_tracks(
        &mut self,
        k: usize,
        frame: &FeatureFrame,
        clone_id: Option<u64>,
    ) -> FrameTracks {
        let cam = frame.camera;
        let mut seen: HashMap<u64, [f64; 2]> = HashMap::with_capacity(frame.features.len());
        let world_from_camera = self.state.world_from_camera(k, &[0.0; POSE_MOUNT]);
        let flows = self.find_jumps(k, frame);
        if let Some(prev) = self.state.mounts[k].last_rotation {
            self.state.mounts[k].last_turn_rad = (self.state.r.inverse() * prev).angle();
        }
        let jumped: HashSet<u64> = flows.iter().filter(|f| f.2).map(|f| f.0).collect();
        let flow: HashMap<u64, Vector2<f64>> = flows.iter().map(|f| (f.0, f.1)).collect();
        let in_state = self.state.point_tracks(cam);
        // Stereo: the first camera's frame of this instant came first, and
        // its tracks are the ones an id of this frame may name.
        let first_cam = self.state.mounts[0].camera;
        let stereo = self.cfg.window.stereo
            && k != 0
            && self.last_frame_ns == Some(frame.stamp_ns)
            && self.cfg.window.enabled;
        let first_in_state = if stereo {
            self.state.point_tracks(first_cam)
        } else {
            HashSet::new()
        };
        for f in &frame.features {
            // A view joins the first camera's track while neither camera
            // has the point in the state; the view of a point the first
            // camera has in the state is this camera's own, as without
            // stereo (the camera update uses what each camera sees of its
            // own points).
            let joins =
                stereo && !first_in_state.contains(&f.track_id) && !in_state.contains(&f.track_id);
            if joins {
                if let Some(t) = self.tracks.get_mut(&(first_cam, f.track_id)) {
                    if let Some(id) = clone_id {
                        let z = Vector2::new(f.normalized[0], f.normalized[1]);
                        t.at_clones.push((id, k, z));
                        self.stats.stereo_views += 1;
                    } else {
                        // Between clones: the window uses nothing there.
                        self.stats.stereo_views_unused += 1;
                    }
                    continue;
                }
            }
            seen.insert(f.track_id, f.normalized);
            let t = self.tracks.entry((cam, f.track_id)).or_default();
            if jumped.contains(&f.track_id) {
                // From here on it is another point: the track starts over,
                // with no move to compare the next one with.
                *t = Track::default();
                self.stats.tracks_restarted += 1;
            } else {
                t.last_flow = flow.get(&f.track_id).copied();
            }
            t.frames += 1;
            t.last_pixel = f.pixel;
            t.last_z = Some(Vector2::new(f.normalized[0], f.normalized[1]));
            if t.first_ray.is_none() {
                let ray = world_from_camera.rotation
                    * Vector3::new(f.normalized[0], f.normalized[1], 1.0).normalize();
                t.first_ray = Some((world_from_camera.translation.vector, ray));
            }
            if in_state.contains(&f.track_id) {
                // What the clones saw of it before it entered was used by
                // its entry; from here on the camera update uses it.
                t.at_clones.clear();
            } else if let Some(id) = clone_id {
                t.at_clones
                    .push((id, k, Vector2::new(f.normalized[0], f.normalized[1])));
            }
        }
        let mut ended: Vec<(u64, crate::update::window::WindowTrack)> = self
            .tracks
            .iter_mut()
            .filter(|((c, id), t)| {
                *c == cam
                    && !seen.contains_key(id)
                    && !in_state.contains(id)
                    && !t.at_clones.is_empty()
            })
            .map(|((_, id), t)| (*id, std::mem::take(&mut t.at_clones)))
            .collect();
        // Deterministic order whatever the hash map did.
        ended.sort_by_key(|e| e.0);
        self.tracks
            .retain(|(c, id), _| *c != cam || seen.contains_key(id));
        FrameTracks {
            seen,
            jumped,
            ended: ended.into_iter().map(|e| e.1).collect(),
        }
    }

    /// The point of a track that jumped follows another point from now on:
    /// it has failed as many times as a point may, and leaves the state at
    /// the point management.
    pub(crate) fn fail_jumped_points(&mut self, k: usize, jumped: &HashSet<u64>) {
        let cam = self.state.mounts[k].camera;
        let max_rej = self.cfg.camera.max_consecutive_rejections;
        for p in self.state.points.iter_mut() {
            if p.camera == cam && jumped.contains(&p.track_id) {
                p.rejections = max_rej;
            }
        }
    }

    /// Each track's move since the camera's previous frame with the
    /// camera's rotation taken out (the filter's estimate, good to a
    /// fraction of a pixel over one frame), and whether it jumped: a
    /// tracker that let go of its point and caught a neighbour, the
    /// commonest gross outlier, and one a point in the state can absorb
    /// for a while (after the jump it follows a real point, from the wrong
    /// history). What is left of a static point's move is parallax, which
    /// changes from one frame to the next only as fast as the motion and
    /// the depth do (at 3 m/s² and 1 m, 3 px; more where the parallax
    /// itself is large); a jump changes it at once by the distance to the
    /// neighbour. The comparison is with the track's
    /// own last move, not with the other tracks', whose parallax differs
    /// with depth (tenfold across a corridor).
    pub(crate) fn find_jumps(
        &self,
        k: usize,
        frame: &FeatureFrame,
    ) -> Vec<(u64, Vector2<f64>, bool)> {
        let Some(prev) = self.state.mounts[k].last_rotation else {
            return Vec::new();
        };
        let cam = self.state.mounts[k].camera;
        // The body's turn seen from the camera, both ends through the
        // mounting as it is estimated now: a mounting estimate that moved
        // between the frames (as it does while the calibration converges)
        // is not a turn of the camera.
        let r_bc = self.state.mounts[k].r_bc;
        let turn = r_bc.inverse() * (self.state.r.inverse() * prev) * r_bc;
        // Taking the rotation out is only as good as the mounting's: with
        // the mounting off by δ, a turn by θ leaves up to about δ·θ in the
        // flow. While the calibration converges that is many pixels, and
        // the test all but stands aside.
        let mi = self.state.mount_index(k);
        let mount_sigma = (0..3)
            .map(|d| self.state.cov.get(mi + d, mi + d))
            .fold(0.0, f64::max)
            .sqrt();
        let derotation = 3.0 * mount_sigma * (turn.angle() + self.state.mounts[k].last_turn_rad);
        let m = &self.state.mounts[k];
        let floor = JUMP_MIN_PX / m.intrinsics.fx.max(1.0);
        let bound = (JUMP_SIGMAS * m.sigma_n()).max(floor) + derotation;
        frame
            .features
            .iter()
            .filter_map(|f| {
                let t = self.tracks.get(&(cam, f.track_id))?;
                let z0 = t.last_z?;
                let q = turn * Vector3::new(z0.x, z0.y, 1.0);
                if q.z <= 1e-6 {
                    return None;
                }
                let d = Vector2::new(f.normalized[0] - q.x / q.z, f.normalized[1] - q.y / q.z);
                let jumped = t
                    .last_flow
                    .is_some_and(|l| (d - l).norm() > bound + JUMP_FLOW_FRACTION * l.norm());
                Some((f.track_id, d, jumped))
            })
            .collect()
    }
}
