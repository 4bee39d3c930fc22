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
use isfm_tracker::{KltConfig, KltTracker};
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
    let residuals = common::motion::residuals_after_image_motion(&frames);
    let rms = (residuals.iter().map(|r| r * r).sum::<f64>() / residuals.len() as f64).sqrt();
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
