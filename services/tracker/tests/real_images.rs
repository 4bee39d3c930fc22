//! The KLT tracker on the real EuRoC V1_01 images (issue 5, item 3). The
//! MAV stands still through all 95 frames, so tracks should survive and
//! stay where they started.
//!
//! "Still" is not quite still: before take-off the whole image shakes by
//! up to 1.5 px (the ground truth turns 0.2° over these frames, and every
//! track shifts together). The drift measure therefore takes out the
//! image's common motion between a track's first frame and each later one,
//! a least-squares affine map fitted to all tracks the two frames share,
//! and measures what is left: how far the tracks slide over the scene. The
//! raw displacement is printed beside it.

mod common;

use isfm_proto::FeatureFrame;
use isfm_tracker::{eval, KltConfig, KltTracker, Tracker as _};
use std::collections::HashMap;

fn track_cam0(test: &str) -> Option<Vec<FeatureFrame>> {
    let ds = common::micro_dataset(test)?;
    let k = ds.camera(0).expect("cam0 calibration").intrinsics;
    let mut tracker = KltTracker::new(0, k, KltConfig::default()).expect("default config");
    Some(common::track_all(
        &mut tracker,
        &common::load_images(&ds, 0),
    ))
}

#[test]
fn still_mav_keeps_enough_features_that_survive_and_do_not_drift() {
    let Some(frames) = track_cam0("still_mav_keeps_enough_features") else {
        return;
    };
    assert_eq!(frames.len(), 95);

    let counts: Vec<usize> = frames.iter().map(|f| f.features.len()).collect();
    let min_count = *counts.iter().min().expect("frames");
    let mean_count = counts.iter().sum::<usize>() as f64 / counts.len() as f64;

    let mut min_survival: f64 = 1.0;
    let mut survived = 0usize;
    let mut offered = 0usize;
    for w in frames.windows(2) {
        let next: std::collections::HashSet<u64> =
            w[1].features.iter().map(|f| f.track_id).collect();
        let alive = w[0]
            .features
            .iter()
            .filter(|f| next.contains(&f.track_id))
            .count();
        min_survival = min_survival.min(alive as f64 / w[0].features.len() as f64);
        survived += alive;
        offered += w[0].features.len();
    }

    // Displacement of every observation from its track's first one.
    let mut first: HashMap<u64, [f64; 2]> = HashMap::new();
    let (mut sum2, mut n) = (0.0, 0usize);
    for f in frames.iter().flat_map(|fr| fr.features.iter()) {
        let p0 = *first.entry(f.track_id).or_insert(f.pixel);
        sum2 += (f.pixel[0] - p0[0]).powi(2) + (f.pixel[1] - p0[1]).powi(2);
        n += 1;
    }
    let raw_rms = (sum2 / n as f64).sqrt();
    let rms = isfm_tracker::eval::rms(&isfm_tracker::eval::drift_after_image_motion(&frames));
    let full_length = first
        .keys()
        .filter(|id| {
            frames
                .iter()
                .all(|fr| fr.features.iter().any(|f| f.track_id == **id))
        })
        .count();

    eprintln!(
        "features/frame: min {min_count}, mean {mean_count:.1}; survival: min {:.2} %, mean {:.2} %; \
         drift {rms:.3} px RMS after the image's common motion ({raw_rms:.3} px raw) over {n} observations; {} tracks, {full_length} span all 95 frames",
        100.0 * min_survival,
        100.0 * survived as f64 / offered as f64,
        first.len()
    );
    assert!(min_count >= 150, "a frame has only {min_count} features");
    assert!(min_survival >= 0.95, "survival fell to {:.3}", min_survival);
    assert!(
        rms < 0.3,
        "tracks slid {rms:.3} px RMS over the scene while the MAV stood still"
    );
}

#[test]
fn normalised_coordinates_reproject_to_the_raw_pixels() {
    let Some(frames) = track_cam0("normalised_coordinates_reproject") else {
        return;
    };
    let ds = common::micro_dataset("normalised_coordinates_reproject").expect("data");
    let k = ds.camera(0).expect("cam0").intrinsics;
    for f in frames.iter().flat_map(|fr| fr.features.iter()) {
        let px = k.normalized_to_pixel(f.normalized);
        assert!(
            (px[0] - f.pixel[0]).abs() < 1e-6 && (px[1] - f.pixel[1]).abs() < 1e-6,
            "track {}: {:?} reprojects to {px:?}",
            f.track_id,
            f.pixel
        );
    }
}

/// The first frames of the handheld recording the tests track: enough for
/// several hundred track lifetimes, few enough for an unoptimised build.
const HANDHELD_FRAMES: usize = 240;

