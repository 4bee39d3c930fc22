//! Trajectory alignment: Umeyama's least-squares similarity (as evo's
//! `umeyama_alignment`), and the 4-DoF position-and-yaw alignment used in
//! visual-inertial evaluations.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why an alignment could not be computed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum AlignError {
    /// The two point sets differ in length.
    #[error("point sets differ in length ({0} vs {1})")]
    LengthMismatch(usize, usize),
    /// Too few points, or points that do not fix the transform (all equal,
    /// all on one line, or, for position-and-yaw, all on one vertical line).
    #[error("degenerate point set: the alignment is not determined")]
    Degenerate,
}

/// A similarity transform `p ↦ s·R·p + t`, applied to a trajectory as evo
/// does: positions are scaled, then the rigid part is applied on the left,
/// so a pose `(R_i, p_i)` becomes `(R·R_i, s·R·p_i + t)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Similarity {
    /// Rotation `R` (serialised as nalgebra does: `[x, y, z, w]`).
    pub rotation: UnitQuaternion<f64>,
    /// Translation `t`, in the target frame.
    pub translation: Vector3<f64>,
    /// Scale `s` (1 for a rigid transform).
    pub scale: f64,
}

impl Similarity {
    /// The identity.
    pub fn identity() -> Similarity {
        Similarity {
            rotation: UnitQuaternion::identity(),
            translation: Vector3::zeros(),
            scale: 1.0,
        }
    }

    /// `s·R·p + t`.
    pub fn transform_point(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * (p * self.scale) + self.translation
    }

    /// The pose moved by this transform (positions scaled, orientations
    /// rotated).
    pub fn transform_pose(&self, pose: &Isometry3<f64>) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::from(self.transform_point(&pose.translation.vector)),
            self.rotation * pose.rotation,
        )
    }
}

/// How an estimated trajectory is aligned to the reference before its error
/// is measured.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Alignment {
    /// No alignment (`evo_ape` without `-a`).
    None,
    /// Rotation and translation, Umeyama (`evo_ape -a`).
    Se3,
    /// Rotation, translation and scale, Umeyama (`evo_ape -a -s`).
    Sim3,
    /// Scale only, the scale of the Sim(3) Umeyama solution
    /// (`evo_ape -s` without `-a`).
    Scale,
    /// Yaw about the reference's z axis and translation (4 DoF), as
    /// visual-inertial evaluations do: gravity makes roll and pitch
    /// observable, so they must not be aligned away. Meaningful only when
    /// both trajectories are in gravity-aligned worlds (z up or down); the
    /// isfm estimator's own world is the initial IMU frame, which is not.
    #[value(name = "posyaw")]
    #[serde(rename = "posyaw")]
    PosYaw,
}

impl Alignment {
    /// The short name used on the command line and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Alignment::None => "none",
            Alignment::Se3 => "se3",
            Alignment::Sim3 => "sim3",
            Alignment::Scale => "scale",
            Alignment::PosYaw => "posyaw",
        }
    }

    /// The transform that takes the estimated positions `est` onto the
    /// reference positions `reference` (paired index by index).
    pub fn compute(
        self,
        est: &[Vector3<f64>],
        reference: &[Vector3<f64>],
    ) -> Result<Similarity, AlignError> {
        match self {
            Alignment::None => Ok(Similarity::identity()),
            Alignment::Se3 => umeyama(est, reference, false),
            Alignment::Sim3 => umeyama(est, reference, true),
            Alignment::Scale => umeyama(est, reference, true).map(|s| Similarity {
                scale: s.scale,
                ..Similarity::identity()
            }),
            Alignment::PosYaw => posyaw(est, reference),
        }
    }
}

/// Means of two paired point sets, checked for equal, non-zero length.
fn means(
    src: &[Vector3<f64>],
    dst: &[Vector3<f64>],
) -> Result<(Vector3<f64>, Vector3<f64>), AlignError> {
    if src.len() != dst.len() {
        return Err(AlignError::LengthMismatch(src.len(), dst.len()));
    }
    if src.is_empty() {
        return Err(AlignError::Degenerate);
    }
    let n = src.len() as f64;
    Ok((
        src.iter().sum::<Vector3<f64>>() / n,
        dst.iter().sum::<Vector3<f64>>() / n,
    ))
}

