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
use opencv::core::{self, Mat, Point2f, Size, TermCriteria, Vector};
use opencv::prelude::*;
use opencv::{calib3d, imgproc, video};
use std::path::PathBuf;
use std::time::{Duration, Instant};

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

/// `CLOCK_THREAD_CPUTIME_ID` on Linux.
const THREAD_CPU_CLOCK: i32 = 3;

/// CPU time the calling thread has used. The tracker runs on this thread
/// (OpenCV is limited to one), so this is its cost without the time spent
/// waiting for a core on a shared machine. Falls back to the wall clock
/// where the clock cannot be read.
fn cpu_time() -> Duration {
    static START: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    let mut ts = Timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: `ts` is a valid, writable timespec of the C layout (64-bit
    // Linux), and clock_gettime writes nothing else.
    let rc = unsafe { clock_gettime(THREAD_CPU_CLOCK, &mut ts) };
    if rc == 0 {
        Duration::new(ts.tv_sec as u64, ts.tv_nsec as u32)
    } else {
        START.get_or_init(Instant::now).elapsed()
    }
}

/// Times `f` by CPU time (see [`cpu_time`]).
fn on_cpu<O>(b: &mut criterion::Bencher<'_>, mut f: impl FnMut() -> O) {
    b.iter_custom(|iters| {
        let start = cpu_time();
        for _ in 0..iters {
            std::hint::black_box(f());
        }
        cpu_time().saturating_sub(start)
    })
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

    // The same, timed by the CPU time the thread used rather than the
    // wall clock: on a machine shared with other jobs the wall clock also
    // counts the time the tracker waited for a core.
    group.bench_function("track_200_features_cpu_time", |b| {
        on_cpu(b, || {
            i += 1;
            tracker.track(&input(i)).expect("tracks")
        })
    });

    let st = tracker.stats();
    eprintln!(
        "steady state: {} frames, {} tracks started, {:.1} live at the end; {:?}",
        st.frames,
        st.detected,
        tracker.live_tracks() as f64,
        st
    );

    // Worst case: every frame starts from nothing, so detection runs over
    // the whole image (the first frame, or after a reset).
    let mut fresh = KltTracker::new(0, k, config.clone()).expect("tracker");
    group.bench_function("detect_200_features_from_scratch", |b| {
        b.iter(|| {
            fresh.reset();
            i += 1;
            fresh.track(&input(i)).expect("tracks")
        })
    });
    group.finish();
    stages(c, &images, &config);
}

/// The OpenCV calls of one frame on their own, with the tracker's
/// parameters, to show where a frame's time goes.
fn stages(c: &mut Criterion, images: &[(i64, Mat)], config: &KltConfig) {
    let win = Size::new(config.window_px, config.window_px);
    // The window OpenCV and VINS-Mono default to, for comparison.
    let wide = Size::new(21, 21);
    let pyramid = |m: &Mat, win: Size| {
        let mut p = Vector::<Mat>::new();
        video::build_optical_flow_pyramid(
            m,
            &mut p,
            win,
            config.pyramid_levels,
            true,
            core::BORDER_REFLECT_101,
            core::BORDER_CONSTANT,
            false,
        )
        .expect("pyramid");
        p
    };
    let (p0, p1) = (pyramid(&images[0].1, win), pyramid(&images[1].1, win));
    let detect = |m: &Mat| {
        let mut c = Vector::<Point2f>::new();
        imgproc::good_features_to_track(
            m,
            &mut c,
            config.target_features as i32,
            config.quality_level,
            config.min_distance_px,
            &core::no_array(),
            config.block_size,
            false,
            0.04,
        )
        .expect("corners");
        c
    };
    let corners = detect(&images[0].1);
    let criteria = TermCriteria::new(
        core::TermCriteria_COUNT | core::TermCriteria_EPS,
        config.max_iterations,
        config.epsilon_px,
    )
    .expect("criteria");
    let lk = |a: &Vector<Mat>, b: &Vector<Mat>, pts: &Vector<Point2f>, win: Size| {
        let (mut next, mut status, mut err) = (
            Vector::<Point2f>::new(),
            Vector::<u8>::new(),
            Vector::<f32>::new(),
        );
        video::calc_optical_flow_pyr_lk(
            a,
            b,
            pts,
            &mut next,
            &mut status,
            &mut err,
            win,
            config.pyramid_levels,
            criteria,
            0,
            config.min_eigen_threshold,
        )
        .expect("lk");
        next
    };
    let mut group = c.benchmark_group("klt_stages");
    group.bench_function("pyramid_with_derivatives", |b| {
        on_cpu(b, || pyramid(&images[1].1, win))
    });
    group.bench_function("lk_one_way_200", |b| {
        on_cpu(b, || lk(&p0, &p1, &corners, win))
    });
    let (q0, q1) = (pyramid(&images[0].1, wide), pyramid(&images[1].1, wide));
    group.bench_function("lk_one_way_200_window_21", |b| {
        on_cpu(b, || lk(&q0, &q1, &corners, wide))
    });
    let moved = lk(&p0, &p1, &corners, win);
    group.bench_function("fundamental_ransac_200", |b| {
        on_cpu(b, || {
            let mut mask = Vector::<u8>::new();
            calib3d::find_fundamental_mat(
                &corners,
                &moved,
                calib3d::FM_RANSAC,
                config.ransac_threshold_px,
                config.ransac_confidence,
                1000,
                &mut mask,
            )
            .expect("F")
        })
    });
    group.bench_function("homography_ransac_200", |b| {
        on_cpu(b, || {
            let mut mask = Vector::<u8>::new();
            calib3d::find_homography_ext(
                &corners,
                &moved,
                calib3d::RANSAC,
                config.homography_threshold_px,
                &mut mask,
                2000,
                config.ransac_confidence,
            )
            .expect("H")
        })
    });
    group.bench_function("mean_and_gain", |b| {
        let mut out = Mat::default();
        on_cpu(b, || {
            let m = core::mean(&images[1].1, &core::no_array()).expect("mean")[0];
            images[1]
                .1
                .convert_to(&mut out, core::CV_8U, 128.0 / m, 0.0)
                .expect("scale");
        })
    });
    group.bench_function("good_features_full_image", |b| {
        on_cpu(b, || detect(&images[1].1))
    });
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
