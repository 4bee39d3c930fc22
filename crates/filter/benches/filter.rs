//! The filter's two hot paths on a realistic state: 8 s of the
//! `generic` scenario with 50 points in the state, then one more IMU
//! sample or one more camera frame.
//!
//! `cargo bench -p isfm-filter --bench filter`

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use isfm_filter::runner::replay;
use isfm_filter::{CameraPrior, Filter, FilterConfig};
use isfm_sim::{simulate, Scenario, SimConfig};

fn warmed_up() -> (
    Filter,
    Vec<isfm_proto::ImuSample>,
    Vec<isfm_proto::FeatureFrame>,
) {
    let sim = simulate(&SimConfig::new(Scenario::Generic, 10.0, 1)).expect("simulation");
    let priors = sim
        .cameras
        .iter()
        .enumerate()
        .map(|(k, c)| CameraPrior {
            camera: k as u8,
            body_from_camera: c.body_from_camera,
            rotation_sigma_rad: 0.02,
            translation_sigma_m: 0.05,
            intrinsics: c.intrinsics,
        })
        .collect();
    let mut cfg = FilterConfig::default();
    cfg.points.max_points = 50;
    let mut filter = Filter::new(cfg, priors);
    let split = 8_000_000_000;
    let imu_a: Vec<_> = sim
        .imu
        .iter()
        .filter(|m| m.stamp_ns <= split)
        .cloned()
        .collect();
    let frames_a: Vec<_> = sim
        .frames
        .iter()
        .filter(|f| f.stamp_ns <= split)
        .cloned()
        .collect();
    replay(&mut filter, &imu_a, &frames_a, |_, _| {});
    let imu_b = sim.imu.into_iter().filter(|m| m.stamp_ns > split).collect();
    let frames_b = sim
        .frames
        .into_iter()
        .filter(|f| f.stamp_ns > split)
        .collect();
    (filter, imu_b, frames_b)
}

fn bench(c: &mut Criterion) {
    let (filter, imu, frames) = warmed_up();
    assert!(filter.num_points() >= 45, "{} points", filter.num_points());
    let sample = imu[0];
    // An IMU sample: prediction over 5 ms and the 7-row core update.
    c.bench_function("imu_update_50_points", |b| {
        b.iter_batched_ref(
            || filter.clone(),
            |f| f.process_imu(&sample),
            BatchSize::SmallInput,
        )
    });
    // A camera frame: prediction to the frame, applying the pending IMU
    // updates to the points, 1-point RANSAC, the update and point
    // management (drops and additions).
    let frame = frames[0].clone();
    c.bench_function("camera_update_50_points", |b| {
        b.iter_batched_ref(
            || filter.clone(),
            |f| f.process_frame(&frame),
            BatchSize::SmallInput,
        )
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