/// The first [`HANDHELD_FRAMES`] handheld frames, decoded at 1/`factor`
/// size, through `step`.
fn track_handheld(
    ds: &isfm_dataset::Dataset,
    factor: u32,
    mut step: impl FnMut(&isfm_tracker::ImageInput<'_>) -> FeatureFrame,
) -> Vec<FeatureFrame> {
    let rows = ds.read_images(0).expect("cam0 listed").rows;
    rows.iter()
        .take(HANDHELD_FRAMES)
        .map(|e| {
            let (w, h, px) =
                isfm_tracker::offline::decode_gray_scaled(&e.path, factor).expect("decodes");
            step(&isfm_tracker::ImageInput {
                stamp_ns: e.stamp_ns,
                camera: 0,
                image: Some(isfm_tracker::GrayImage {
                    width: w,
                    height: h,
                    data: &px,
                }),
            })
        })
        .collect()
}

#[test]
fn handheld_tracks_survive_and_never_fall_below_the_opencv_reference() {
    let Some(ds) = common::handheld_dataset("handheld_tracks_survive") else {
        return;
    };
    let sensor = ds.camera(0).expect("cam0 calibration").clone();
    let imu = ds.read_imu().expect("imu0 reads").rows;
    let mut ours = KltTracker::new(0, sensor.intrinsics, KltConfig::default())
        .expect("default config")
        .with_body_from_camera(sensor.body_from_camera.rotation);
    // 1280 px wide: tracked at half size by default.
    assert_eq!(ours.reduction(), 2);
    let mut gyro = isfm_tracker::offline::GyroIntegrator::new(&imu);
    let mut last: Option<i64> = None;
    let frames = track_handheld(&ds, ours.reduction(), |input| {
        if let Some(r) = last.and_then(|t0| gyro.body_rotation(t0, input.stamp_ns)) {
            ours.predict_body_rotation(r);
        }
        last = Some(input.stamp_ns);
        ours.track(input).expect("a real image tracks")
    });
    let mut reference =
        isfm_tracker::reference::ReferenceTracker::new(0, sensor.intrinsics, Default::default());
    let ref_frames = track_handheld(&ds, 1, |input| {
        reference.track(input).expect("a real image tracks")
    });

    let q = eval::track_quality(&frames);
    let r = eval::track_quality(&ref_frames);
    eprintln!("handheld, first {HANDHELD_FRAMES} frames: ours {q:?}; reference {r:?}");
    assert!(q.mean_features >= 150.0, "{q:?}");
    assert!(q.median_survival >= 0.9, "{q:?}");
    // Features as close as the texture allows (`min_distance_px`) keep
    // the ones that last; the spacing of before (20 px) fails both bounds
    // (docs/experiments.md).
    assert!(q.mean_track_length >= 10.0, "{q:?}");
    assert!(
        q.median_survival >= r.median_survival,
        "below the reference: {q:?} vs {r:?}"
    );
    assert!(
        q.mean_track_length >= r.mean_track_length,
        "tracks shorter than the reference's: {q:?} vs {r:?}"
    );
    // Output in full-size pixels although tracked at half size: the
    // normalised coordinates reproject onto the pixels.
    let k = sensor.intrinsics;
    for f in frames.iter().flat_map(|fr| fr.features.iter()) {
        let px = k.normalized_to_pixel(f.normalized);
        assert!(
            (px[0] - f.pixel[0]).abs() < 1e-6 && (px[1] - f.pixel[1]).abs() < 1e-6,
            "track {}: {:?} reprojects to {px:?}",
            f.track_id,
            f.pixel
        );
        assert!(k.contains(f.pixel), "{:?} outside the image", f.pixel);
    }
}

#[test]
fn stereo_matches_share_ids_and_lie_on_their_epipolar_lines() {
    let Some(ds) = common::micro_dataset("stereo_matches_share_ids") else {
        return;
    };
    let (c0, c1) = (
        ds.camera(0).expect("cam0 calibration").clone(),
        ds.camera(1).expect("cam1 calibration").clone(),
    );
    let mut tracker = isfm_tracker::stereo::StereoKltTracker::new(&c0, &c1, KltConfig::default())
        .expect("stereo tracker");
    let left = common::load_images(&ds, 0);
    let right = common::load_images(&ds, 1);
    assert_eq!(left.len(), right.len());
    let mut pairs = Vec::new();
    for ((t0, m0), (t1, m1)) in left.iter().zip(&right) {
        let inputs = [
            isfm_tracker::ImageInput {
                stamp_ns: *t0,
                camera: 0,
                image: isfm_tracker::offline::gray_view(m0),
            },
            isfm_tracker::ImageInput {
                stamp_ns: *t1,
                camera: 1,
                image: isfm_tracker::offline::gray_view(m1),
            },
        ];
        let mut out = isfm_tracker::Tracker::track_synchronized(&mut tracker, &inputs)
            .expect("a stereo pair tracks");
        assert_eq!(out.len(), 2);
        let f1 = out.pop().expect("cam1");
        let f0 = out.pop().expect("cam0");
        assert_eq!((f0.camera, f1.camera), (0, 1));
        let ids0: std::collections::HashSet<u64> = f0.features.iter().map(|f| f.track_id).collect();
        assert!(f1.features.iter().all(|f| ids0.contains(&f.track_id)));
        pairs.push((f0, f1));
    }
    let s = isfm_tracker::stereo::stereo_quality(&pairs, &c0, &c1);
    eprintln!("stereo: {s:?}; {:?}", tracker.stats());
    assert!(s.mean_matched >= 100.0, "{s:?}");
    // The first pair too, with no disparity of a previous pair to start
    // from (the minimum).
    assert!(s.min_matched >= 100, "{s:?}");
    assert!(s.median_epipolar_px <= 0.5, "{s:?}");
    // A still rig: the matches stay matched.
    assert!(s.cam1_survival >= 0.95, "{s:?}");
}
