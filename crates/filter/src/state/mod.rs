//! The filter's state: the nominal values, the error-state covariance
//! ([`covariance`], the only code that changes it) and the layout that
//! ties the two ([`layout`]).
//!
//! Rotations (the body's, each mounting's, each clone's) are unit
//! quaternions with right-perturbation errors, `R = R̂·Exp(δθ)`, so the
//! filter stays on the manifold through full turns; every other state is
//! additive.

pub mod covariance;
pub mod layout;

pub use covariance::Covariance;
use layout::*;

use crate::model::{point_world, predict_point, PointPrediction};
use crate::propagation::MotionStates;
use crate::so3::{exp, renorm};
use isfm_proto::camera::CameraIntrinsics;
use nalgebra::{DVector, Isometry3, Matrix2, Translation3, UnitQuaternion, Vector2, Vector3};

/// A mounting translation known worse than [`MOUNT_TRANSLATION_HELD_ABOVE_M`]
/// is held as a consider state (never corrected, its covariance kept in
/// every innovation) until the body has turned far enough from where it
/// started for its prior σ to move the camera by this much. Before the
/// rotation that makes the translation observable, the points' depths are
/// known only to a factor of a few, and the EKF's first linearisation of
/// depth × lever arm at motion onset overshot the translation by metres on
/// some seeds; held too long, a large error is absorbed by the points and
/// the pose instead.
pub const MOUNT_LEVER_ARM_RELEASE_M: f64 = 0.035;

/// Priors on the mounting translation tighter than this are estimated
/// from the start.
pub const MOUNT_TRANSLATION_HELD_ABOVE_M: f64 = 0.02;

/// A camera's mounting in the state.
#[derive(Clone, Debug)]
pub(crate) struct Mount {
    pub(crate) camera: u8,
    pub(crate) r_bc: UnitQuaternion<f64>,
    pub(crate) p_bc: Vector3<f64>,
    pub(crate) intrinsics: CameraIntrinsics,
    /// The tracker's pixel noise, 1σ, px.
    pub(crate) pixel_sigma_px: f64,
    /// Frames the pixel noise has been learnt from.
    pub(crate) pixel_frames_learnt: u32,
    /// Whether the translation is estimated yet; until then it is a
    /// Schmidt consider state (see [`MOUNT_LEVER_ARM_RELEASE_M`]).
    pub(crate) translation_free: bool,
    /// How far the body must turn before the translation is released, rad.
    pub(crate) release_rad: f64,
    /// The body's estimated orientation at the camera's previous frame.
    pub(crate) last_rotation: Option<UnitQuaternion<f64>>,
    /// How far the camera turned between its two previous frames, rad.
    pub(crate) last_turn_rad: f64,
}

impl Mount {
    /// The pixel noise in normalised coordinates at the image centre: its
    /// isotropic approximation, for the detectors (see
    /// [`Mount::noise_at`] for the measurements).
    pub(crate) fn sigma_n(&self) -> f64 {
        self.pixel_sigma_px / self.intrinsics.fx.max(1.0)
    }

    /// The covariance in normalised coordinates of a feature measured at
    /// `z`: `σ²·(JᵀJ)⁻¹` for the pixels' Jacobian `J = K·∂distort/∂z`.
    /// The tracker's noise is isotropic in the raw image; through a
    /// wide-angle lens a pixel near the corners spans up to about twice
    /// the normalised distance of one at the centre, and with one σ for
    /// the whole image those features would count as more precise than
    /// they are.
    pub(crate) fn noise_at(&self, z: &Vector2<f64>) -> Matrix2<f64> {
        let (_, jd) = self.intrinsics.distortion.distort_with_jacobian([z.x, z.y]);
        let (fx, fy) = (self.intrinsics.fx, self.intrinsics.fy);
        let j = Matrix2::new(fx * jd[0][0], fx * jd[0][1], fy * jd[1][0], fy * jd[1][1]);
        (j.transpose() * j)
            .try_inverse()
            .map(|m| m * (self.pixel_sigma_px * self.pixel_sigma_px))
            .filter(|m| m.iter().all(|x| x.is_finite()) && m[(0, 0)] > 0.0 && m[(1, 1)] > 0.0)
            .unwrap_or_else(|| Matrix2::identity() * self.sigma_n().powi(2))
    }
}

