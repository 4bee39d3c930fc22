//! Measures of a tracker's output: how long tracks live, what share of a
//! frame's features reach the next, how far tracks slide over the scene,
//! how far stereo matches lie from their epipolar lines.
//!
//! These are what the side-by-side comparison (`examples/compare.rs`) and
//! the real-image tests report, so both measure the same thing.

use isfm_proto::FeatureFrame;
use std::collections::{HashMap, HashSet};

/// How a sequence of feature frames behaves as tracks.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TrackQuality {
    /// Frames measured.
    pub frames: usize,
    /// Mean features per frame.
    pub mean_features: f64,
    /// Fewest features in a frame (after the first).
    pub min_features: usize,
    /// Median over consecutive frame pairs of the share of the first
    /// frame's features whose track id is in the second.
    pub median_survival: f64,
    /// The lowest such share.
    pub min_survival: f64,
    /// Mean over tracks of the frames each was seen in (a track still alive
    /// at the end counts with the frames it had).
    pub mean_track_length: f64,
    /// Distinct track ids.
    pub tracks: usize,
}

/// Median of `v` (NaN when empty); sorts `v`.
pub fn median(v: &mut [f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Survival, track length and feature counts of `frames` (in time order).
pub fn track_quality(frames: &[FeatureFrame]) -> TrackQuality {
    let mut survival = Vec::with_capacity(frames.len());
    for w in frames.windows(2) {
        if w[0].features.is_empty() {
            continue;
        }
        let next: HashSet<u64> = w[1].features.iter().map(|f| f.track_id).collect();
        let alive = w[0]
            .features
            .iter()
            .filter(|f| next.contains(&f.track_id))
            .count();
        survival.push(alive as f64 / w[0].features.len() as f64);
    }
    let mut length: HashMap<u64, usize> = HashMap::new();
    for f in frames.iter().flat_map(|fr| fr.features.iter()) {
        *length.entry(f.track_id).or_insert(0) += 1;
    }
    let total: usize = frames.iter().map(|f| f.features.len()).sum();
    let min_survival = survival.iter().copied().fold(f64::NAN, f64::min);
    TrackQuality {
        frames: frames.len(),
        mean_features: if frames.is_empty() {
            0.0
        } else {
            total as f64 / frames.len() as f64
        },
        min_features: frames
            .iter()
            .skip(1)
            .map(|f| f.features.len())
            .min()
            .unwrap_or(0),
        median_survival: median(&mut survival),
        min_survival,
        mean_track_length: if length.is_empty() {
            0.0
        } else {
            length.values().sum::<usize>() as f64 / length.len() as f64
        },
        tracks: length.len(),
    }
}

/// An affine map `p' = A p + t`, row-major `[a, b, c, d, e, f]` for
/// `u' = a u + b v + c`, `v' = d u + e v + f`.
pub type Affine = [f64; 6];

/// Applies an affine map.
pub fn apply(m: &Affine, p: [f64; 2]) -> [f64; 2] {
    [
        m[0] * p[0] + m[1] * p[1] + m[2],
        m[3] * p[0] + m[4] * p[1] + m[5],
    ]
}

fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> Option<[f64; 3]> {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    if d.abs() < 1e-12 {
        return None;
    }
    let mut x = [0.0; 3];
    for (c, xc) in x.iter_mut().enumerate() {
        let mut m = a;
        for r in 0..3 {
            m[r][c] = b[r];
        }
        *xc = det(m) / d;
    }
    Some(x)
}

/// Least-squares `to ≈ A from + t` over point pairs; `None` with fewer
/// than 3 pairs or collinear ones.
pub fn fit_affine(pairs: &[([f64; 2], [f64; 2])]) -> Option<Affine> {
    if pairs.len() < 3 {
        return None;
    }
    // Centred for conditioning: pixel coordinates are in the hundreds.
    let n = pairs.len() as f64;
    let (mut mu, mut mv) = (0.0, 0.0);
    for (p, _) in pairs {
        mu += p[0] / n;
        mv += p[1] / n;
    }
    let mut ata = [[0.0; 3]; 3];
    let (mut bu, mut bv) = ([0.0; 3], [0.0; 3]);
    for (p, q) in pairs {
        let r = [p[0] - mu, p[1] - mv, 1.0];
        for i in 0..3 {
            for j in 0..3 {
                ata[i][j] += r[i] * r[j];
            }
            bu[i] += r[i] * q[0];
            bv[i] += r[i] * q[1];
        }
    }
    let x = solve3(ata, bu)?;
    let y = solve3(ata, bv)?;
    Some([
        x[0],
        x[1],
        x[2] - x[0] * mu - x[1] * mv,
        y[0],
        y[1],
        y[2] - y[0] * mu - y[1] * mv,
    ])
}

/// Per observation after a track's first, the distance of its pixel from
/// where the image's common affine motion since the track's first frame
/// puts it: the drift of a track over the scene once the camera's own
/// (small) motion is taken out. Each motion is fitted on all tracks common
/// to both frames, so this suits a camera that barely moves (a standing
/// vehicle), not a moving one, where depth makes the image motion
/// non-affine.
pub fn drift_after_image_motion(frames: &[FeatureFrame]) -> Vec<f64> {
    let pixels: Vec<HashMap<u64, [f64; 2]>> = frames
        .iter()
        .map(|f| f.features.iter().map(|x| (x.track_id, x.pixel)).collect())
        .collect();
    let mut first: HashMap<u64, usize> = HashMap::new();
    let mut motions: HashMap<(usize, usize), Option<Affine>> = HashMap::new();
    let mut out = Vec::new();
    for (k, fr) in frames.iter().enumerate() {
        for f in &fr.features {
            let j = *first.entry(f.track_id).or_insert(k);
            if j == k {
                continue;
            }
            let m = *motions.entry((j, k)).or_insert_with(|| {
                let pairs: Vec<_> = pixels[j]
                    .iter()
                    .filter_map(|(id, p)| pixels[k].get(id).map(|q| (*p, *q)))
                    .collect();
                fit_affine(&pairs)
            });
            let (Some(m), Some(p0)) = (m, pixels[j].get(&f.track_id)) else {
                continue;
            };
            let pred = apply(&m, *p0);
            out.push(((f.pixel[0] - pred[0]).powi(2) + (f.pixel[1] - pred[1]).powi(2)).sqrt());
        }
    }
    out
}

/// Root mean square of `v` (NaN when empty).
pub fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use isfm_proto::Feature;

    fn frame(ids: &[u64], shift: f64) -> FeatureFrame {
        FeatureFrame {
            stamp_ns: 0,
            camera: 0,
            features: ids
                .iter()
                .map(|&id| Feature {
                    track_id: id,
                    pixel: [
                        10.0 * id as f64 + shift,
                        (id * id) as f64 * 3.0 % 97.0 + shift,
                    ],
                    normalized: [0.0, 0.0],
                })
                .collect(),
        }
    }

    #[test]
    fn survival_and_length_count_ids_across_frames() {
        let frames = [
            frame(&[1, 2, 3, 4], 0.0),
            frame(&[1, 2, 3, 5], 0.0),
            frame(&[1, 2, 6, 7], 0.0),
        ];
        let q = track_quality(&frames);
        assert_eq!(q.frames, 3);
        assert_eq!(q.tracks, 7);
        // 3/4 then 2/4.
        assert!((q.median_survival - 0.625).abs() < 1e-12);
        assert!((q.min_survival - 0.5).abs() < 1e-12);
        // 1, 2: 3 frames; 3: 2; 4, 5, 6, 7: 1.
        assert!((q.mean_track_length - 12.0 / 7.0).abs() < 1e-12);
        assert_eq!(q.min_features, 4);
    }

    #[test]
    fn a_common_shift_is_no_drift() {
        let ids: Vec<u64> = (1..20).collect();
        let frames: Vec<_> = (0..5).map(|k| frame(&ids, 0.7 * k as f64)).collect();
        let d = drift_after_image_motion(&frames);
        assert_eq!(d.len(), 19 * 4);
        assert!(rms(&d) < 1e-9, "{}", rms(&d));
        let mut slid = frames.clone();
        slid[4].features[0].pixel[0] += 2.0;
        assert!(rms(&drift_after_image_motion(&slid)) > 0.1);
    }
}
