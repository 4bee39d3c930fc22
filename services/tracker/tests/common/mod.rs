//! Shared by the integration tests: where the real data is and how to load
//! it.
#![allow(dead_code)]

use isfm_dataset::Dataset;
use isfm_tracker::offline::{gray_view, read_gray};
use opencv::core::Mat;
use std::path::PathBuf;

/// `ISFM_DATA`, or `../shared/data` beside the repository.
pub fn data_dir() -> PathBuf {
    match std::env::var_os("ISFM_DATA") {
        Some(d) => PathBuf::from(d),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"),
    }
}

/// The micro EuRoC dataset, or `None` (with a message saying the test is
/// skipped) when it is not there.
pub fn micro_dataset(test: &str) -> Option<Dataset> {
    let dir = data_dir().join("euroc-v101-micro");
    if !dir.join("mav0").is_dir() {
        eprintln!(
            "SKIPPED {test}: no real data at {} (set ISFM_DATA)",
            dir.display()
        );
        return None;
    }
    Some(Dataset::open(&dir).expect("the micro dataset opens"))
}

/// Camera `cam`'s images with their stamps, decoded.
pub fn load_images(ds: &Dataset, cam: u8) -> Vec<(i64, Mat)> {
    let listing = ds.read_images(cam).expect("data.csv lists the images");
    listing
        .rows
        .iter()
        .map(|e| {
            let m = read_gray(&e.path).expect("the image decodes");
            assert!(gray_view(&m).is_some());
            (e.stamp_ns, m)
        })
        .collect()
}

/// Tracks the images in order with `tracker`, as camera 0.
pub fn track_all(
    tracker: &mut impl isfm_tracker::Tracker,
    images: &[(i64, Mat)],
) -> Vec<isfm_proto::FeatureFrame> {
    images
        .iter()
        .map(|(t, m)| {
            let input = isfm_tracker::ImageInput {
                stamp_ns: *t,
                camera: 0,
                image: gray_view(m),
            };
            tracker.track(&input).expect("a real image tracks")
        })
        .collect()
}

/// The handheld RealSense recording, or `None` (with a message saying the
/// test is skipped) when it is not there.
pub fn handheld_dataset(test: &str) -> Option<Dataset> {
    let dir = data_dir().join("realsense-handheld-40s");
    if !dir.join("mav0").is_dir() {
        eprintln!(
            "SKIPPED {test}: no real data at {} (set ISFM_DATA)",
            dir.display()
        );
        return None;
    }
    Some(Dataset::open(&dir).expect("the handheld dataset opens"))
}
