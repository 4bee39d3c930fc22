//! Side by side: the isfm KLT tracker (its defaults, the configuration
//! before issue 23, and each remedy on its own) against the plain OpenCV
//! reference pipeline (`isfm_tracker::reference`), on the same frames of
//! both real datasets. Prints one table: features per frame, median
//! frame-to-frame survival, mean track length, drift after the camera's
//! own motion (micro set only: the MAV stands still), and the CPU time
//! per frame of decoding and of tracking on one OpenCV thread; then the
//! stereo matches of the micro set.
//!
//! ```sh
//! cargo run --release -p isfm-tracker --example compare [-- --only NAME]
//! ```
//!
//! `--only NAME` runs the variants whose name contains NAME;
//! `COMPARE_DATASET=micro` (or `handheld`) runs one dataset;
//! `COMPARE_STATS=1` prints each tracker's counters and the spread of its
//! survival.
//!
//! Data from `ISFM_DATA` (default `../shared/data` beside the repository);
//! a dataset that is absent is skipped with a message.

use isfm_dataset::Dataset;
use isfm_proto::{FeatureFrame, ImuSample};
use isfm_tracker::eval::{self, TrackQuality};
use isfm_tracker::offline::{decode_gray_scaled, GyroIntegrator};
use isfm_tracker::reference::{ReferenceConfig, ReferenceTracker};
use isfm_tracker::stereo::{stereo_quality, StereoKltTracker};
use isfm_tracker::{
    Detection, Equalize, GeometricCheck, GrayImage, ImageInput, KltConfig, KltTracker, Tracker,
};
use std::path::PathBuf;
use std::time::Duration;

fn data_dir() -> PathBuf {
    match std::env::var_os("ISFM_DATA") {
        Some(d) => PathBuf::from(d),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"),
    }
}

#[repr(C)]
struct Timespec {
    tv_sec: i64,
    tv_nsec: i64,
}

extern "C" {
    fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
}

