//! Rigid transforms as they travel on the wire, and their conversions to
//! nalgebra.
//!
//! A [`Pose`] named `a_from_b` maps a point in frame `b` to frame `a`:
//! `p_a = R(rotation) · p_b + translation`. [`Quat`] is a unit Hamilton
//! quaternion stored `w, x, y, z` (EuRoC's order; TUM files write
//! `x y z w`).

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// A unit Hamilton quaternion, `w` first.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quat {
    /// Real part.
    pub w: f64,
    /// `i` part.
    pub x: f64,
    /// `j` part.
    pub y: f64,
    /// `k` part.
    pub z: f64,
}

impl Quat {
    /// The identity rotation.
    pub const IDENTITY: Quat = Quat {
        w: 1.0,
        x: 0.0,
        y: 0.0,
        z: 0.0,
    };

    /// From nalgebra.
    pub fn from_nalgebra(q: &UnitQuaternion<f64>) -> Quat {
        Quat {
            w: q.w,
            x: q.i,
            y: q.j,
            z: q.k,
        }
    }

    /// To nalgebra, normalising (wire values carry rounding; a zero or
    /// non-finite quaternion gives `None`).
    pub fn to_nalgebra(&self) -> Option<UnitQuaternion<f64>> {
        let q = Quaternion::new(self.w, self.x, self.y, self.z);
        let n = q.norm();
        if !n.is_finite() || n < 1e-9 {
            return None;
        }
        Some(UnitQuaternion::new_unchecked(q / n))
    }

    /// All four components finite.
    pub fn is_finite(&self) -> bool {
        self.w.is_finite() && self.x.is_finite() && self.y.is_finite() && self.z.is_finite()
    }
}

/// A rigid transform `a_from_b`; the field that holds it names the frames.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// The origin of `b` in `a` coordinates, metres.
    pub translation: [f64; 3],
    /// The rotation taking `b` coordinates to `a` coordinates.
    pub rotation: Quat,
}

impl Pose {
    /// The identity transform.
    pub const IDENTITY: Pose = Pose {
        translation: [0.0; 3],
        rotation: Quat::IDENTITY,
    };

    /// From nalgebra.
    pub fn from_nalgebra(iso: &Isometry3<f64>) -> Pose {
        Pose {
            translation: iso.translation.vector.into(),
            rotation: Quat::from_nalgebra(&iso.rotation),
        }
    }

    /// To nalgebra; `None` if the quaternion is zero or not finite.
    pub fn to_nalgebra(&self) -> Option<Isometry3<f64>> {
        if !self.translation.iter().all(|v| v.is_finite()) {
            return None;
        }
        Some(Isometry3::from_parts(
            Translation3::from(Vector3::from(self.translation)),
            self.rotation.to_nalgebra()?,
        ))
    }

    /// All components finite.
    pub fn is_finite(&self) -> bool {
        self.translation.iter().all(|v| v.is_finite()) && self.rotation.is_finite()
    }
}

impl Default for Pose {
    fn default() -> Self {
        Pose::IDENTITY
    }
}
