//! Per-frame cost of the KLT tracker on the real 752×480 EuRoC images
//! (issue 5, item 4: ≤ 3 ms per frame at 200 features on one core).
//!
//! OpenCV is limited to one thread so the figure is per core. Images are
//! decoded beforehand: the cost of PNG decoding belongs to the camera
//! driver, not the tracker. Skips (runs nothing) without the real data.

use criterion::{criterion_group, criterion_main, Criterion};
use isfm_dataset::Dataset;
use isfm_tracker::offline::{gray_view, read_gray};
use isfm_tracker::{ImageInput, KltConfig, KltTracker, Tracker};
use std::path::PathBuf;

fn data_dir() -> PathBuf {
    match std::env::var_os("ISFM_DATA") {
        Some(d) => PathBuf::from(d),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"),
    }
}

fn bench(c: &mut Criterion) {
    let dir = data_dir().join("euroc-v101-micro");
    let Ok(ds) = Dataset::open(&dir) else {
        eprintln!("SKIPPED klt bench: no real data at {}", dir.display());
        return;
    };
    if let Err(e) = opencv::core::set_num_threads(1) {
        eprintln!("could not limit OpenCV to one thread: {e}");
    }
    let k = ds.camera(0).expect("cam0 calibration").intrinsics;
    let images: Vec<_> = ds
        .read_images(0)
        .expect("cam0 images listed")
        .rows
        .iter()
        .map(|e| (e.stamp_ns, read_gray(&e.path).expect("image decodes")))
        .collect();
    let config = KltConfig::default();
    let input = |i: usize| {
        let (t, m) = &images[i % images.len()];
        ImageInput {
            stamp_ns: *t,
            camera: 0,
            image: gray_view(m),
        }
    };

    // Steady state: 200 live tracks followed from frame to frame, with the
    // occasional re-detection where a track died. The sequence is played
    // round and round; the jump from the last frame to the first is as
    // small as any other (the MAV stands still).
    let mut tracker = KltTracker::new(0, k, config.clone()).expect("tracker");
    let mut i = 0usize;
    let mut group = c.benchmark_group("klt_752x480");
    group.bench_function("track_200_features", |b| {
        b.iter(|| {
            i += 1;
            tracker.track(&input(i)).expect("tracks")
        })
    });

    // Worst case: every frame starts from nothing, so detection runs over
    // the whole image (the first frame, or after a reset).
    let mut fresh = KltTracker::new(0, k, config).expect("tracker");
    group.bench_function("detect_200_features_from_scratch", |b| {
        b.iter(|| {
            fresh.reset();
            i += 1;
            fresh.track(&input(i)).expect("tracks")
        })
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
