//! The camera-IMU rotation from motion alone, before the filter starts:
//! hand-eye calibration of the rotation.
//!
//! Between two frames `i` and `j` the camera turns by `R_c = C_j_from_C_i`
//! (from the essential matrix of the tracks they share) and the body by
//! `R_b = B_j_from_B_i` (from the gyro). With `R_bc` the mounting
//! (`body_from_camera`), `R_c = R_bcᵀ · R_b · R_bc`, so the rotation axes
//! satisfy `axis_b = R_bc · axis_c`, and `R_bc` is the rotation that best
//! maps one set of axes onto the other (Wahba's problem). The filter's
//! linearisation needs a prior within a few degrees; this gives one from
//! any start, including the identity.

use crate::config::CameraPrior;
use crate::numeric::splitmix;
use crate::so3::exp;
use isfm_proto::{FeatureFrame, ImuSample};
use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector2, Vector3};
use std::collections::HashMap;

/// What the hand-eye estimate found.
#[derive(Clone, Debug)]
pub struct HandEye {
    /// The mounting rotation, `body_from_camera`.
    pub body_from_camera: UnitQuaternion<f64>,
    /// Frame pairs used.
    pub pairs: usize,
    /// RMS angle between the body axes and the mapped camera axes, rad.
    pub residual_rad: f64,
    /// When the body turned about one axis only (in the body frame): the
    /// rotation of the mounting about it is then not found (any turn
    /// about the axis maps the axes alike), and is left as the prior had
    /// it. `None` when the axes spread enough to fix all three.
    pub unresolved_axis: Option<Vector3<f64>>,
    /// The camera-IMU time offset the fit found best, s (an image stamped
    /// `t` was taken at IMU time `t` plus this).
    pub time_offset_s: f64,
}

impl HandEye {
    /// Puts this estimate into a camera's prior: the rotation, and a σ
    /// the filter's linearisation can start from (2°, or three times the
    /// misfit if worse). About an axis the motion did not resolve, the
    /// rotation is the prior's and so its σ stands.
    pub fn apply_to(&self, prior: &mut CameraPrior) {
        prior.body_from_camera.rotation = self.body_from_camera;
        if self.unresolved_axis.is_none() {
            prior.rotation_sigma_rad = 2f64.to_radians().max(3.0 * self.residual_rad);
        }
    }
}

/// The turn about the body's main rotation axis counts as found when the
/// axes' spread away from it fixes it to 1σ better than this, rad (2°,
/// the width of the prior the filter is given after a hand-eye
/// estimate). `planar`'s turns, all about the vertical, fix it to tens of
/// degrees; `udel_gore`'s first seconds, mostly about one axis, to a
/// fraction of a degree.
pub const AXIS_RESOLVED_BELOW_RAD: f64 = 0.035;

/// The essential matrix of `x_jᵀ E x_i = 0` from ≥ 8 correspondences
/// (the linear eight-point algorithm, projected onto the essential
/// manifold).
fn eight_point(pairs: &[(Vector2<f64>, Vector2<f64>)]) -> Option<Matrix3<f64>> {
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (a, b) in pairs {
        let row = SMatrix::<f64, 1, 9>::from_row_slice(&[
            b.x * a.x,
            b.x * a.y,
            b.x,
            b.y * a.x,
            b.y * a.y,
            b.y,
            a.x,
            a.y,
            1.0,
        ]);
        ata += row.transpose() * row;
    }
    let eig = ata.symmetric_eigen();
    let (k, _) = eig
        .eigenvalues
        .iter()
        .enumerate()
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let e = eig.eigenvectors.column(k);
    let m = Matrix3::from_row_slice(e.as_slice());
    let svd = m.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    Some(u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0)) * vt)
}

/// Sampson distance of a correspondence to `E`, squared.
fn sampson(e: &Matrix3<f64>, a: &Vector2<f64>, b: &Vector2<f64>) -> f64 {
    let xa = Vector3::new(a.x, a.y, 1.0);
    let xb = Vector3::new(b.x, b.y, 1.0);
    let ea = e * xa;
    let etb = e.transpose() * xb;
    let num = xb.dot(&ea).powi(2);
    let den = ea.x * ea.x + ea.y * ea.y + etb.x * etb.x + etb.y * etb.y;
    if den <= 0.0 {
        f64::INFINITY
    } else {
        num / den
    }
}

