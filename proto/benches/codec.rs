//! Encode/decode cost of the messages that travel at sensor rate, over the
//! payload sizes they have in practice.

use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion};
use isfm_proto::{decode, encode, CameraImage, Feature, FeatureFrame, ImuSample, PixelFormat};
use std::hint::black_box;

fn imu(c: &mut Criterion) {
    // 200-400 Hz, the most frequent message on the bus.
    let s = ImuSample {
        stamp_ns: 1_403_715_273_262_142_976,
        gyro_rad_s: [0.01, -0.02, 0.03],
        accel_m_s2: [0.1, 0.2, 9.81],
    };
    let bytes = encode(0, &s).unwrap();
    c.bench_function("imu/encode", |b| {
        b.iter(|| encode(1, black_box(&s)).unwrap())
    });
    c.bench_function("imu/decode", |b| {
        b.iter(|| decode::<ImuSample>(black_box(&bytes)).unwrap())
    });
}

fn features(c: &mut Criterion) {
    // A tracker publishes 100-300 features a frame at 20 Hz.
    let mut g = c.benchmark_group("features");
    for n in [50usize, 200, 400] {
        let frame = FeatureFrame {
            stamp_ns: 1,
            camera: 0,
            features: (0..n as u64)
                .map(|i| Feature {
                    track_id: i,
                    pixel: [i as f64, 2.0 * i as f64],
                    normalized: [0.001 * i as f64, 0.002],
                })
                .collect(),
        };
        let bytes = encode(0, &frame).unwrap();
        g.bench_with_input(BenchmarkId::new("encode", n), &frame, |b, f| {
            b.iter(|| encode(1, black_box(f)).unwrap())
        });
        g.bench_with_input(BenchmarkId::new("decode", n), &bytes, |b, by| {
            b.iter(|| decode::<FeatureFrame>(black_box(by)).unwrap())
        });
    }
    g.finish();
}

fn image(c: &mut Criterion) {
    // One 752x480 grey EuRoC frame: serde_bytes keeps this a memcpy.
    let img = CameraImage {
        stamp_ns: 1,
        camera: 0,
        width: 752,
        height: 480,
        format: PixelFormat::Mono8,
        data: vec![128; 752 * 480],
    };
    let bytes = encode(0, &img).unwrap();
    c.bench_function("image_752x480/encode", |b| {
        b.iter(|| encode(1, black_box(&img)).unwrap())
    });
    c.bench_function("image_752x480/decode", |b| {
        b.iter(|| decode::<CameraImage>(black_box(&bytes)).unwrap())
    });
}

criterion_group!(benches, imu, features, image);
criterion_main!(benches);
