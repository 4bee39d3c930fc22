//! The offline runner, `isfm track`, the replay and the lens models, on
//! the real EuRoC images.

mod common;

use isfm_dataset::{euroc, Dataset};
use isfm_proto::{CameraIntrinsics, Distortion};
use isfm_tracker::cli::{run_cli, KltArgs, TrackArgs};
use isfm_tracker::{
    track_dataset, CsvReplay, ImageInput, KltConfig, KltTracker, Mask, TrackError, Tracker,
};
use std::path::Path;

/// Equidistant (fisheye) coefficients of the size Kalibr finds for a wide
/// lens; the point is the model, not the lens.
const FISHEYE: Distortion = Distortion::Equidistant {
    k1: -0.0139,
    k2: 0.0207,
    k3: -0.0118,
    k4: 0.0023,
};

fn args(ds: &Dataset, out: &Path) -> TrackArgs {
    TrackArgs {
        dataset: ds.mav0.clone(),
        cam: 0,
        out: Some(out.to_owned()),
        klt: KltArgs {
            camchain: None,
            mask: None,
            config: None,
            features: None,
            no_gyro: false,
        },
    }
}

#[test]
fn isfm_track_writes_a_features_csv_that_reads_back() {
    let Some(ds) = common::micro_dataset("isfm_track_writes_a_features_csv") else {
        return;
    };
    let dir = tempfile::tempdir().expect("temp dir");
    let out = dir.path().join("features.csv");
    run_cli(args(&ds, &out)).expect("isfm track runs");
    let k = ds.camera(0).expect("cam0").intrinsics;
    let back = euroc::read_features(&out, 0, &k).expect("the file reads back");
    assert!(back.rejected.is_empty(), "{:?}", back.rejected.first());
    assert_eq!(back.rows.len(), 95);
    assert!(back.rows.iter().all(|f| f.features.len() >= 150));
}

#[test]
fn a_kalibr_camchain_with_the_equidistant_model_is_used() {
    let Some(ds) = common::micro_dataset("a_kalibr_camchain_with_the_equidistant_model") else {
        return;
    };
    let k = ds.camera(0).expect("cam0").intrinsics;
    let dir = tempfile::tempdir().expect("temp dir");
    let camchain = dir.path().join("camchain.yaml");
    std::fs::write(
        &camchain,
        format!(
            "cam0:\n  T_cam_imu:\n  - [1.0, 0.0, 0.0, 0.0]\n  - [0.0, 1.0, 0.0, 0.0]\n  \
             - [0.0, 0.0, 1.0, 0.0]\n  - [0.0, 0.0, 0.0, 1.0]\n  camera_model: pinhole\n  \
             distortion_coeffs: [-0.0139, 0.0207, -0.0118, 0.0023]\n  \
             distortion_model: equidistant\n  intrinsics: [{}, {}, {}, {}]\n  \
             resolution: [752, 480]\n",
            k.fx, k.fy, k.cx, k.cy
        ),
    )
    .expect("write camchain");
    let out = dir.path().join("features.csv");
    let mut with_camchain = args(&ds, &out);
    with_camchain.klt.camchain = Some(camchain.clone());
    run_cli(with_camchain).expect("isfm track --camchain runs");
    // The camchain, not sensor.yaml, is what the tracker uses: one that
    // gives another image size makes every image the wrong size.
    let text = std::fs::read_to_string(&camchain).expect("read camchain");
    std::fs::write(&camchain, text.replace("[752, 480]", "[640, 480]")).expect("rewrite");
    let mut with_camchain = args(&ds, &out);
    with_camchain.klt.camchain = Some(camchain);
    let err = run_cli(with_camchain).expect_err("no image fits a 640×480 calibration");
    assert!(
        format!("{err:#}").contains("95 of the wrong size"),
        "{err:#}"
    );
    let fisheye = CameraIntrinsics {
        distortion: FISHEYE,
        ..k
    };
    let back = euroc::read_features(&out, 0, &fisheye).expect("reads back");
    assert_eq!(back.rows.len(), 95);
}

/// Both lens models: the normalised coordinates the tracker publishes map
/// back onto its raw pixels.
#[test]
fn normalised_coordinates_round_trip_for_both_lens_models() {
    let Some(ds) = common::micro_dataset("normalised_coordinates_round_trip") else {
        return;
    };
    let radtan = ds.camera(0).expect("cam0").intrinsics;
    assert!(matches!(radtan.distortion, Distortion::RadTan { .. }));
    let images = common::load_images(&ds, 0);
    for k in [
        radtan,
        CameraIntrinsics {
            distortion: FISHEYE,
            ..radtan
        },
    ] {
        let mut tracker = KltTracker::new(0, k, KltConfig::default()).expect("tracker");
        let mut n = 0;
        for frame in common::track_all(&mut tracker, &images[..5]) {
            for f in frame.features {
                let px = k.normalized_to_pixel(f.normalized);
                let err = (px[0] - f.pixel[0]).hypot(px[1] - f.pixel[1]);
                assert!(err < 1e-6, "{:?}: {:?} -> {px:?}", k.distortion, f.pixel);
                n += 1;
            }
        }
        assert!(n > 500, "{n} features checked");
    }
}

