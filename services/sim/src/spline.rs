//! A C2 spline on SE(3) that passes exactly through a recorded trajectory
//! (or through its positions low-passed, [`Se3Spline::from_tum_lowpassed`],
//! which the simulator does by default).
//!
//! Position: the natural cubic spline through the samples (C2, zero
//! acceleration at the two ends). Of all C2 curves through the samples it
//! has the least ∫|a|²: recorded trajectories are estimates with
//! millimetre noise at 20 Hz, and a local scheme (a quintic per interval
//! with differenced end derivatives) turns that noise into overshooting
//! accelerations (see `docs/experiments.md`).
//!
//! Orientation: on each interval `R(t) = R_i · exp(φ(t))` with `φ` a
//! quintic in the tangent space at `R_i`: `φ(t_i) = 0`,
//! `φ(t_{i+1}) = log(R_iᵀ R_{i+1})` (so the spline passes through both
//! samples), and the end derivatives chosen so that the body angular
//! velocity `ω = J_r(φ) φ̇` and its rate `ω̇ = J_r φ̈ + J̇_r φ̇` take the
//! knot values estimated from the samples. Hence `R` is C2 (ω and ω̇
//! continuous) and the IMU has a well defined angular velocity. Being
//! local, this never has to unwrap angles across many turns (a spline on
//! global rotation vectors would ring there), and a quaternion sign flip in
//! the file does nothing (only relative rotations `R_iᵀ R_{i+1}` are used).

use crate::kinematics::Kinematics;
use anyhow::{bail, Context, Result};
use isfm_dataset::tum::{self, StampedPose};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use std::path::Path;

/// Six polynomial coefficients in the local time `s = t − t_i`.
type Quintic = [Vector3<f64>; 6];

/// The spline; see the module documentation.
#[derive(Clone, Debug)]
pub struct Se3Spline {
    /// Knot times, seconds since the first sample.
    knots: Vec<f64>,
    /// Position pieces, one per interval.
    position: Vec<Quintic>,
    /// `R_i` of each interval.
    rotation_base: Vec<UnitQuaternion<f64>>,
    /// `φ` pieces, one per interval.
    rotation: Vec<Quintic>,
    /// Stamp of the first sample, ns (sim time 0).
    start_stamp_ns: i64,
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    v.cross_matrix()
}

/// The right Jacobian of SO(3): `d/dt exp(φ) = exp(φ) [J_r(φ) φ̇]×`.
pub fn right_jacobian(phi: &Vector3<f64>) -> Matrix3<f64> {
    let th2 = phi.norm_squared();
    let th = th2.sqrt();
    let (a, b) = if th < 1e-4 {
        (0.5 - th2 / 24.0, 1.0 / 6.0 - th2 / 120.0)
    } else {
        ((1.0 - th.cos()) / th2, (th - th.sin()) / (th2 * th))
    };
    let k = skew(phi);
    Matrix3::identity() - k * a + k * k * b
}

/// The inverse of [`right_jacobian`], defined for `|φ| < 2π`.
pub fn right_jacobian_inverse(phi: &Vector3<f64>) -> Matrix3<f64> {
    let th2 = phi.norm_squared();
    let th = th2.sqrt();
    let c = if th < 1e-4 {
        1.0 / 12.0 + th2 / 720.0
    } else {
        1.0 / th2 - (1.0 + th.cos()) / (2.0 * th * th.sin())
    };
    let k = skew(phi);
    Matrix3::identity() + k * 0.5 + k * k * c
}

/// Coefficients of the quintic with value, slope and curvature
/// `(p0, v0, a0)` at `s = 0` and `(p1, v1, a1)` at `s = h`.
fn quintic_hermite(
    p0: Vector3<f64>,
    v0: Vector3<f64>,
    a0: Vector3<f64>,
    p1: Vector3<f64>,
    v1: Vector3<f64>,
    a1: Vector3<f64>,
    h: f64,
) -> Quintic {
    let (h2, h3) = (h * h, h * h * h);
    let dp = p1 - p0;
    [
        p0,
        v0,
        a0 * 0.5,
        (dp * 20.0 - (v1 * 8.0 + v0 * 12.0) * h - (a0 * 3.0 - a1) * h2) / (2.0 * h3),
        (dp * -30.0 + (v1 * 14.0 + v0 * 16.0) * h + (a0 * 3.0 - a1 * 2.0) * h2) / (2.0 * h3 * h),
        (dp * 12.0 - (v1 + v0) * 6.0 * h - (a0 - a1) * h2) / (2.0 * h3 * h2),
    ]
}