/// A point in the state.
#[derive(Clone, Debug)]
pub(crate) struct Point {
    pub(crate) track_id: u64,
    pub(crate) camera: u8,
    /// The anchor body pose as numbers (the estimate of it when the point
    /// entered, or when its clone left); the anchor camera is this
    /// composed with the current mounting (see
    /// [`crate::model::point_world`]).
    pub(crate) world_from_anchor_body: Isometry3<f64>,
    /// The pose clone the point is anchored at while that clone is in the
    /// state (its id); `world_from_anchor_body` is then unused. Relative
    /// to a pose that is a state, `(y0, ρ)` carry no part of the body's
    /// error, and no gauge direction reaches them, whatever their depth
    /// does (see `Filter::reanchor` for when the clone leaves).
    pub(crate) anchor_clone: Option<u64>,
    pub(crate) y0: Vector2<f64>,
    pub(crate) rho: f64,
    /// `(y0, ρ)` where the observation Jacobians are evaluated
    /// ([`crate::model::first_estimate_blocks`]), frozen once the depth is
    /// known to `first_estimate_log_depth_sigma`; `None` before, when the
    /// Jacobians are taken at the estimate.
    pub(crate) first: Option<(Vector2<f64>, f64)>,
    pub(crate) reference: bool,
    /// Whether the point's depth is free: it was triangulated, or the
    /// body has since moved enough for its depth to be observed (see
    /// `Filter::release_depths`); until then its log-depth is a consider
    /// state.
    pub(crate) depth_seen: bool,
    pub(crate) rejections: u32,
    pub(crate) updates: u32,
}

/// A past body pose kept in the state (stochastic cloning): the baseline
/// a new point is triangulated from is then the filter's own estimate of
/// it, correlated with everything else, instead of numbers taken as
/// exact. Taken as exact, every triangulated depth was a fresh, independent
/// measurement of the scale the filter already had, and the filter grew
/// sure of a scale it had only once estimated.
#[derive(Clone, Debug)]
pub(crate) struct PoseClone {
    pub(crate) id: u64,
    pub(crate) stamp_ns: i64,
    pub(crate) r: UnitQuaternion<f64>,
    pub(crate) p: Vector3<f64>,
}

/// Everything the filter estimates: the nominal values and their
/// covariance.
#[derive(Clone, Debug, Default)]
pub(crate) struct State {
    /// Body rotation, world from body.
    pub(crate) r: UnitQuaternion<f64>,
    /// Body position in the world, m.
    pub(crate) p: Vector3<f64>,
    /// Velocity in the world, m/s.
    pub(crate) v: Vector3<f64>,
    /// Angular velocity in the body, rad/s.
    pub(crate) omega: Vector3<f64>,
    /// Angular acceleration in the body, rad/s².
    pub(crate) ang_acc: Vector3<f64>,
    /// Acceleration in the world, m/s².
    pub(crate) acc: Vector3<f64>,
    /// Jerk in the world, m/s³.
    pub(crate) jerk: Vector3<f64>,
    /// Gravity in the world, m/s².
    pub(crate) gravity: Vector3<f64>,
    /// Gyroscope bias, rad/s.
    pub(crate) bg: Vector3<f64>,
    /// Accelerometer bias, m/s².
    pub(crate) ba: Vector3<f64>,
    /// Each camera's mounting, in the order of the error state.
    pub(crate) mounts: Vec<Mount>,
    /// Past body poses, oldest first (between the mountings and the points
    /// in the error state).
    pub(crate) clones: Vec<PoseClone>,
    /// The id the next clone gets.
    pub(crate) next_clone_id: u64,
    /// The points, in the order of the error state.
    pub(crate) points: Vec<Point>,
    /// The camera-IMU time offset, s: an image stamped `t` was taken at
    /// IMU time `t + time_offset_s` (one for the rig).
    pub(crate) time_offset_s: f64,
    /// Whether the time offset is estimated; if not it is a Schmidt
    /// consider state, its uncertainty kept in every innovation.
    pub(crate) time_offset_free: bool,
    /// The error-state covariance.
    pub(crate) cov: Covariance,
}