#[test]
fn missing_corrupt_and_wrong_size_images_are_counted_not_fatal() {
    let Some(ds) = common::micro_dataset("missing_corrupt_and_wrong_size_images") else {
        return;
    };
    let listing = ds.read_images(0).expect("listing").rows;
    let dir = tempfile::tempdir().expect("temp dir");
    let mav0 = dir.path().join("mav0");
    let cam = mav0.join("cam0");
    std::fs::create_dir_all(cam.join("data")).expect("mkdir");
    std::fs::create_dir_all(mav0.join("imu0")).expect("mkdir");
    std::fs::copy(
        ds.camera_dir(0).join("sensor.yaml"),
        cam.join("sensor.yaml"),
    )
    .expect("yaml");
    let mut csv = String::from("#timestamp [ns],filename\n");
    for (i, e) in listing.iter().take(8).enumerate() {
        let name = format!("{}.png", e.stamp_ns);
        let dst = cam.join("data").join(&name);
        match i {
            2 => std::fs::write(&dst, b"\x89PNG but not really").expect("corrupt"),
            4 => {} // listed, never written
            6 => image::GrayImage::from_pixel(376, 240, image::Luma([128]))
                .save(&dst)
                .expect("write small"),
            _ => {
                std::fs::copy(&e.path, &dst).expect("copy");
            }
        }
        csv.push_str(&format!("{},{name}\n", e.stamp_ns));
    }
    csv.push_str("not-a-stamp,x.png\n");
    std::fs::write(cam.join("data.csv"), csv).expect("data.csv");

    let copy = Dataset::open(dir.path()).expect("opens");
    let mut calls = 0;
    let tracked = track_dataset(&copy, 0, &KltConfig::default(), &mut |_| calls += 1)
        .expect("a run with bad images still succeeds");
    let s = &tracked.summary;
    assert_eq!((s.images, s.tracked), (8, 5), "{s:?}");
    assert_eq!((s.unreadable, s.wrong_size, s.failed), (2, 1, 0), "{s:?}");
    assert_eq!(s.listing_rejected, 1, "{s:?}");
    assert_eq!(calls, 8);
    // Tracks carry on across the gaps.
    let last = tracked.frames.last().expect("frames");
    assert!(last.features.iter().any(|f| f.track_id < 200));
}

#[test]
fn the_replay_gives_back_what_was_written() {
    let Some(ds) = common::micro_dataset("the_replay_gives_back_what_was_written") else {
        return;
    };
    let k = ds.camera(0).expect("cam0").intrinsics;
    let mut tracker = KltTracker::new(0, k, KltConfig::default()).expect("tracker");
    let images = common::load_images(&ds, 0);
    let live = common::track_all(&mut tracker, &images[..10]);
    let dir = tempfile::tempdir().expect("temp dir");
    let path = dir.path().join("features.csv");
    euroc::write_features(&path, &live).expect("write");
    let loaded = euroc::read_features(&path, 0, &k).expect("read");
    let mut replay = CsvReplay::new(0, loaded.rows);
    assert_eq!(
        replay.stamps(),
        live.iter().map(|f| f.stamp_ns).collect::<Vec<_>>()
    );

    let as_input = |t: i64| ImageInput {
        stamp_ns: t,
        camera: 0,
        image: None,
    };
    for want in &live {
        // 256 ns off, as EuRoC's files are: still the same frame.
        let got = replay
            .track(&as_input(want.stamp_ns + 256))
            .expect("replays");
        assert_eq!(got.features.len(), want.features.len());
        for (a, b) in got.features.iter().zip(&want.features) {
            assert_eq!(a.track_id, b.track_id);
            assert!((a.pixel[0] - b.pixel[0]).abs() < 1e-9);
            assert!((a.normalized[1] - b.normalized[1]).abs() < 1e-9);
        }
    }
    let after = replay.track(&as_input(i64::MAX)).expect("past the end");
    assert!(after.features.is_empty());
    assert_eq!(replay.missing(), 1);
    assert!(matches!(
        replay.track(&ImageInput {
            camera: 1,
            ..as_input(0)
        }),
        Err(TrackError::WrongCamera { .. })
    ));
}

#[test]
fn no_feature_is_tracked_under_the_mask() {
    let Some(ds) = common::micro_dataset("no_feature_is_tracked_under_the_mask") else {
        return;
    };
    let k = ds.camera(0).expect("cam0").intrinsics;
    let (w, h) = (k.width as usize, k.height as usize);
    // The lower right quarter, where the MAV's own frame is in view.
    let data: Vec<u8> = (0..w * h)
        .map(|i| {
            if i % w >= w / 2 && i / w >= h / 2 {
                0
            } else {
                255
            }
        })
        .collect();
    let mask = Mask::new(k.width, k.height, data).expect("mask size");
    let mut tracker = KltTracker::new(0, k, KltConfig::default())
        .expect("tracker")
        .with_mask(mask)
        .expect("mask fits");
    for frame in common::track_all(&mut tracker, &common::load_images(&ds, 0)[..10]) {
        assert!(frame.features.len() >= 150);
        for f in &frame.features {
            let masked = f.pixel[0] >= (w / 2) as f64 - 0.5 && f.pixel[1] >= (h / 2) as f64 - 0.5;
            assert!(
                !masked,
                "feature {} at {:?} under the mask",
                f.track_id, f.pixel
            );
        }
    }
}