/// Value and first three derivatives of a quintic at `s`.
fn eval_quintic(c: &Quintic, s: f64) -> [Vector3<f64>; 4] {
    let p = c[0] + (c[1] + (c[2] + (c[3] + (c[4] + c[5] * s) * s) * s) * s) * s;
    let v = c[1] + (c[2] * 2.0 + (c[3] * 3.0 + (c[4] * 4.0 + c[5] * 5.0 * s) * s) * s) * s;
    let a = c[2] * 2.0 + (c[3] * 6.0 + (c[4] * 12.0 + c[5] * 20.0 * s) * s) * s;
    let j = c[3] * 6.0 + (c[4] * 24.0 + c[5] * 60.0 * s) * s;
    [p, v, a, j]
}

/// Samples on each side of a knot used to estimate its angular rate and
/// acceleration (1: the exact parabola through three samples; wider fits
/// smooth the knots but make the pieces between them overshoot).
const KNOT_FIT_HALF_WIDTH: usize = 1;

/// The natural cubic spline through `(t_i, p_i)`, as one polynomial per
/// interval in `s = t − t_i`. Solves the tridiagonal system for the knot
/// accelerations `M_i` (Thomas algorithm; diagonally dominant, so stable).
fn natural_cubic(t: &[f64], p: &[Vector3<f64>]) -> Vec<Quintic> {
    let n = p.len();
    let h: Vec<f64> = t.windows(2).map(|w| w[1] - w[0]).collect();
    let mut m = vec![Vector3::zeros(); n];
    if n > 2 {
        // Rows 1..n-1: h_{i-1} M_{i-1} + 2(h_{i-1} + h_i) M_i + h_i M_{i+1} = r_i.
        let k = n - 2;
        let mut diag = vec![0.0; k];
        let mut rhs = vec![Vector3::zeros(); k];
        for r in 0..k {
            let i = r + 1;
            diag[r] = 2.0 * (h[i - 1] + h[i]);
            rhs[r] = ((p[i + 1] - p[i]) / h[i] - (p[i] - p[i - 1]) / h[i - 1]) * 6.0;
        }
        for r in 1..k {
            let w = h[r] / diag[r - 1];
            diag[r] -= w * h[r];
            let prev = rhs[r - 1];
            rhs[r] -= prev * w;
        }
        m[k] = rhs[k - 1] / diag[k - 1];
        for r in (0..k - 1).rev() {
            m[r + 1] = (rhs[r] - m[r + 2] * h[r + 1]) / diag[r];
        }
    }
    (0..n - 1)
        .map(|i| {
            let hi = h[i];
            let z = Vector3::zeros();
            [
                p[i],
                (p[i + 1] - p[i]) / hi - (m[i] * 2.0 + m[i + 1]) * (hi / 6.0),
                m[i] * 0.5,
                (m[i + 1] - m[i]) / (6.0 * hi),
                z,
                z,
            ]
        })
        .collect()
}

/// Slope and curvature `(v, a)` at a knot from its neighbours' offsets
/// `d_j` at times `τ_j` relative to it: least squares of
/// `d_j ≈ v τ_j + a τ_j² / 2` (the parabola through the knot). With a
/// single neighbour (the ends of a two-sample file), the slope and zero
/// curvature.
fn knot_derivatives(offsets: &[(f64, Vector3<f64>)]) -> (Vector3<f64>, Vector3<f64>) {
    let (mut s2, mut s3, mut s4) = (0.0, 0.0, 0.0);
    let (mut b1, mut b2) = (Vector3::zeros(), Vector3::zeros());
    for &(t, d) in offsets {
        s2 += t * t;
        s3 += t * t * t;
        s4 += t * t * t * t;
        b1 += d * t;
        b2 += d * (t * t);
    }
    // Normal equations in (v, c = a/2): [s2 s3; s3 s4] [v; c] = [b1; b2].
    let det = s2 * s4 - s3 * s3;
    if offsets.len() < 2 || det.abs() <= 1e-12 * s2 * s4 {
        return match offsets.first() {
            Some(&(t, d)) => (d / t, Vector3::zeros()),
            None => (Vector3::zeros(), Vector3::zeros()),
        };
    }
    let v = (b1 * s4 - b2 * s3) / det;
    let c = (b2 * s2 - b1 * s3) / det;
    (v, c * 2.0)
}