/// The two rotations an essential matrix allows.
fn rotations(e: &Matrix3<f64>) -> Option<[Matrix3<f64>; 2]> {
    let svd = e.svd(true, true);
    let (mut u, mut vt) = (svd.u?, svd.v_t?);
    if u.determinant() < 0.0 {
        u = -u;
    }
    if vt.determinant() < 0.0 {
        vt = -vt;
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    Some([u * w * vt, u * w.transpose() * vt])
}

/// The camera rotation `C_j_from_C_i` between two frames' normalised
/// coordinates of the same tracks, by RANSAC on the essential matrix.
/// Of the two rotations the matrix allows, the one whose angle is closer
/// to `expected_angle` (the gyro's: conjugation keeps the angle) is taken.
pub fn relative_rotation(
    pairs: &[(Vector2<f64>, Vector2<f64>)],
    expected_angle: f64,
    threshold: f64,
    seed: u64,
) -> Option<(Matrix3<f64>, usize)> {
    if pairs.len() < 12 {
        return None;
    }
    let mut rng = seed ^ 0x1234_5678;
    let thr2 = threshold * threshold;
    let mut best: Option<(Matrix3<f64>, usize)> = None;
    for _ in 0..200 {
        let mut sample = Vec::with_capacity(8);
        while sample.len() < 8 {
            let i = (splitmix(&mut rng) % pairs.len() as u64) as usize;
            if !sample.contains(&i) {
                sample.push(i);
            }
        }
        let pts: Vec<_> = sample.iter().map(|&i| pairs[i]).collect();
        let Some(e) = eight_point(&pts) else { continue };
        let n = pairs
            .iter()
            .filter(|(a, b)| sampson(&e, a, b) < thr2)
            .count();
        if best.as_ref().is_none_or(|(_, m)| n > *m) {
            best = Some((e, n));
        }
    }
    let (e, _) = best?;
    // Refit on all inliers.
    let inliers: Vec<_> = pairs
        .iter()
        .copied()
        .filter(|(a, b)| sampson(&e, a, b) < thr2)
        .collect();
    let e = eight_point(&inliers)?;
    let [r1, r2] = rotations(&e)?;
    let angle = |r: &Matrix3<f64>| ((r.trace() - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
    let r = if (angle(&r1) - expected_angle).abs() <= (angle(&r2) - expected_angle).abs() {
        r1
    } else {
        r2
    };
    Some((r, inliers.len()))
}

/// `B_j_from_B_i` from the gyro between `t_i` and `t_j` (bias ignored: over
/// half a second it is a small fraction of the rotation).
fn body_rotation(imu: &[ImuSample], t_i: i64, t_j: i64) -> UnitQuaternion<f64> {
    let mut q = UnitQuaternion::identity();
    for w in imu.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        if b.stamp_ns <= t_i || a.stamp_ns >= t_j {
            continue;
        }
        let lo = a.stamp_ns.max(t_i);
        let hi = b.stamp_ns.min(t_j);
        let dt = (hi - lo) as f64 * 1e-9;
        let omega = Vector3::from(a.gyro_rad_s);
        q *= exp(&(omega * dt));
    }
    // q = B_i_from_B_j (integrating the body rate forward).
    q.inverse()
}

/// Wahba's problem for the pairs `(a_b, a_c)`: the `R` maximising
/// `Σ a_bᵀ·R·a_c`. When the axes do not spread enough about the main one
/// to fix the turn about it (see [`AXIS_RESOLVED_BELOW_RAD`]), `prior`
/// fixes that turn and the axis is returned.
fn wahba(
    axes: &[(Vector3<f64>, Vector3<f64>)],
    prior: &UnitQuaternion<f64>,
) -> Option<(UnitQuaternion<f64>, Option<Vector3<f64>>)> {
    let mut b = Matrix3::zeros();
    for (ab, ac) in axes {
        b += ab * ac.transpose();
    }
    let svd = b.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let d = (u * vt).determinant().signum();
    let full =
        UnitQuaternion::from_matrix(&(u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * vt));
    let main = svd.singular_values.imax();
    let a_b: Vector3<f64> = u.column(main).normalize();
    let a_c: Vector3<f64> = vt.row(main).transpose().normalize();
    // The turn about the main axis is fixed by the axes' components
    // across it, each to the pair's noise: σ ≈ ε / √Σ|a⊥|², with ε the
    // RMS misfit of the full solution.
    let misfit: f64 = axes
        .iter()
        .map(|(ab, ac)| (ab - full * ac).norm_squared())
        .sum();
    let across: f64 = axes
        .iter()
        .map(|(ab, _)| (ab - a_b * a_b.dot(ab)).norm_squared())
        .sum();
    let sigma_about = (misfit / axes.len().max(1) as f64 / across.max(1e-300)).sqrt();
    if sigma_about < AXIS_RESOLVED_BELOW_RAD {
        return Some((full, None));
    }
    // Of the rotations that map a_c onto a_b, the one nearest the prior:
    // the prior, then the shortest turn that puts its image of a_c on a_b.
    let turn = UnitQuaternion::rotation_between(&(prior * a_c), &a_b)
        .unwrap_or_else(UnitQuaternion::identity);
    Some((turn * prior, Some(a_b)))
}

/// How [`estimate`] pairs frames and searches the time offset.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairOptions {
    /// Frames the two frames of a pair are apart.
    pub gap: usize,
    /// A pair starts every this many frames.
    pub stride: usize,
    /// A pair counts when the body turns by at least this, rad.
    pub min_angle_rad: f64,
    /// The ray noise (pixel noise over the focal length), for the
    /// essential matrices' inlier threshold.
    pub sigma_n: f64,
    /// The camera-IMU time offset is searched within ± this, s (0: taken
    /// as zero).
    pub time_offset_range_s: f64,
}

/// One frame pair: its stamps and the camera's turn between them.
struct CameraTurn {
    from_ns: i64,
    to_ns: i64,
    axis_c: Vector3<f64>,
}

/// A mounting fitted to the turns at one time offset.
struct Fit {
    offset_s: f64,
    rotation: UnitQuaternion<f64>,
    unresolved_axis: Option<Vector3<f64>>,
    /// RMS misfit of the axes, rad.
    residual_rad: f64,
    pairs: usize,
}

/// The mounting fitted to the turns with the IMU read `offset_s` later
/// than the images' stamps.
fn fit(
    imu: &[ImuSample],
    turns: &[CameraTurn],
    offset_s: f64,
    min_angle_rad: f64,
    prior: &UnitQuaternion<f64>,
) -> Option<Fit> {
    let off = (offset_s * 1e9).round() as i64;
    let axes: Vec<(Vector3<f64>, Vector3<f64>)> = turns
        .iter()
        .filter_map(|t| {
            let rb = body_rotation(imu, t.from_ns + off, t.to_ns + off);
            (rb.angle() >= min_angle_rad).then(|| (rb.scaled_axis(), t.axis_c))
        })
        .collect();
    if axes.len() < 3 {
        return None;
    }
    let (q, unresolved) = wahba(&axes, prior)?;
    let residual = (axes
        .iter()
        .map(|(ab, ac)| {
            let m = q * ac;
            ab.cross(&m).norm().atan2(ab.dot(&m)).powi(2)
        })
        .sum::<f64>()
        / axes.len() as f64)
        .sqrt();
    Some(Fit {
        offset_s,
        rotation: q,
        unresolved_axis: unresolved,
        residual_rad: residual,
        pairs: axes.len(),
    })
}

/// Estimates the mounting rotation of camera `camera` from the IMU and its
/// frames between `start_ns` and `end_ns` (frame pairs as `opts` say),
/// and the camera-IMU time offset with it: the offset whose IMU turns the
/// camera's turns fit best.
pub fn estimate(
    imu: &[ImuSample],
    frames: &[FeatureFrame],
    camera: u8,
    start_ns: i64,
    end_ns: i64,
    opts: &PairOptions,
    prior: &UnitQuaternion<f64>,
) -> Option<HandEye> {
    let cam: Vec<&FeatureFrame> = frames
        .iter()
        .filter(|f| f.camera == camera && f.stamp_ns >= start_ns && f.stamp_ns <= end_ns)
        .collect();
    let mut turns = Vec::new();
    let mut i = 0;
    while i + opts.gap < cam.len() {
        let (fa, fb) = (cam[i], cam[i + opts.gap]);
        i += opts.stride.max(1);
        // The gyro's turn, at the offset's start, says whether the pair
        // turned enough to be worth an essential matrix, and which of its
        // rotations is the turn.
        let rb = body_rotation(imu, fa.stamp_ns, fb.stamp_ns);
        let angle = rb.angle();
        if angle < 0.5 * opts.min_angle_rad {
            continue;
        }
        let by_id: HashMap<u64, [f64; 2]> = fa
            .features
            .iter()
            .map(|f| (f.track_id, f.normalized))
            .collect();
        let pairs: Vec<(Vector2<f64>, Vector2<f64>)> = fb
            .features
            .iter()
            .filter_map(|f| {
                by_id.get(&f.track_id).map(|a| {
                    (
                        Vector2::new(a[0], a[1]),
                        Vector2::new(f.normalized[0], f.normalized[1]),
                    )
                })
            })
            .collect();
        let Some((rc, inliers)) =
            relative_rotation(&pairs, angle, 3.0 * opts.sigma_n, fa.stamp_ns as u64)
        else {
            continue;
        };
        if inliers < 12 {
            continue;
        }
        turns.push(CameraTurn {
            from_ns: fa.stamp_ns,
            to_ns: fb.stamp_ns,
            axis_c: UnitQuaternion::from_matrix(&rc).scaled_axis(),
        });
    }
    // The offset: a coarse grid, then a finer one round its best.
    let mut best: Option<Fit> = None;
    let consider = |offset: f64, best: &mut Option<Fit>| {
        if let Some(f) = fit(imu, &turns, offset, opts.min_angle_rad, prior) {
            if best
                .as_ref()
                .is_none_or(|b| f.residual_rad < b.residual_rad)
            {
                *best = Some(f);
            }
        }
    };
    let range = opts.time_offset_range_s.max(0.0);
    let coarse = 0.005;
    let steps = (range / coarse).round() as i64;
    for k in -steps..=steps {
        consider(k as f64 * coarse, &mut best);
    }
    if range > 0.0 {
        let centre = best.as_ref().map_or(0.0, |b| b.offset_s);
        for k in -5..=5 {
            consider(centre + k as f64 * 0.001, &mut best);
        }
    }
    let best = best?;
    Some(HandEye {
        body_from_camera: best.rotation,
        pairs: best.pairs,
        residual_rad: best.residual_rad,
        unresolved_axis: best.unresolved_axis,
        time_offset_s: best.offset_s,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    #[test]
    fn axes_about_one_axis_leave_the_turn_about_it_to_the_prior() {
        let truth = exp(&Vector3::new(0.3, -1.1, 0.7));
        let prior = truth * exp(&Vector3::new(0.1, 0.12, -0.08));
        let mut s = 3u64;
        let mut u = || (splitmix(&mut s) >> 11) as f64 / (1u64 << 53) as f64 - 0.5;
        // Both axes of a pair are estimates, each with its own noise.
        let mut noisy = |ac: Vector3<f64>| {
            let nb = Vector3::new(u(), u(), u()) * 2e-3;
            let nc = Vector3::new(u(), u(), u()) * 2e-3;
            (truth * ac + nb, ac + nc)
        };
        // Spread axes: the rotation itself, whatever the prior.
        let spread: Vec<_> = (0..20)
            .map(|i| {
                let a = i as f64;
                noisy(Vector3::new(a.sin(), (2.0 * a).cos(), (0.7 * a).sin()) * 0.2)
            })
            .collect();
        let (q, axis) = wahba(&spread, &prior).expect("solved");
        assert!(q.angle_to(&truth) < 0.2f64.to_radians() && axis.is_none());
        // One axis, turns of either sign: the axis is mapped, the prior
        // kept about it.
        let ac_axis = Vector3::new(0.2, 0.9, -0.1).normalize();
        let single: Vec<_> = (0..20)
            .map(|i| {
                let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
                noisy(ac_axis * (0.1 + 0.01 * i as f64) * sign)
            })
            .collect();
        let (q, axis) = wahba(&single, &prior).expect("solved");
        let ab_axis = truth * ac_axis;
        let axis = axis.expect("flagged unresolved");
        assert!(axis.cross(&ab_axis).norm() < 0.01);
        assert!((q * ac_axis).angle(&ab_axis) < 0.01);
        // Nearest the prior: what is left is a turn about the axis.
        let left = (q * truth.inverse()).scaled_axis();
        assert!(left.cross(&ab_axis).norm() < 0.01);
        assert!(q.angle_to(&prior) <= truth.angle_to(&prior));
    }

    #[test]
    fn essential_matrix_gives_the_camera_rotation() {
        // Points in front of camera i; camera j = rotated and moved.
        let r = exp(&Vector3::new(0.1, -0.2, 0.05));
        let t = Translation3::new(0.3, 0.05, -0.1);
        let mut pairs = Vec::new();
        let mut s = 7u64;
        for _ in 0..60 {
            let u = |s: &mut u64| (splitmix(s) >> 11) as f64 / (1u64 << 53) as f64;
            let p = Vector3::new(
                4.0 * u(&mut s) - 2.0,
                3.0 * u(&mut s) - 1.5,
                3.0 + 5.0 * u(&mut s),
            );
            let q = r * p + t.vector;
            pairs.push((
                Vector2::new(p.x / p.z, p.y / p.z),
                Vector2::new(q.x / q.z, q.y / q.z),
            ));
        }
        let (rc, n) = relative_rotation(&pairs, r.angle(), 1e-3, 1).expect("rotation");
        assert_eq!(n, 60);
        let err = UnitQuaternion::from_matrix(&rc).angle_to(&r);
        assert!(err < 1e-6, "{err}");
    }
}