/// γ̂ moved by the error-state step `d`: its component along γ̂ changes
/// the norm, the rest turns it. The same step to first order as `γ̂ + d`,
/// but a step across γ̂ no longer lengthens it by `|d⊥|²/2‖γ̂‖`: the norm
/// is measured only now and then (`Filter::hold_gravity_norm`), and a
/// sum of such steps would creep up between two measurements.
fn step_gravity(g: &Vector3<f64>, d: &Vector3<f64>) -> Vector3<f64> {
    let n = g.norm();
    if n < 1e-6 {
        return g + d;
    }
    let len = n + g.dot(d) / n;
    (g + d).normalize() * len
}

impl State {
    /// The states the motion model moves.
    pub(crate) fn motion(&self) -> MotionStates {
        MotionStates {
            r: self.r,
            p: self.p,
            v: self.v,
            omega: self.omega,
            ang_acc: self.ang_acc,
            acc: self.acc,
            jerk: self.jerk,
        }
    }

    /// Sets the states the motion model moves.
    pub(crate) fn set_motion(&mut self, m: &MotionStates) {
        (self.r, self.p, self.v, self.omega) = (m.r, m.p, m.v, m.omega);
        (self.ang_acc, self.acc, self.jerk) = (m.ang_acc, m.acc, m.jerk);
    }

    /// Brings the passive blocks of the covariance up to date and applies
    /// the passive states' share of the IMU updates since the last flush.
    pub(crate) fn flush(&mut self) {
        let consider = self.consider_indices();
        if let Some(dp) = self.cov.flush(&consider) {
            self.inject_passive(dp.as_slice());
        }
    }

    /// Dimension of the error state.
    pub(crate) fn dim(&self) -> usize {
        self.cov.dim()
    }

