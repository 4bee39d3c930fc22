//! The KLT tracker on a real image moved by a known camera rotation
//! (issue 5, item 3): every frame is the first EuRoC image warped by the
//! homography `H = K R K⁻¹` of a camera turning back and forth, so the
//! true position of every tracked point is known. A textured patch pasted
//! into every frame, sliding the other way, plays an independently moving
//! object: KLT follows it happily, and the geometric check must reject it.

mod common;

use isfm_proto::{CameraIntrinsics, Distortion, FeatureFrame};
use isfm_tracker::offline::gray_view;
use isfm_tracker::{ImageInput, KltConfig, KltTracker, Tracker};
use opencv::core::{Mat, Rect, Scalar, Size};
use opencv::imgproc;
use opencv::prelude::*;
use std::collections::HashMap;

type M3 = [[f64; 3]; 3];

fn mul(a: &M3, b: &M3) -> M3 {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

fn inverse(m: &M3) -> M3 {
    let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
    let mut inv = [[0.0; 3]; 3];
    for (i, row) in inv.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            // Cofactor of (j, i), with cyclic indices for the sign.
            let (a, b) = ((j + 1) % 3, (j + 2) % 3);
            let (c, d) = ((i + 1) % 3, (i + 2) % 3);
            *v = (m[a][c] * m[b][d] - m[a][d] * m[b][c]) / det;
        }
    }
    inv
}

fn apply(h: &M3, p: [f64; 2]) -> [f64; 2] {
    let w = h[2][0] * p[0] + h[2][1] * p[1] + h[2][2];
    [
        (h[0][0] * p[0] + h[0][1] * p[1] + h[0][2]) / w,
        (h[1][0] * p[0] + h[1][1] * p[1] + h[1][2]) / w,
    ]
}

/// Rotation by `angle` rad about the unit `axis` (Rodrigues).
fn rotation(axis: [f64; 3], angle: f64) -> M3 {
    let [x, y, z] = axis;
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    [
        [c + x * x * t, x * y * t - z * s, x * z * t + y * s],
        [y * x * t + z * s, c + y * y * t, y * z * t - x * s],
        [z * x * t - y * s, z * y * t + x * s, c + z * z * t],
    ]
}

const FRAMES: usize = 30;
/// Output size and where it sits in the source image: the margin keeps
/// every warped frame inside the real image (no black borders to track).
const OUT_W: i32 = 600;
const OUT_H: i32 = 380;
const OFFSET: [f64; 2] = [76.0, 50.0];
/// Half-amplitude of the back-and-forth turn (about 32 px at the centre,
/// up to 6.7 px between frames).
const AMPLITUDE_DEG: f64 = 4.0;
/// The pasted patch: size, start and slide per frame (output pixels).
const PATCH: i32 = 48;
const PATCH_START: [i32; 2] = [120, 150];
const PATCH_STEP: [i32; 2] = [4, 3];

struct Sequence {
    frames: Vec<FeatureFrame>,
    /// Source-to-output homography of each frame.
    warps: Vec<M3>,
    tracker: KltTracker,
}

fn patch_rect(k: usize) -> Rect {
    Rect::new(
        PATCH_START[0] + PATCH_STEP[0] * k as i32,
        PATCH_START[1] + PATCH_STEP[1] * k as i32,
        PATCH,
        PATCH,
    )
}

fn run(test: &str, with_patch: bool) -> Option<Sequence> {
    let ds = common::micro_dataset(test)?;
    let k0 = ds.camera(0).expect("cam0").intrinsics;
    let (_, src) = common::load_images(&ds, 0).swap_remove(0);
    let kmat: M3 = [[k0.fx, 0.0, k0.cx], [0.0, k0.fy, k0.cy], [0.0, 0.0, 1.0]];
    let crop: M3 = [
        [1.0, 0.0, -OFFSET[0]],
        [0.0, 1.0, -OFFSET[1]],
        [0.0, 0.0, 1.0],
    ];
    // The tracker sees an ideal pinhole camera: the warp moves raw pixels.
    let intrinsics = CameraIntrinsics {
        width: OUT_W as u32,
        height: OUT_H as u32,
        fx: k0.fx,
        fy: k0.fy,
        cx: k0.cx - OFFSET[0],
        cy: k0.cy - OFFSET[1],
        distortion: Distortion::None,
    };
    let n = (0.2f64 * 0.2 + 1.0 + 0.3 * 0.3).sqrt();
    let axis = [0.2 / n, 1.0 / n, 0.3 / n];
    // Texture for the patch: the checkerboard on the right wall.
    let patch = src
        .roi(Rect::new(620, 180, PATCH, PATCH))
        .expect("patch inside the image")
        .try_clone()
        .expect("patch copy");

    let mut tracker = KltTracker::new(0, intrinsics, KltConfig::default()).expect("tracker");
    let mut frames = Vec::new();
    let mut warps = Vec::new();
    for k in 0..FRAMES {
        let angle = AMPLITUDE_DEG.to_radians()
            * (2.0 * std::f64::consts::PI * k as f64 / FRAMES as f64).sin();
        let h = mul(
            &crop,
            &mul(&mul(&kmat, &rotation(axis, angle)), &inverse(&kmat)),
        );
        let hm = Mat::from_slice_2d(&h).expect("3×3");
        let mut img = Mat::default();
        imgproc::warp_perspective(
            &src,
            &mut img,
            &hm,
            Size::new(OUT_W, OUT_H),
            imgproc::INTER_LINEAR,
            opencv::core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )
        .expect("warp");
        if with_patch {
            let mut roi = img.roi_mut(patch_rect(k)).expect("patch inside the frame");
            patch.copy_to(&mut roi).expect("paste");
        }
        let input = ImageInput {
            stamp_ns: k as i64 * 50_000_000,
            camera: 0,
            image: gray_view(&img),
        };
        frames.push(tracker.track(&input).expect("tracks"));
        warps.push(h);
    }
    Some(Sequence {
        frames,
        warps,
        tracker,
    })
}