/// The result of Umeyama's SVD step on a cross-covariance `Σ_xy`
/// (`= 1/n Σ (y−ȳ)(x−x̄)ᵀ`): the optimal rotation and `tr(D·S)`, the
/// quantity both the scale and the residual are made of.
pub(crate) struct UmeyamaCore {
    /// Optimal rotation `U S Vᵀ`.
    pub rotation: Matrix3<f64>,
    /// `tr(D S)`: the sum of the singular values, the smallest negated when
    /// a reflection had to be avoided.
    pub trace_ds: f64,
    /// Whether fewer than two singular values exceed machine epsilon (evo's
    /// test): the rotation is then not determined, though `trace_ds` is.
    pub degenerate: bool,
}

/// Umeyama 1991, eqs. 38–43, with evo's degeneracy test.
pub(crate) fn umeyama_core(cov_xy: &Matrix3<f64>) -> Option<UmeyamaCore> {
    if !cov_xy.iter().all(|v| v.is_finite()) {
        return None;
    }
    let svd = cov_xy.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let d = svd.singular_values;
    let degenerate = d.iter().filter(|&&x| x > f64::EPSILON).count() < 2;
    // Flip the smallest singular direction if U Vᵀ would be a reflection
    // (Kabsch). nalgebra sorts singular values in decreasing order, but the
    // index is looked up so this does not depend on it.
    let mut s = Vector3::new(1.0, 1.0, 1.0);
    if u.determinant() * v_t.determinant() < 0.0 {
        let imin = d.imin();
        s[imin] = -1.0;
    }
    Some(UmeyamaCore {
        rotation: u * Matrix3::from_diagonal(&s) * v_t,
        trace_ds: d.dot(&s),
        degenerate,
    })
}

/// Umeyama's least-squares similarity taking `src` onto `dst` (paired index
/// by index): minimises `Σ |dst_i − (s·R·src_i + t)|²`, with `s = 1` unless
/// `with_scale`. The same algorithm and degeneracy test as evo's
/// `umeyama_alignment(x = src, y = dst)`.
pub fn umeyama(
    src: &[Vector3<f64>],
    dst: &[Vector3<f64>],
    with_scale: bool,
) -> Result<Similarity, AlignError> {
    let (mean_src, mean_dst) = means(src, dst)?;
    let n = src.len() as f64;
    let sigma_src = src
        .iter()
        .map(|p| (p - mean_src).norm_squared())
        .sum::<f64>()
        / n;
    let cov = src
        .iter()
        .zip(dst)
        .map(|(x, y)| (y - mean_dst) * (x - mean_src).transpose())
        .sum::<Matrix3<f64>>()
        / n;
    let core = umeyama_core(&cov).ok_or(AlignError::Degenerate)?;
    if core.degenerate {
        return Err(AlignError::Degenerate);
    }
    let scale = if with_scale {
        // Also catches a NaN spread.
        if sigma_src.is_nan() || sigma_src <= 0.0 {
            return Err(AlignError::Degenerate);
        }
        core.trace_ds / sigma_src
    } else {
        1.0
    };
    let rotation =
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(core.rotation));
    Ok(Similarity {
        rotation,
        translation: mean_dst - rotation * mean_src * scale,
        scale,
    })
}

