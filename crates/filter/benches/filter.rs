//! The filter's two hot paths on a realistic state: 8 s of the
//! `generic` scenario with 50 points in the state, then one more IMU
//! sample or one more camera frame; and the mean camera step over 2 s of
//! OpenVINS-like data (10 Hz camera, 400 Hz IMU, 1 px, 250 features per
//! frame, 45 points in the state), where the frames with window updates
//! and those without come in their real proportion.
//!
//! `cargo bench -p isfm-filter --bench filter`

use criterion::{criterion_group, criterion_main, BatchSize, Criterion};
use isfm_filter::runner::replay;
use isfm_filter::{CameraPrior, Filter, FilterConfig};
use isfm_sim::{simulate, Scenario, SimConfig};

type Warm = (
    Filter,
    Vec<isfm_proto::ImuSample>,
    Vec<isfm_proto::FeatureFrame>,
);

fn warmed_up() -> Warm {
    let mut cfg = FilterConfig::default();
    cfg.points.max_points = 50;
    warmed_up_with(SimConfig::new(Scenario::Generic, 10.0, 1), cfg)
}

fn warmed_up_with(sim_cfg: SimConfig, cfg: FilterConfig) -> Warm {
    let sim = simulate(&sim_cfg).expect("simulation");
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

/// The mean camera step over the 2 s after the warm-up, IMU samples fed
/// in between but not timed.
fn bench_openvins_like(c: &mut Criterion) {
    let mut sim = SimConfig::new(Scenario::Generic, 10.5, 1);
    sim.camera_rate_hz = 10.0;
    sim.imu_rate_hz = 400.0;
    sim.pixel_sigma_px = 1.0;
    sim.max_features = 250;
    let mut cfg = FilterConfig::default();
    cfg.imu.rate_hz = 400.0;
    let (filter, imu, frames) = warmed_up_with(sim, cfg);
    let frames: Vec<_> = frames.into_iter().take(20).collect();
    let end = frames.last().map_or(0, |f| f.stamp_ns);
    let imu: Vec<_> = imu.into_iter().filter(|s| s.stamp_ns <= end).collect();
    c.bench_function("camera_step_250_features_45_points", |b| {
        b.iter_custom(|iters| {
            let mut total = std::time::Duration::ZERO;
            for _ in 0..iters {
                let mut f = filter.clone();
                let mut i = 0;
                for frame in &frames {
                    while i < imu.len() && imu[i].stamp_ns <= frame.stamp_ns {
                        f.process_imu(&imu[i]);
                        i += 1;
                    }
                    let t = std::time::Instant::now();
                    f.process_frame(frame);
                    total += t.elapsed();
                }
            }
            total / frames.len() as u32
        })
    });
}

criterion_group!(benches, bench, bench_openvins_like);
criterion_main!(benches);