/// The poses of a TUM file, refused where a gap longer than a second and
/// ten times the typical spacing leaves nothing to interpolate.
fn read_checked(path: &Path) -> Result<Vec<StampedPose>> {
    let rows = tum::read(path)
        .with_context(|| format!("reading {}", path.display()))?
        .rows;
    let mut dts: Vec<i64> = rows
        .windows(2)
        .map(|w| w[1].stamp_ns - w[0].stamp_ns)
        .collect();
    dts.sort_unstable();
    if let Some(&median) = dts.get(dts.len() / 2) {
        let limit = (10 * median).max(1_000_000_000);
        if let Some(w) = rows
            .windows(2)
            .find(|w| w[1].stamp_ns - w[0].stamp_ns > limit)
        {
            bail!(
                "{}: gap of {:.3} s after t = {} (typical spacing {:.3} s); split the file",
                path.display(),
                (w[1].stamp_ns - w[0].stamp_ns) as f64 * 1e-9,
                tum::format_seconds(w[0].stamp_ns),
                median as f64 * 1e-9
            );
        }
    }
    Ok(rows)
}

/// Replaces each position by its Gaussian-weighted mean over the samples
/// within 4σ of its time (`sigma_s`), the weights renormalised where the
/// window passes an end.
fn lowpass_positions(rows: &mut [StampedPose], sigma_s: f64) {
    let t: Vec<f64> = rows.iter().map(|p| p.stamp_ns as f64 * 1e-9).collect();
    let p: Vec<Vector3<f64>> = rows
        .iter()
        .map(|r| r.world_from_body.translation.vector)
        .collect();
    let reach = 4.0 * sigma_s;
    let (mut lo, mut hi) = (0usize, 0usize);
    for i in 0..rows.len() {
        while t[i] - t[lo] > reach {
            lo += 1;
        }
        while hi + 1 < t.len() && t[hi + 1] - t[i] <= reach {
            hi += 1;
        }
        let (mut sum, mut wsum) = (Vector3::zeros(), 0.0);
        for j in lo..=hi {
            let w = (-0.5 * ((t[j] - t[i]) / sigma_s).powi(2)).exp();
            sum += p[j] * w;
            wsum += w;
        }
        rows[i].world_from_body.translation.vector = sum / wsum;
    }
}