/// The rotation about z and the translation taking `src` onto `dst` in the
/// least-squares sense (4 DoF, no scale). With centred points `x′`, `y′`
/// the yaw is `atan2(Σ x′ₓy′ᵧ − x′ᵧy′ₓ, Σ x′ₓy′ₓ + x′ᵧy′ᵧ)` in closed form.
pub fn posyaw(src: &[Vector3<f64>], dst: &[Vector3<f64>]) -> Result<Similarity, AlignError> {
    let (mean_src, mean_dst) = means(src, dst)?;
    let (mut a, mut b, mut spread) = (0.0, 0.0, 0.0);
    for (x, y) in src.iter().zip(dst) {
        let (x, y) = (x - mean_src, y - mean_dst);
        a += x.x * y.x + x.y * y.y;
        b += x.x * y.y - x.y * y.x;
        spread += x.xy().norm_squared() + y.xy().norm_squared();
    }
    // All points on one vertical line: any yaw fits equally well.
    let strength = a.hypot(b);
    if strength.is_nan() || strength <= spread * 1e-12 {
        return Err(AlignError::Degenerate);
    }
    let rotation = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), b.atan2(a));
    Ok(Similarity {
        rotation,
        translation: mean_dst - rotation * mean_src,
        scale: 1.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn cloud() -> Vec<Vector3<f64>> {
        (0..50)
            .map(|i| {
                let t = i as f64 * 0.37;
                Vector3::new(
                    t.cos() * 3.0,
                    (1.3 * t).sin() * 2.0,
                    0.1 * t + (0.7 * t).sin(),
                )
            })
            .collect()
    }

    #[test]
    fn umeyama_recovers_a_known_similarity() {
        let truth = Similarity {
            rotation: UnitQuaternion::from_euler_angles(0.3, -1.2, 2.5),
            translation: Vector3::new(4.0, -2.0, 0.5),
            scale: 1.7,
        };
        let src = cloud();
        let dst: Vec<_> = src.iter().map(|p| truth.transform_point(p)).collect();
        let sim = umeyama(&src, &dst, true).unwrap();
        assert_relative_eq!(sim.scale, 1.7, max_relative = 1e-12);
        assert_relative_eq!(sim.translation, truth.translation, epsilon = 1e-10);
        assert!(sim.rotation.angle_to(&truth.rotation) < 1e-12);
        // Without scale the rotation is still exact (the clouds are only
        // scaled about their centroids).
        let se3 = umeyama(&src, &dst, false).unwrap();
        assert!(se3.rotation.angle_to(&truth.rotation) < 1e-12);
        assert_eq!(se3.scale, 1.0);
    }

    #[test]
    fn umeyama_never_returns_a_reflection() {
        let src = cloud();
        let dst: Vec<_> = src.iter().map(|p| Vector3::new(p.x, p.y, -p.z)).collect();
        let sim = umeyama(&src, &dst, false).unwrap();
        assert_relative_eq!(
            sim.rotation.to_rotation_matrix().matrix().determinant(),
            1.0
        );
    }

    #[test]
    fn degenerate_sets_are_refused() {
        let line: Vec<_> = (0..10).map(|i| Vector3::new(i as f64, 0.0, 0.0)).collect();
        assert_eq!(umeyama(&line, &line, false), Err(AlignError::Degenerate));
        assert_eq!(umeyama(&[], &[], false), Err(AlignError::Degenerate));
        assert_eq!(
            umeyama(&line[..2], &line, false),
            Err(AlignError::LengthMismatch(2, 10))
        );
        let vertical: Vec<_> = (0..10).map(|i| Vector3::new(1.0, 2.0, i as f64)).collect();
        assert_eq!(posyaw(&vertical, &vertical), Err(AlignError::Degenerate));
    }

    #[test]
    fn posyaw_recovers_yaw_and_translation_and_keeps_roll_and_pitch() {
        let src = cloud();
        let yaw = Similarity {
            rotation: UnitQuaternion::from_euler_angles(0.0, 0.0, 2.9),
            translation: Vector3::new(1.0, 2.0, 3.0),
            scale: 1.0,
        };
        let dst: Vec<_> = src.iter().map(|p| yaw.transform_point(p)).collect();
        let sim = posyaw(&src, &dst).unwrap();
        assert!(sim.rotation.angle_to(&yaw.rotation) < 1e-12);
        assert_relative_eq!(sim.translation, yaw.translation, epsilon = 1e-10);

        // A tilted copy: the alignment stays a pure yaw, so the tilt is
        // left in the residual rather than aligned away.
        let tilt = UnitQuaternion::from_euler_angles(0.2, -0.1, 0.5);
        let tilted: Vec<_> = src.iter().map(|p| tilt * p).collect();
        let sim = posyaw(&src, &tilted).unwrap();
        let z = sim.rotation * Vector3::z();
        assert_relative_eq!(z, Vector3::z(), epsilon = 1e-15);
    }
}