/// CPU time of this process (`CLOCK_PROCESS_CPUTIME_ID`): the cost on one
/// core without the waits of a machine shared with other jobs. The process,
/// not the thread: the JPEG decoder hands its work to a thread of its own.
fn cpu_time() -> Duration {
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec of the C layout (64-bit
    // Linux), and clock_gettime writes nothing else.
    let rc = unsafe { clock_gettime(2, &mut ts) };
    if rc == 0 {
        Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
    } else {
        Duration::ZERO
    }
}

/// One image, decoded at full size and at the tracker's working size.
struct Image {
    stamp_ns: i64,
    full: (u32, u32, Vec<u8>),
    /// Decoded straight at 1/`factor` (JPEG DCT scaling) when the tracker
    /// works below full size; else a copy of `full`'s shape.
    reduced: Option<(u32, u32, Vec<u8>)>,
}

struct Sequence {
    name: &'static str,
    dataset: Dataset,
    images: Vec<Image>,
    imu: Vec<ImuSample>,
    decode_full_ms: f64,
    decode_reduced_ms: f64,
    still: bool,
}

fn load(name: &'static str, still: bool, cam: u8) -> Option<Sequence> {
    let dir = data_dir().join(name);
    let Ok(dataset) = Dataset::open(&dir) else {
        eprintln!("SKIPPED {name}: no data at {}", dir.display());
        return None;
    };
    let k = dataset.camera(cam)?.intrinsics;
    // Decoded at half size too when the image is wide enough that some
    // variant tracks it reduced.
    let factor = KltConfig {
        max_width_px: 800,
        ..KltConfig::default()
    }
    .reduction_for(k.width);
    let listing = dataset.read_images(cam).ok()?;
    let (mut full_ms, mut red_ms) = (Vec::new(), Vec::new());
    let mut images = Vec::new();
    for e in &listing.rows {
        let t0 = cpu_time();
        let Ok(full) = decode_gray_scaled(&e.path, 1) else {
            eprintln!("{}: not decodable, left out", e.path.display());
            continue;
        };
        let t1 = cpu_time();
        full_ms.push((t1 - t0).as_secs_f64() * 1e3);
        let reduced = if factor > 1 {
            let t2 = cpu_time();
            let r = decode_gray_scaled(&e.path, factor).ok();
            red_ms.push((cpu_time() - t2).as_secs_f64() * 1e3);
            r
        } else {
            None
        };
        images.push(Image {
            stamp_ns: e.stamp_ns,
            full,
            reduced,
        });
    }
    let imu = dataset.read_imu().map(|l| l.rows).unwrap_or_default();
    let decode_full_ms = eval::median(&mut full_ms);
    let decode_reduced_ms = if red_ms.is_empty() {
        decode_full_ms
    } else {
        eval::median(&mut red_ms)
    };
    Some(Sequence {
        name,
        dataset,
        images,
        imu,
        decode_full_ms,
        decode_reduced_ms,
        still,
    })
}

/// A configuration to compare.
struct Variant {
    name: &'static str,
    /// `None`: the OpenCV reference.
    config: Option<KltConfig>,
    imu: bool,
}

/// The tracker's defaults before issue 23, spelled out so the comparison
/// keeps meaning as the defaults move.
fn before() -> KltConfig {
    KltConfig {
        equalize: Equalize::None,
        detection: Detection::Cells,
        max_width_px: 0,
        window_px: 15,
        pyramid_levels: 3,
        max_iterations: 30,
        min_distance_px: 20.0,
        fb_threshold_px: 0.5,
        ransac_threshold_px: 1.0,
        geometric_check: GeometricCheck::FundamentalAndHomography,
        detect_below_fraction: 1.0,
        fb_fine_only_px: 0.0,
        ..KltConfig::default()
    }
}

fn variants() -> Vec<Variant> {
    let b = before();
    let d = KltConfig::default();
    let v = |name, config: KltConfig, imu| Variant {
        name,
        config: Some(config),
        imu,
    };
    vec![
        Variant {
            name: "opencv reference",
            config: None,
            imu: false,
        },
        v("before (issue 23)", b.clone(), false),
        v(
            "before + clahe",
            KltConfig {
                equalize: Equalize::Clahe,
                ..b.clone()
            },
            false,
        ),
        v(
            "before + ranked corners",
            KltConfig {
                detection: Detection::Ranked,
                ..b.clone()
            },
            false,
        ),
        v("before + imu-aided", b.clone(), true),
        v(
            "before + fb 1.5 px",
            KltConfig {
                fb_threshold_px: 1.5,
                ..b.clone()
            },
            false,
        ),
        v(
            "before + fundamental only, 4 px",
            KltConfig {
                geometric_check: GeometricCheck::Fundamental,
                ransac_threshold_px: 4.0,
                ..b.clone()
            },
            false,
        ),
        v(
            "before + no geometric check",
            KltConfig {
                geometric_check: GeometricCheck::None,
                ..b.clone()
            },
            false,
        ),
        v(
            "before + half size > 800 px",
            KltConfig {
                max_width_px: 800,
                ..b.clone()
            },
            false,
        ),
        v(
            "before + window 21",
            KltConfig {
                window_px: 21,
                ..b.clone()
            },
            false,
        ),
        v(
            "before + 10 iterations",
            KltConfig {
                max_iterations: 10,
                ..b.clone()
            },
            false,
        ),
        v(
            "before + min distance 10 px",
            KltConfig {
                min_distance_px: 10.0,
                ..b.clone()
            },
            false,
        ),
        v(
            "before + detect below 90 %",
            KltConfig {
                detect_below_fraction: 0.9,
                ..b.clone()
            },
            false,
        ),
        v("defaults (no gyro)", d.clone(), false),
        v(
            "defaults + imu, full size",
            KltConfig {
                max_width_px: 0,
                ..d.clone()
            },
            true,
        ),
        v("defaults + imu-aided", d.clone(), true),
        v(
            "defaults + imu, min distance 20 px",
            KltConfig {
                min_distance_px: 20.0,
                ..d.clone()
            },
            true,
        ),
        v(
            "defaults + imu, border 10 px",
            KltConfig {
                border_px: 10,
                ..d.clone()
            },
            true,
        ),
        v(
            "defaults + imu, min distance 8 px",
            KltConfig {
                min_distance_px: 8.0,
                ..d.clone()
            },
            true,
        ),
        v(
            "defaults + imu, fb 1 px, ransac 2 px",
            KltConfig {
                fb_threshold_px: 1.0,
                ransac_threshold_px: 2.0,
                ..d.clone()
            },
            true,
        ),
        v(
            "defaults + imu, fundamental only",
            KltConfig {
                geometric_check: GeometricCheck::Fundamental,
                ..d.clone()
            },
            true,
        ),
        v(
            "defaults + imu + rotation check 10 px",
            KltConfig {
                rotation_check_px: 10.0,
                ..d.clone()
            },
            true,
        ),
        v(
            "defaults + imu + clahe",
            KltConfig {
                equalize: Equalize::Clahe,
                ..d.clone()
            },
            true,
        ),
        v(
            "defaults + imu + 30 iterations",
            KltConfig {
                max_iterations: 30,
                ..d.clone()
            },
            true,
        ),
        v(
            "defaults + imu, speed: window 15",
            KltConfig {
                window_px: 15,
                ..d.clone()
            },
            true,
        ),
        v(
            "defaults + imu, speed: window 17",
            KltConfig {
                window_px: 17,
                ..d.clone()
            },
            true,
        ),
        v(
            "defaults + imu, speed: epsilon 0.03 px",
            KltConfig {
                epsilon_px: 0.03,
                ..d.clone()
            },
            true,
        ),
        v(
            "defaults + imu, speed: whole pyramid back",
            KltConfig {
                fb_fine_only_px: 0.0,
                ..d.clone()
            },
            true,
        ),
        v(
            "defaults + imu, speed: 1 pyramid level",
            KltConfig {
                pyramid_levels: 1,
                ..d.clone()
            },
            true,
        ),
        v(
            "defaults + imu, speed: window 15, epsilon 0.03 px",
            KltConfig {
                window_px: 15,
                epsilon_px: 0.03,
                ..d.clone()
            },
            true,
        ),
        v(
            "defaults + imu + fb 3 px, no geometric check",
            KltConfig {
                fb_threshold_px: 3.0,
                geometric_check: GeometricCheck::None,
                ..d.clone()
            },
            true,
        ),
    ]
}

/// How far tracks are from one two-view geometry over a gap of `gap`
/// frames: per pair of frames `gap` apart, a fundamental matrix fitted by
/// least median of squares (robust to half the tracks being wrong) on the
/// tracks both share, and each track's distance from its epipolar line,
/// ideal pixels of the full image. Returns the share of distances above
/// 2 px and their 90th percentile: a stand-in for the tracks' accuracy
/// where there is no ground truth (wrong tracks are what a check must
/// catch; more surviving tracks are only better if this stays low).
fn epipolar_consistency(frames: &[FeatureFrame], fx: f64, gap: usize) -> (f64, f64) {
    use opencv::core::{Point2f, Vector};
    use opencv::prelude::*;
    let mut all = Vec::new();
    let mut k = 0;
    while k + gap < frames.len() {
        let later: std::collections::HashMap<u64, [f64; 2]> = frames[k + gap]
            .features
            .iter()
            .map(|f| (f.track_id, f.normalized))
            .collect();
        let (mut a, mut b) = (Vector::<Point2f>::new(), Vector::<Point2f>::new());
        for f in &frames[k].features {
            if let Some(n) = later.get(&f.track_id) {
                a.push(Point2f::new(
                    (fx * f.normalized[0]) as f32,
                    (fx * f.normalized[1]) as f32,
                ));
                b.push(Point2f::new((fx * n[0]) as f32, (fx * n[1]) as f32));
            }
        }
        k += gap;
        if a.len() < 15 {
            continue;
        }
        let mut mask = Vector::<u8>::new();
        let Ok(f) = opencv::calib3d::find_fundamental_mat(
            &a,
            &b,
            opencv::calib3d::FM_LMEDS,
            1.0,
            0.99,
            1000,
            &mut mask,
        ) else {
            continue;
        };
        if f.rows() != 3 || f.cols() != 3 {
            continue;
        }
        let m = |r: i32, c: i32| *f.at_2d::<f64>(r, c).unwrap_or(&f64::NAN);
        for i in 0..a.len() {
            let (Ok(p), Ok(q)) = (a.get(i), b.get(i)) else {
                continue;
            };
            let (x, y) = (p.x as f64, p.y as f64);
            let l = [
                m(0, 0) * x + m(0, 1) * y + m(0, 2),
                m(1, 0) * x + m(1, 1) * y + m(1, 2),
                m(2, 0) * x + m(2, 1) * y + m(2, 2),
            ];
            let d = (l[0] * q.x as f64 + l[1] * q.y as f64 + l[2]).abs() / l[0].hypot(l[1]);
            if d.is_finite() {
                all.push(d);
            }
        }
    }
    if all.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let over = all.iter().filter(|&&d| d > 2.0).count() as f64 / all.len() as f64;
    all.sort_by(f64::total_cmp);
    (over, all[(all.len() - 1) * 9 / 10])
}

struct Row {
    seq: &'static str,
    variant: &'static str,
    q: TrackQuality,
    drift: f64,
    /// Share of tracks more than 2 px off the two-view geometry 5 frames
    /// later, and the 90th percentile of that distance.
    consistency: (f64, f64),
    decode_ms: f64,
    track_ms: f64,
}

enum Subject {
    Klt(Box<KltTracker>),
    Reference(Box<ReferenceTracker>),
}

fn run(seq: &Sequence, variant: &Variant) -> Option<Row> {
    let sensor = seq.dataset.camera(0)?;
    let k = sensor.intrinsics;
    let (mut subject, reduced) = match &variant.config {
        Some(c) => {
            let t = KltTracker::new(0, k, c.clone())
                .ok()?
                .with_body_from_camera(sensor.body_from_camera.rotation);
            (Subject::Klt(Box::new(t)), c.reduction_for(k.width) > 1)
        }
        None => (
            Subject::Reference(Box::new(ReferenceTracker::new(
                0,
                k,
                ReferenceConfig::default(),
            ))),
            false,
        ),
    };
    let mut gyro = GyroIntegrator::new(&seq.imu);
    let mut frames: Vec<FeatureFrame> = Vec::with_capacity(seq.images.len());
    let mut ms = Vec::with_capacity(seq.images.len());
    let mut prev_stamp: Option<i64> = None;
    for im in &seq.images {
        let (w, h, px) = match (&im.reduced, reduced) {
            (Some(r), true) => r,
            _ => &im.full,
        };
        let input = ImageInput {
            stamp_ns: im.stamp_ns,
            camera: 0,
            image: Some(GrayImage {
                width: *w,
                height: *h,
                data: px,
            }),
        };
        let t0 = cpu_time();
        let out = match &mut subject {
            Subject::Klt(t) => {
                if let (true, Some(p)) = (variant.imu, prev_stamp) {
                    if let Some(r) = gyro.body_rotation(p, im.stamp_ns) {
                        t.predict_body_rotation(r);
                    }
                }
                t.track(&input)
            }
            Subject::Reference(t) => t.track(&input),
        };
        ms.push((cpu_time() - t0).as_secs_f64() * 1e3);
        prev_stamp = Some(im.stamp_ns);
        match out {
            Ok(f) => frames.push(f),
            Err(e) => eprintln!("{} / {}: frame not tracked: {e}", seq.name, variant.name),
        }
    }
    if let (Subject::Klt(t), true) = (&subject, std::env::var_os("COMPARE_STATS").is_some()) {
        eprintln!("{} / {}: {:?}", seq.name, variant.name, t.stats());
    }
    if std::env::var_os("COMPARE_STATS").is_some() {
        let mut len: std::collections::HashMap<u64, usize> = Default::default();
        for f in frames.iter().flat_map(|f| f.features.iter()) {
            *len.entry(f.track_id).or_default() += 1;
        }
        let n = len.len() as f64;
        let one = len.values().filter(|&&l| l == 1).count() as f64 / n;
        let three = len.values().filter(|&&l| l <= 3).count() as f64 / n;
        let mut surv: Vec<f64> = frames
            .windows(2)
            .map(|w| {
                let nx: std::collections::HashSet<u64> =
                    w[1].features.iter().map(|f| f.track_id).collect();
                w[0].features
                    .iter()
                    .filter(|f| nx.contains(&f.track_id))
                    .count() as f64
                    / w[0].features.len().max(1) as f64
            })
            .collect();
        surv.sort_by(f64::total_cmp);
        let pct = |p: f64| surv[((surv.len() - 1) as f64 * p) as usize];
        eprintln!(
            "{} / {}: len1 {one:.2} len<=3 {three:.2}; survival p10 {:.2} p25 {:.2} p50 {:.2} mean {:.3}",
            seq.name,
            variant.name,
            pct(0.1),
            pct(0.25),
            pct(0.5),
            surv.iter().sum::<f64>() / surv.len() as f64
        );
        // Survival from a track's first frame to its second, against that
        // of the tracks already seen twice or more.
        let (mut young, mut young_alive, mut old, mut old_alive) = (0usize, 0usize, 0usize, 0usize);
        let mut seen: std::collections::HashSet<u64> = Default::default();
        for w in frames.windows(2) {
            let nx: std::collections::HashSet<u64> =
                w[1].features.iter().map(|f| f.track_id).collect();
            for f in &w[0].features {
                let alive = nx.contains(&f.track_id) as usize;
                if seen.insert(f.track_id) {
                    young += 1;
                    young_alive += alive;
                } else {
                    old += 1;
                    old_alive += alive;
                }
            }
        }
        eprintln!(
            "{} / {}: survival of new tracks {:.3} ({young}), of older ones {:.3} ({old})",
            seq.name,
            variant.name,
            young_alive as f64 / young.max(1) as f64,
            old_alive as f64 / old.max(1) as f64,
        );
    }
    let drift = if seq.still {
        eval::rms(&eval::drift_after_image_motion(&frames))
    } else {
        f64::NAN
    };
    Some(Row {
        seq: seq.name,
        variant: variant.name,
        q: eval::track_quality(&frames),
        drift,
        consistency: epipolar_consistency(&frames, k.fx, 5),
        decode_ms: if reduced {
            seq.decode_reduced_ms
        } else {
            seq.decode_full_ms
        },
        track_ms: eval::median(&mut ms),
    })
}

fn main() {
    if let Err(e) = opencv::core::set_num_threads(1) {
        eprintln!("could not limit OpenCV to one thread: {e}");
    }
    let only: Option<String> = std::env::args().skip_while(|a| a != "--only").nth(1);
    let want =
        |name: &str| std::env::var("COMPARE_DATASET").map_or(true, |d| name.contains(d.as_str()));
    let seqs: Vec<Sequence> = [
        ("realsense-handheld-40s", false),
        ("euroc-v101-micro", true),
    ]
    .into_iter()
    .filter(|(n, _)| want(n))
    .filter_map(|(n, still)| load(n, still, 0))
    .collect();
    let mut rows = Vec::new();
    for seq in &seqs {
        for v in variants() {
            if only.as_deref().is_some_and(|o| !v.name.contains(o)) {
                continue;
            }
            if let Some(r) = run(seq, &v) {
                rows.push(r);
            }
        }
    }
    println!(
        "| dataset | tracker | features/frame (min) | median survival | mean track length | drift after turn, px RMS | off geometry > 2 px (p90, px) | decode ms | track ms | total ms |"
    );
    println!("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |");
    for r in &rows {
        println!(
            "| {} | {} | {:.0} ({}) | {:.3} | {:.1} | {} | {:.3} ({:.2}) | {:.2} | {:.2} | {:.2} |",
            r.seq,
            r.variant,
            r.q.mean_features,
            r.q.min_features,
            r.q.median_survival,
            r.q.mean_track_length,
            if r.drift.is_nan() {
                "–".to_owned()
            } else {
                format!("{:.3}", r.drift)
            },
            r.consistency.0,
            r.consistency.1,
            r.decode_ms,
            r.track_ms,
            r.decode_ms + r.track_ms,
        );
    }
    stereo(&seqs);
}

/// Stereo on the micro set: cam0's features matched into cam1.
fn stereo(seqs: &[Sequence]) {
    let Some(seq) = seqs.iter().find(|s| s.name == "euroc-v101-micro") else {
        return;
    };
    let (Some(c0), Some(c1)) = (seq.dataset.camera(0), seq.dataset.camera(1)) else {
        return;
    };
    let Ok(listing) = seq.dataset.read_images(1) else {
        eprintln!("no cam1 listing: stereo skipped");
        return;
    };
    let mut tracker = match StereoKltTracker::new(c0, c1, KltConfig::default()) {
        Ok(t) => t,
        Err(e) => {
            eprintln!("stereo tracker: {e}");
            return;
        }
    };
    let mut pairs = Vec::new();
    let mut ms = Vec::new();
    for (im0, e1) in seq.images.iter().zip(&listing.rows) {
        let Ok((w, h, px1)) = decode_gray_scaled(&e1.path, 1) else {
            continue;
        };
        let (w0, h0, px0) = &im0.full;
        let inputs = [
            ImageInput {
                stamp_ns: im0.stamp_ns,
                camera: 0,
                image: Some(GrayImage {
                    width: *w0,
                    height: *h0,
                    data: px0,
                }),
            },
            ImageInput {
                stamp_ns: e1.stamp_ns,
                camera: 1,
                image: Some(GrayImage {
                    width: w,
                    height: h,
                    data: &px1,
                }),
            },
        ];
        let t0 = cpu_time();
        match tracker.track_synchronized(&inputs) {
            Ok(mut f) if f.len() == 2 => {
                ms.push((cpu_time() - t0).as_secs_f64() * 1e3);
                let f1 = f.pop();
                let f0 = f.pop();
                if let (Some(a), Some(b)) = (f0, f1) {
                    pairs.push((a, b));
                }
            }
            Ok(_) => {}
            Err(e) => eprintln!("stereo frame: {e}"),
        }
    }
    eprintln!("stereo: {:?}", tracker.stats());
    let s = stereo_quality(&pairs, c0, c1);
    println!();
    println!("| stereo (micro set) | matched/frame (min) | median epipolar error, px | cam1 survival | track ms (both cameras) |");
    println!("| --- | --- | --- | --- | --- |");
    println!(
        "| defaults | {:.0} ({}) | {:.3} | {:.3} | {:.2} |",
        s.mean_matched,
        s.min_matched,
        s.median_epipolar_px,
        s.cam1_survival,
        eval::median(&mut ms)
    );
}