impl Se3Spline {
    /// Builds the spline through `poses` (at least two, strictly
    /// increasing in time).
    pub fn through(poses: &[StampedPose]) -> Result<Se3Spline> {
        let n = poses.len();
        if n < 2 {
            bail!("a trajectory needs at least two poses, it has {n}");
        }
        let start_stamp_ns = poses[0].stamp_ns;
        let knots: Vec<f64> = poses
            .iter()
            .map(|p| (p.stamp_ns - start_stamp_ns) as f64 * 1e-9)
            .collect();
        if knots.windows(2).any(|w| w[1] <= w[0]) {
            bail!("trajectory times must increase strictly");
        }
        let pos: Vec<Vector3<f64>> = poses
            .iter()
            .map(|p| p.world_from_body.translation.vector)
            .collect();
        let rot: Vec<UnitQuaternion<f64>> =
            poses.iter().map(|p| p.world_from_body.rotation).collect();
        let h: Vec<f64> = knots.windows(2).map(|w| w[1] - w[0]).collect();
        let window = |i: usize| {
            (i.saturating_sub(KNOT_FIT_HALF_WIDTH)..(i + KNOT_FIT_HALF_WIDTH + 1).min(n))
                .filter(move |&j| j != i)
        };
        let position = natural_cubic(&knots, &pos);
        // Knot body rate ω and its derivative: the same fit in the tangent
        // space at R_i, where φ_j = log(R_iᵀ R_j) and, at φ = 0, ω = φ̇ and
        // ω̇ = φ̈.
        let angular: Vec<(Vector3<f64>, Vector3<f64>)> = (0..n)
            .map(|i| {
                let inv = rot[i].inverse();
                let d: Vec<_> = window(i)
                    .map(|j| (knots[j] - knots[i], (inv * rot[j]).scaled_axis()))
                    .collect();
                knot_derivatives(&d)
            })
            .collect();
        let mut rotation = Vec::with_capacity(n - 1);
        let mut rotation_base = Vec::with_capacity(n - 1);
        for i in 0..n - 1 {
            let ((w0, wd0), (w1, wd1)) = (angular[i], angular[i + 1]);
            // The interval's relative rotation (the same vector in the
            // frames of both of its ends).
            let phi1 = (rot[i].inverse() * rot[i + 1]).scaled_axis();
            let jinv = right_jacobian_inverse(&phi1);
            let phid1 = jinv * w1;
            // J̇ = D J_r(φ)[φ̇] by central differences: exact enough (1e-10)
            // and only evaluated once per knot.
            let eps = 1e-6;
            let jdot = (right_jacobian(&(phi1 + phid1 * eps))
                - right_jacobian(&(phi1 - phid1 * eps)))
                / (2.0 * eps);
            let phidd1 = jinv * (wd1 - jdot * phid1);
            rotation.push(quintic_hermite(
                Vector3::zeros(),
                w0,
                wd0,
                phi1,
                phid1,
                phidd1,
                h[i],
            ));
            rotation_base.push(rot[i]);
        }
        Ok(Se3Spline {
            knots,
            position,
            rotation_base,
            rotation,
            start_stamp_ns,
        })
    }

    /// Reads a TUM file (`t tx ty tz qx qy qz qw`, extra columns ignored)
    /// and builds the spline. Rows the reader rejects are skipped; a gap
    /// longer than a second and ten times the typical spacing is refused,
    /// since no spline can say what happened in it.
    pub fn from_tum(path: &Path) -> Result<Se3Spline> {
        let rows = read_checked(path)?;
        Se3Spline::through(&rows).with_context(|| format!("{}", path.display()))
    }

    /// As [`Se3Spline::from_tum`], the positions first low-passed at
    /// `lowpass_hz` (none at 0).
    ///
    /// A recorded trajectory is an estimate: its noise, differenced twice
    /// at a motion-capture rate, is acceleration no body made, and the
    /// curve through the poses gives an accelerometer rougher than the
    /// real one on the same flight (`docs/experiments.md`). The filter is
    /// a Gaussian of
    /// σ = 0.1325 / `lowpass_hz` s (half power at `lowpass_hz`) over the
    /// samples' times, renormalised at the ends; rotations are kept as
    /// recorded.
    pub fn from_tum_lowpassed(path: &Path, lowpass_hz: f64) -> Result<Se3Spline> {
        if !(lowpass_hz.is_finite() && lowpass_hz >= 0.0) {
            bail!("a trajectory's low-pass must be a frequency ≥ 0 Hz, not {lowpass_hz}");
        }
        if lowpass_hz == 0.0 {
            return Se3Spline::from_tum(path);
        }
        let mut rows = read_checked(path)?;
        lowpass_positions(&mut rows, 0.1325 / lowpass_hz);
        Se3Spline::through(&rows).with_context(|| format!("{}", path.display()))
    }

    /// Seconds from the first to the last sample.
    pub fn duration_s(&self) -> f64 {
        self.knots.last().copied().unwrap_or(0.0)
    }

    /// Stamp of the first sample, ns.
    pub fn start_stamp_ns(&self) -> i64 {
        self.start_stamp_ns
    }

    /// Knot times, seconds since the first sample.
    pub fn knots(&self) -> &[f64] {
        &self.knots
    }

