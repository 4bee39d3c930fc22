//! Absolute and relative trajectory error, as `evo_ape` and `evo_rpe`
//! compute them.
//!
//! Both take *associated* trajectories: `reference[i]` and `estimate[i]` are
//! the same instant (see [`Associated`]). The reference is the ground truth,
//! the first file given to evo (`evo_ape tum REF EST`). The alignment moves
//! the estimate onto the reference.

use crate::align::{AlignError, Alignment, Similarity};
use crate::associate::associate;
use crate::consistency::rotation_angle_rad;
use crate::stats::ErrorStats;
use isfm_dataset::tum::StampedPose;
use nalgebra::{Isometry3, Vector3};
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// Why a trajectory metric could not be computed.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum EvalError {
    /// No pair of stamps within the tolerance.
    #[error("no matching timestamps within {max_diff_s} s (offset {offset_s} s)")]
    NoMatches {
        /// The tolerance used.
        max_diff_s: f64,
        /// The offset used.
        offset_s: f64,
    },
    /// The two trajectories are not associated (their lengths differ).
    #[error("trajectories must be associated pose by pose ({0} vs {1} poses)")]
    LengthMismatch(usize, usize),
    /// The alignment failed.
    #[error("alignment failed: {0}")]
    Align(#[from] AlignError),
    /// The RPE delta produced no pose pair (or is zero).
    #[error("RPE delta {0} produced no pose pairs")]
    NoRpePairs(String),
    /// An error was not finite (a NaN or infinite pose in the input).
    #[error("a pose error is not finite")]
    NonFinite,
}

/// Two trajectories reduced to their time-associated poses, as evo's
/// `associate_trajectories` returns them.
#[derive(Clone, Debug, PartialEq)]
pub struct Associated {
    /// Reference poses, one per pair.
    pub reference: Vec<StampedPose>,
    /// Estimated poses, one per pair.
    pub estimate: Vec<StampedPose>,
    /// `(reference index, estimate index)` into the inputs.
    pub pairs: Vec<(usize, usize)>,
}

impl Associated {
    /// Associates `estimate` (stamps shifted by `offset_s`) with
    /// `reference` within `max_diff_s` (evo's default is 0.01 s).
    pub fn new(
        reference: &[StampedPose],
        estimate: &[StampedPose],
        max_diff_s: f64,
        offset_s: f64,
    ) -> Result<Associated, EvalError> {
        let pairs = associate(reference, estimate, max_diff_s, offset_s);
        if pairs.is_empty() {
            return Err(EvalError::NoMatches {
                max_diff_s,
                offset_s,
            });
        }
        Ok(Associated {
            reference: pairs.iter().map(|&(r, _)| reference[r]).collect(),
            estimate: pairs.iter().map(|&(_, e)| estimate[e]).collect(),
            pairs,
        })
    }
}

/// Absolute trajectory error.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct AteResult {
    /// Pose pairs compared.
    pub pairs: usize,
    /// The alignment asked for.
    pub alignment: Alignment,
    /// The transform applied to the estimate (its `scale` is the Sim(3)
    /// scale correction, 1 otherwise).
    pub transform: Similarity,
    /// Position error `|p_est − p_ref|` after alignment, m (`evo_ape`'s
    /// default `trans_part`).
    pub translation_m: ErrorStats,
    /// Orientation error, the angle of `R_estᵀ R_ref` after alignment,
    /// degrees (`evo_ape -r angle_deg`).
    pub rotation_deg: ErrorStats,
    /// Per-pair position errors, m.
    #[serde(skip)]
    pub errors_m: Vec<f64>,
    /// The estimate after alignment.
    #[serde(skip)]
    pub aligned: Vec<StampedPose>,
}

fn check_paired(reference: &[StampedPose], estimate: &[StampedPose]) -> Result<(), EvalError> {
    if reference.len() != estimate.len() {
        return Err(EvalError::LengthMismatch(reference.len(), estimate.len()));
    }
    Ok(())
}

fn positions(t: &[StampedPose]) -> Vec<Vector3<f64>> {
    t.iter()
        .map(|p| p.world_from_body.translation.vector)
        .collect()
}

/// The estimate moved by `alignment` onto the reference, and the transform.
pub fn align_trajectory(
    reference: &[StampedPose],
    estimate: &[StampedPose],
    alignment: Alignment,
) -> Result<(Similarity, Vec<StampedPose>), EvalError> {
    check_paired(reference, estimate)?;
    let sim = alignment.compute(&positions(estimate), &positions(reference))?;
    let aligned = estimate
        .iter()
        .map(|p| StampedPose {
            stamp_ns: p.stamp_ns,
            world_from_body: sim.transform_pose(&p.world_from_body),
        })
        .collect();
    Ok((sim, aligned))
}

