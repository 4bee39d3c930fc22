//! Least-squares affine image motion between two frames' tracks, to
//! separate the camera's own (small) motion from the tracks' drift.

use isfm_proto::FeatureFrame;
use std::collections::HashMap;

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

fn solve3(a: [[f64; 3]; 3], b: [f64; 3]) -> [f64; 3] {
    let det = |m: [[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    let mut x = [0.0; 3];
    for (c, xc) in x.iter_mut().enumerate() {
        let mut m = a;
        for r in 0..3 {
            m[r][c] = b[r];
        }
        *xc = det(m) / d;
    }
    x
}

/// Fits `to ≈ A from + t` over point pairs (at least 3, not collinear).
pub fn fit(pairs: &[([f64; 2], [f64; 2])]) -> Affine {
    // Centre for conditioning.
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
    let x = solve3(ata, bu);
    let y = solve3(ata, bv);
    [
        x[0],
        x[1],
        x[2] - x[0] * mu - x[1] * mv,
        y[0],
        y[1],
        y[2] - y[0] * mu - y[1] * mv,
    ]
}

/// Per track, its first frame index and pixel; per observation, the
/// distance of the pixel from where the image's affine motion since the
/// track's first frame puts it. Motions are fitted on all tracks common to
/// both frames.
pub fn residuals_after_image_motion(frames: &[FeatureFrame]) -> Vec<f64> {
    let pixels: Vec<HashMap<u64, [f64; 2]>> = frames
        .iter()
        .map(|f| f.features.iter().map(|x| (x.track_id, x.pixel)).collect())
        .collect();
    let mut first: HashMap<u64, usize> = HashMap::new();
    let mut motions: HashMap<(usize, usize), Affine> = HashMap::new();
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
                fit(&pairs)
            });
            let pred = apply(&m, pixels[j][&f.track_id]);
            out.push(((f.pixel[0] - pred[0]).powi(2) + (f.pixel[1] - pred[1]).powi(2)).sqrt());
        }
    }
    out
}