    /// The state at `t` seconds after the first sample (clamped to the
    /// sampled span).
    pub fn eval(&self, t: f64) -> Kinematics {
        let t = t.clamp(0.0, self.duration_s());
        let i = self
            .knots
            .partition_point(|&k| k <= t)
            .saturating_sub(1)
            .min(self.position.len() - 1);
        let s = t - self.knots[i];
        let [p, v, a, j] = eval_quintic(&self.position[i], s);
        let [phi, phid, _, _] = eval_quintic(&self.rotation[i], s);
        Kinematics {
            position: p,
            velocity: v,
            acceleration: a,
            jerk: j,
            rotation: self.rotation_base[i] * UnitQuaternion::from_scaled_axis(phi),
            angular_velocity_body: right_jacobian(&phi) * phid,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Translation3};

    /// A wobbly, turning trajectory sampled unevenly, with a quaternion
    /// sign flip thrown in.
    fn samples() -> Vec<StampedPose> {
        (0..60)
            .map(|i| {
                let t = i as f64 * 0.05 + if i % 3 == 0 { 0.004 } else { 0.0 };
                let q = UnitQuaternion::from_euler_angles(
                    0.4 * (1.3 * t).sin(),
                    0.3 * (0.7 * t).cos(),
                    2.5 * t,
                );
                let q = if i == 17 {
                    UnitQuaternion::new_unchecked(-q.into_inner())
                } else {
                    q
                };
                StampedPose {
                    stamp_ns: 1_000_000_000 + (t * 1e9).round() as i64,
                    world_from_body: Isometry3::from_parts(
                        Translation3::new((2.0 * t).sin(), t * t * 0.1, (3.0 * t).cos()),
                        q,
                    ),
                }
            })
            .collect()
    }

    #[test]
    fn jacobian_inverse_inverts() {
        for phi in [
            Vector3::new(0.0, 0.0, 0.0),
            Vector3::new(1e-6, 0.0, 2e-6),
            Vector3::new(0.3, -1.2, 0.5),
            Vector3::new(2.9, 0.1, -0.2),
        ] {
            let e = right_jacobian(&phi) * right_jacobian_inverse(&phi) - Matrix3::identity();
            assert!(e.norm() < 1e-12, "{phi}: {e}");
        }
    }

    #[test]
    fn passes_through_every_sample() {
        let poses = samples();
        let s = Se3Spline::through(&poses).unwrap();
        for p in &poses {
            let k = s.eval((p.stamp_ns - poses[0].stamp_ns) as f64 * 1e-9);
            assert!((k.position - p.world_from_body.translation.vector).norm() < 1e-12);
            assert!(k.rotation.angle_to(&p.world_from_body.rotation) < 1e-9);
        }
    }

    #[test]
    fn derivatives_agree_with_finite_differences_and_are_continuous() {
        let s = Se3Spline::through(&samples()).unwrap();
        let h = 1e-6;
        for i in 0..2000 {
            let t = 0.001 + i as f64 * 0.0014;
            let (a, m, b) = (s.eval(t - h), s.eval(t), s.eval(t + h));
            assert!(((b.position - a.position) / (2.0 * h) - m.velocity).norm() < 1e-6);
            let ea = ((b.velocity - a.velocity) / (2.0 * h) - m.acceleration).norm();
            assert!(
                ea < 1e-5 * (1.0 + m.jerk.norm()),
                "t={t} {ea} jerk {}",
                m.jerk.norm()
            );
            let w = (a.rotation.inverse() * b.rotation).scaled_axis() / (2.0 * h);
            assert!((w - m.angular_velocity_body).norm() < 1e-6, "t={t}");
        }
        // C2 across every knot: ω, ω̇, v and a agree from both sides.
        let e = 1e-7;
        for &k in &s.knots()[1..s.knots().len() - 1] {
            let (l, r) = (s.eval(k - e), s.eval(k + e));
            let da = (l.acceleration - r.acceleration).norm();
            assert!(
                da < 1e-6 * (1.0 + l.jerk.norm() + r.jerk.norm()),
                "a at {k}: {da}"
            );
            assert!((l.angular_velocity_body - r.angular_velocity_body).norm() < 1e-5);
            let (l2, r2) = (s.eval(k - 2.0 * e), s.eval(k + 2.0 * e));
            let wd_l = (l.angular_velocity_body - l2.angular_velocity_body) / e;
            let wd_r = (r2.angular_velocity_body - r.angular_velocity_body) / e;
            assert!((wd_l - wd_r).norm() < 1e-2, "ω̇ at {k}: {wd_l} vs {wd_r}");
        }
    }
}