/// The ATE of the associated `estimate` against `reference` after
/// `alignment`: `evo_ape tum REF EST [-a] [-s]`.
pub fn ate(
    reference: &[StampedPose],
    estimate: &[StampedPose],
    alignment: Alignment,
) -> Result<AteResult, EvalError> {
    let (transform, aligned) = align_trajectory(reference, estimate, alignment)?;
    let errors_m: Vec<f64> = reference
        .iter()
        .zip(&aligned)
        .map(|(r, e)| {
            (e.world_from_body.translation.vector - r.world_from_body.translation.vector).norm()
        })
        .collect();
    let rot: Vec<f64> = reference
        .iter()
        .zip(&aligned)
        .map(|(r, e)| {
            rotation_angle_rad(&(e.world_from_body.rotation.inverse() * r.world_from_body.rotation))
                .to_degrees()
        })
        .collect();
    Ok(AteResult {
        pairs: reference.len(),
        alignment,
        transform,
        translation_m: ErrorStats::from_errors(&errors_m).ok_or(EvalError::NonFinite)?,
        rotation_deg: ErrorStats::from_errors(&rot).ok_or(EvalError::NonFinite)?,
        errors_m,
        aligned,
    })
}

/// The spacing of the pose pairs of the RPE.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RpeDelta {
    /// Every `n`-th pose (evo's `--delta n --delta_unit f`, default 1).
    Frames(usize),
    /// Poses about this path length apart along the estimate (evo's
    /// `--delta d --delta_unit m`).
    Meters(f64),
}

impl std::fmt::Display for RpeDelta {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            RpeDelta::Frames(n) => write!(f, "{n} frame(s)"),
            RpeDelta::Meters(m) => write!(f, "{m} m"),
        }
    }
}

/// evo's consecutive (not `--all_pairs`) pose pairs, chosen on `poses`.
fn rpe_pairs(poses: &[Isometry3<f64>], delta: RpeDelta) -> Vec<(usize, usize)> {
    let ids: Vec<usize> = match delta {
        // filter_pairs_by_index: 0, n, 2n, … and their neighbours.
        RpeDelta::Frames(0) => Vec::new(),
        RpeDelta::Frames(n) => (0..poses.len()).step_by(n).collect(),
        // filter_pairs_by_path (evo 1.38): the first pose, then a pose each
        // time the path since the last kept one reaches the delta. (Older
        // evo releases did not keep the first pose.)
        RpeDelta::Meters(d) => {
            let mut ids = vec![0];
            let mut path = 0.0;
            for i in 1..poses.len() {
                path += (poses[i].translation.vector - poses[i - 1].translation.vector).norm();
                if path >= d {
                    ids.push(i);
                    path = 0.0;
                }
            }
            ids
        }
    };
    ids.windows(2).map(|w| (w[0], w[1])).collect()
}

/// Relative pose error.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct RpeResult {
    /// Relative-pose pairs compared.
    pub pairs: usize,
    /// Their spacing.
    pub delta: RpeDelta,
    /// The alignment applied before (it changes the RPE only through the
    /// scale, or the pair selection of a metric delta).
    pub alignment: Alignment,
    /// Translation of `E = (Q_i⁻¹Q_j)⁻¹ (P_i⁻¹P_j)`, m (`evo_rpe`'s default
    /// `trans_part`).
    pub translation_m: ErrorStats,
    /// Rotation angle of `E`, degrees (`evo_rpe -r angle_deg`).
    pub rotation_deg: ErrorStats,
}