/// Per observation after a track's first: (error against the true warp,
/// whether the track started on the patch).
fn errors(seq: &Sequence) -> Vec<(f64, bool)> {
    let mut first: HashMap<u64, (usize, [f64; 2])> = HashMap::new();
    let mut out = Vec::new();
    for (k, fr) in seq.frames.iter().enumerate() {
        for f in &fr.features {
            let (j, p0) = *first.entry(f.track_id).or_insert((k, f.pixel));
            if j == k {
                continue;
            }
            let truth = apply(&mul(&seq.warps[k], &inverse(&seq.warps[j])), p0);
            let e = ((f.pixel[0] - truth[0]).powi(2) + (f.pixel[1] - truth[1]).powi(2)).sqrt();
            out.push((e, on_patch(j, p0)));
        }
    }
    out
}

fn on_patch(k: usize, p: [f64; 2]) -> bool {
    let r = patch_rect(k);
    p[0] >= r.x as f64 - 0.5
        && p[1] >= r.y as f64 - 0.5
        && p[0] <= (r.x + r.width) as f64 - 0.5
        && p[1] <= (r.y + r.height) as f64 - 0.5
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn tracks_follow_a_rotating_camera_to_subpixel_accuracy() {
    let Some(seq) = run("tracks_follow_a_rotating_camera", false) else {
        return;
    };
    let mut e: Vec<f64> = errors(&seq).into_iter().map(|(e, _)| e).collect();
    let n = e.len();
    let med = median(&mut e);
    let p95 = e[n * 95 / 100];
    let min_features = seq
        .frames
        .iter()
        .map(|f| f.features.len())
        .min()
        .unwrap_or(0);
    eprintln!(
        "rotation warp: median error {med:.3} px, p95 {p95:.3} px, max {:.3} px over {n} \
         observations; min {min_features} features per frame; {:?}",
        e[n - 1],
        seq.tracker.stats()
    );
    assert!(med < 0.3, "median error {med:.3} px");
    assert!(
        min_features >= 150,
        "only {min_features} features in a frame"
    );
}

#[test]
fn an_independently_moving_patch_is_rejected() {
    let Some(seq) = run("an_independently_moving_patch_is_rejected", true) else {
        return;
    };
    // Tracks started on the patch: they must be cut at the first frame
    // after they started, when their motion contradicts the scene's.
    let mut first: HashMap<u64, usize> = HashMap::new();
    let mut started_on_patch = 0usize;
    for (k, fr) in seq.frames.iter().enumerate() {
        for f in &fr.features {
            if let std::collections::hash_map::Entry::Vacant(e) = first.entry(f.track_id) {
                e.insert(k);
                if on_patch(k, f.pixel) {
                    started_on_patch += 1;
                }
            }
        }
    }
    let e = errors(&seq);
    let patch_kept = e.iter().filter(|(_, p)| *p).count();
    let gross = e.iter().filter(|(err, _)| *err > 2.0).count();
    let mut all: Vec<f64> = e.iter().map(|(err, _)| *err).collect();
    let med = median(&mut all);
    let stats = seq.tracker.stats();
    eprintln!(
        "patch: {started_on_patch} tracks started on it, {patch_kept} later observations of them \
         kept; {gross} of {} observations off by > 2 px; median error {med:.3} px; {stats:?}",
        e.len()
    );
    assert!(started_on_patch > 0, "the test injected no outliers");
    assert_eq!(patch_kept, 0, "tracks on the moving patch survived");
    assert_eq!(gross, 0, "gross errors got through");
    assert!(med < 0.3, "median error {med:.3} px");
}