    pub(crate) fn mount_index(&self, k: usize) -> usize {
        CORE + MOUNT * k
    }
    /// The error-state index of the time offset.
    pub(crate) fn time_offset_index(&self) -> usize {
        CORE + MOUNT * self.mounts.len()
    }
    /// The error-state indices of the body pose (δθ, p), camera `k`'s
    /// mounting (δφ, p_bc) and the time offset: what a point's
    /// observation depends on besides the point ([`PoseMountDx`] is a
    /// perturbation of them).
    pub(crate) fn pose_mount_columns(&self, k: usize) -> [usize; POSE_MOUNT] {
        let mi = self.mount_index(k);
        [
            TH,
            TH + 1,
            TH + 2,
            POS,
            POS + 1,
            POS + 2,
            mi,
            mi + 1,
            mi + 2,
            mi + 3,
            mi + 4,
            mi + 5,
            self.time_offset_index(),
        ]
    }
    pub(crate) fn clone_base(&self) -> usize {
        self.time_offset_index() + TIME_OFFSET
    }
    pub(crate) fn point_base(&self) -> usize {
        self.clone_base() + CLONE * self.clones.len()
    }
    /// Indices of the consider states (reference points' `y0`, the
    /// log-depths of points whose depth is not free yet, mounting
    /// translations not yet released, a time offset not estimated).
    pub(crate) fn consider_indices(&self) -> Vec<usize> {
        let base = self.point_base();
        let mut out = Vec::new();
        for (k, m) in self.mounts.iter().enumerate() {
            if !m.translation_free {
                let mi = self.mount_index(k);
                out.extend(mi + 3..mi + 6);
            }
        }
        if !self.time_offset_free {
            out.push(self.time_offset_index());
        }
        for (i, pt) in self.points.iter().enumerate() {
            if pt.reference {
                out.push(base + POINT * i);
                out.push(base + POINT * i + 1);
            }
            if !pt.depth_seen {
                out.push(base + POINT * i + 2);
            }
        }
        out
    }
    /// Applies an error-state correction.
    pub(crate) fn inject(&mut self, dx: &DVector<f64>) {
        self.inject_core(&dx.as_slice()[..CORE]);
        self.inject_passive(&dx.as_slice()[CORE..]);
    }
    pub(crate) fn inject_core(&mut self, dx: &[f64]) {
        let v3 = |i: usize| Vector3::new(dx[i], dx[i + 1], dx[i + 2]);
        self.r = renorm(self.r * exp(&v3(TH)));
        self.p += v3(POS);
        self.v += v3(VEL);
        self.omega += v3(OMEGA);
        self.ang_acc += v3(ANG_ACC);
        self.acc += v3(ACC);
        self.jerk += v3(JERK);
        self.gravity = step_gravity(&self.gravity, &v3(GRAV));
        self.bg += v3(BG);
        self.ba += v3(BA);
    }
    /// `dx` indexed from the first passive state.
    pub(crate) fn inject_passive(&mut self, dx: &[f64]) {
        let v3 = |i: usize| Vector3::new(dx[i], dx[i + 1], dx[i + 2]);
        for (k, m) in self.mounts.iter_mut().enumerate() {
            let i = MOUNT * k;
            m.r_bc = renorm(m.r_bc * exp(&v3(i)));
            m.p_bc += v3(i + 3);
        }
        let td = MOUNT * self.mounts.len();
        self.time_offset_s += dx[td];
        let cb = td + TIME_OFFSET;
        for (i, c) in self.clones.iter_mut().enumerate() {
            let j = cb + CLONE * i;
            c.r = renorm(c.r * exp(&v3(j)));
            c.p += v3(j + 3);
        }
        let base = cb + CLONE * self.clones.len();
        for (i, pt) in self.points.iter_mut().enumerate() {
            let j = base + POINT * i;
            pt.y0 += Vector2::new(dx[j], dx[j + 1]);
            pt.rho += dx[j + 2];
        }
    }
    /// The track ids of camera `cam`'s points in the state.
    pub(crate) fn point_tracks(&self, cam: u8) -> std::collections::HashSet<u64> {
        self.points
            .iter()
            .filter(|p| p.camera == cam)
            .map(|p| p.track_id)
            .collect()
    }
    pub(crate) fn predict_obs(&self, pt: &Point, k: usize) -> Option<PointPrediction> {
        let m = &self.mounts[k];
        let (anchor, _) = self.anchor_of(pt);
        predict_point(&self.r, &self.p, &m.r_bc, &m.p_bc, &anchor, &pt.y0, pt.rho)
    }
    /// A point's anchor body pose, and the index of its clone when it is
    /// one.
    pub(crate) fn anchor_of(&self, pt: &Point) -> (Isometry3<f64>, Option<usize>) {
        match pt
            .anchor_clone
            .and_then(|id| self.clones.iter().position(|c| c.id == id))
        {
            Some(ci) => {
                let c = &self.clones[ci];
                (
                    Isometry3::from_parts(Translation3::from(c.p), c.r),
                    Some(ci),
                )
            }
            None => (pt.world_from_anchor_body, None),
        }
    }
    /// A point's world position at the estimate.
    pub(crate) fn point_world_of(&self, pt: &Point) -> Option<Vector3<f64>> {
        let m = self.mounts.iter().find(|m| m.camera == pt.camera)?;
        let (anchor, _) = self.anchor_of(pt);
        Some(point_world(&anchor, &m.r_bc, &m.p_bc, &pt.y0, pt.rho))
    }
    pub(crate) fn world_from_camera(&self, k: usize, dx: &PoseMountDx) -> Isometry3<f64> {
        self.world_from_body(dx) * self.body_from_camera(k, dx)
    }
    /// The body pose at the image's time moved by `dx` (δθ, δp, and the
    /// time offset's error `dx[12]`: the body moves on by `ω·δt` and
    /// `v·δt` in it).
    pub(crate) fn world_from_body(&self, dx: &PoseMountDx) -> Isometry3<f64> {
        let v = |i: usize| Vector3::new(dx[i], dx[i + 1], dx[i + 2]);
        let dt = dx[POSE_MOUNT - 1];
        Isometry3::from_parts(
            Translation3::from(self.p + v(3) + self.v * dt),
            self.r * exp(&(v(0) + self.omega * dt)),
        )
    }
    /// Camera `k`'s mounting moved by `dx[6..12]` (δφ, δp_bc).
    pub(crate) fn body_from_camera(&self, k: usize, dx: &PoseMountDx) -> Isometry3<f64> {
        let v = |i: usize| Vector3::new(dx[i], dx[i + 1], dx[i + 2]);
        let m = &self.mounts[k];
        Isometry3::from_parts(Translation3::from(m.p_bc + v(9)), m.r_bc * exp(&v(6)))
    }
    /// Clone `ci`'s body pose moved by `dx[13..19]` (δθ, δp), composed with
    /// camera `k`'s mounting moved by `dx[6..12]`.
    pub(crate) fn world_from_clone_camera(
        &self,
        k: usize,
        ci: usize,
        dx: &CloneDx,
    ) -> Isometry3<f64> {
        let v = |i: usize| Vector3::new(dx[i], dx[i + 1], dx[i + 2]);
        let c = &self.clones[ci];
        let at = POSE_MOUNT;
        let body = Isometry3::from_parts(Translation3::from(c.p + v(at + 3)), c.r * exp(&v(at)));
        let mut m = [0.0; POSE_MOUNT];
        m.copy_from_slice(&dx[..POSE_MOUNT]);
        body * self.body_from_camera(k, &m)
    }
    /// The current mounting of camera `k`, pending corrections included.
    pub(crate) fn mount_now(&self, k: usize) -> Isometry3<f64> {
        let m = &self.mounts[k];
        let i = self.mount_index(k);
        if self.cov.is_flushed() {
            return Isometry3::from_parts(Translation3::from(m.p_bc), m.r_bc);
        }
        let d = |j: usize| {
            Vector3::new(
                self.cov.passive_pending(j),
                self.cov.passive_pending(j + 1),
                self.cov.passive_pending(j + 2),
            )
        };
        Isometry3::from_parts(
            Translation3::from(m.p_bc + d(i + 3)),
            renorm(m.r_bc * exp(&d(i))),
        )
    }
    pub(crate) fn sigma3(&self, i: usize) -> [f64; 3] {
        [0, 1, 2].map(|d| self.cov.now(i + d, i + d).max(0.0).sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tests::*;

    #[test]
    fn pixel_noise_maps_through_the_lens_to_normalised_coordinates() {
        // The moving filter's camera is EuRoC's cam0 (radial-tangential).
        let f = moving_filter();
        let m = &f.state.mounts[0];
        let intr = m.intrinsics;
        let var = f.cfg.camera.pixel_sigma_px.powi(2);
        for z in [
            Vector2::new(0.0, 0.0),
            Vector2::new(0.3, -0.2),
            Vector2::new(-0.7, 0.45),
        ] {
            // The pixels' Jacobian by central differences of the
            // projection itself.
            let h = 1e-6;
            let mut j = Matrix2::zeros();
            for c in 0..2 {
                let mut a = z;
                let mut b = z;
                a[c] += h;
                b[c] -= h;
                let (pa, pb) = (
                    intr.normalized_to_pixel([a.x, a.y]),
                    intr.normalized_to_pixel([b.x, b.y]),
                );
                j[(0, c)] = (pa[0] - pb[0]) / (2.0 * h);
                j[(1, c)] = (pa[1] - pb[1]) / (2.0 * h);
            }
            // Pushed back through the Jacobian, the covariance is the
            // isotropic pixel noise again.
            let back = j * m.noise_at(&z) * j.transpose();
            assert!(
                (back - Matrix2::identity() * var).abs().max() < 1e-6 * var,
                "at {z:?}: {back}"
            );
        }
        // At the centre it is the focal length's σ; toward the corner the
        // barrel distortion compresses the image, so a pixel spans more.
        let centre = m.noise_at(&Vector2::zeros());
        assert!((centre[(0, 0)] - var / (intr.fx * intr.fx)).abs() < 1e-12 * var);
        let corner = m.noise_at(&Vector2::new(-0.7, 0.45));
        assert!(corner.determinant() > 2.0 * centre.determinant());
    }
}