/// The RPE of the associated `estimate` against `reference`:
/// `evo_rpe tum REF EST [-a] [-s] [--delta …]`, consecutive pairs chosen on
/// the (aligned) estimate as evo does by default.
pub fn rpe(
    reference: &[StampedPose],
    estimate: &[StampedPose],
    delta: RpeDelta,
    alignment: Alignment,
) -> Result<RpeResult, EvalError> {
    let (_, aligned) = align_trajectory(reference, estimate, alignment)?;
    let est: Vec<Isometry3<f64>> = aligned.iter().map(|p| p.world_from_body).collect();
    let pairs = rpe_pairs(&est, delta);
    if pairs.is_empty() {
        return Err(EvalError::NoRpePairs(delta.to_string()));
    }
    let (mut trans, mut rot) = (
        Vec::with_capacity(pairs.len()),
        Vec::with_capacity(pairs.len()),
    );
    for &(i, j) in &pairs {
        let q_rel = reference[i].world_from_body.inverse() * reference[j].world_from_body;
        let p_rel = est[i].inverse() * est[j];
        let e = q_rel.inverse() * p_rel;
        trans.push(e.translation.vector.norm());
        rot.push(rotation_angle_rad(&e.rotation).to_degrees());
    }
    Ok(RpeResult {
        pairs: pairs.len(),
        delta,
        alignment,
        translation_m: ErrorStats::from_errors(&trans).ok_or(EvalError::NonFinite)?,
        rotation_deg: ErrorStats::from_errors(&rot).ok_or(EvalError::NonFinite)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion};

    fn wiggly(n: usize) -> Vec<StampedPose> {
        (0..n)
            .map(|i| {
                let t = i as f64 * 0.05;
                StampedPose {
                    stamp_ns: (i as i64) * 50_000_000,
                    world_from_body: Isometry3::from_parts(
                        Translation3::new(3.0 * t.cos(), 2.0 * (0.7 * t).sin(), 0.3 * t),
                        UnitQuaternion::from_euler_angles(0.1 * t.sin(), 0.2 * t.cos(), t),
                    ),
                }
            })
            .collect()
    }

    fn moved(traj: &[StampedPose], sim: &Similarity) -> Vec<StampedPose> {
        traj.iter()
            .map(|p| StampedPose {
                stamp_ns: p.stamp_ns,
                world_from_body: sim.transform_pose(&p.world_from_body),
            })
            .collect()
    }

    #[test]
    fn ate_of_a_rigidly_moved_copy_is_zero_after_se3_alignment() {
        let gt = wiggly(200);
        let sim = Similarity {
            rotation: UnitQuaternion::from_euler_angles(0.5, -0.4, 1.0),
            translation: Vector3::new(10.0, -3.0, 2.0),
            scale: 1.0,
        };
        let est = moved(&gt, &sim);
        let r = ate(&gt, &est, Alignment::Se3).unwrap();
        assert!(r.translation_m.max < 1e-10, "{:?}", r.translation_m);
        assert!(r.rotation_deg.max < 1e-9, "{:?}", r.rotation_deg);
        // Unaligned, the error is the displacement.
        assert!(ate(&gt, &est, Alignment::None).unwrap().translation_m.min > 1.0);
        // RPE does not see a rigid motion of the whole trajectory at all.
        let r = rpe(&gt, &est, RpeDelta::Frames(1), Alignment::None).unwrap();
        assert_eq!(r.pairs, 199);
        assert!(r.translation_m.max < 1e-10 && r.rotation_deg.max < 1e-9);
    }

    #[test]
    fn sim3_recovers_scale_and_posyaw_does_not_remove_tilt() {
        let gt = wiggly(200);
        let est = moved(
            &gt,
            &Similarity {
                rotation: UnitQuaternion::from_euler_angles(0.0, 0.0, -2.0),
                translation: Vector3::new(1.0, 1.0, 1.0),
                scale: 0.5,
            },
        );
        let r = ate(&gt, &est, Alignment::Sim3).unwrap();
        assert!((r.transform.scale - 2.0).abs() < 1e-12);
        assert!(r.translation_m.max < 1e-10);

        let yawed = Similarity {
            rotation: UnitQuaternion::from_euler_angles(0.0, 0.0, 2.0),
            translation: Vector3::new(1.0, -1.0, 0.5),
            scale: 1.0,
        };
        let r = ate(&gt, &moved(&gt, &yawed), Alignment::PosYaw).unwrap();
        assert!(r.translation_m.max < 1e-10 && r.rotation_deg.max < 1e-9);
        let tilted = Similarity {
            rotation: UnitQuaternion::from_euler_angles(0.05, 0.0, 2.0),
            ..yawed
        };
        let est = moved(&gt, &tilted);
        let r = ate(&gt, &est, Alignment::PosYaw).unwrap();
        // The 0.05 rad roll stays in every orientation error.
        assert!((r.rotation_deg.min - 0.05_f64.to_degrees()).abs() < 0.05);
        assert!(ate(&gt, &est, Alignment::Se3).unwrap().rotation_deg.max < 1e-9);
    }

    #[test]
    fn rpe_pairs_follow_evo() {
        let poses: Vec<Isometry3<f64>> = (0..7)
            .map(|i| Isometry3::translation(i as f64 * 0.4, 0.0, 0.0))
            .collect();
        assert_eq!(
            rpe_pairs(&poses, RpeDelta::Frames(2)),
            vec![(0, 2), (2, 4), (4, 6)]
        );
        assert_eq!(rpe_pairs(&poses, RpeDelta::Frames(3)), vec![(0, 3), (3, 6)]);
        // Path 0.4 per step: 0, then 3 (1.2 m), then 6 (another 1.2 m).
        assert_eq!(
            rpe_pairs(&poses, RpeDelta::Meters(1.0)),
            vec![(0, 3), (3, 6)]
        );
        assert!(rpe_pairs(&poses, RpeDelta::Frames(0)).is_empty());
    }

    #[test]
    fn association_failure_is_an_error() {
        let a = wiggly(3);
        let mut b = wiggly(3);
        for p in &mut b {
            p.stamp_ns += 1_000_000_000;
        }
        assert!(matches!(
            Associated::new(&a, &b, 0.01, 0.0),
            Err(EvalError::NoMatches { .. })
        ));
        assert_eq!(Associated::new(&a, &b, 0.01, -1.0).unwrap().pairs.len(), 3);
    }
}
