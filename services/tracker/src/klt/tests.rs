use super::*;
use crate::GrayImage;

fn camera() -> CameraIntrinsics {
    CameraIntrinsics {
        width: 64,
        height: 48,
        ..CameraIntrinsics::euroc_cam0()
    }
}

#[test]
fn the_defaults_are_valid_and_bad_values_are_refused() {
    assert!(KltConfig::default().validate().is_ok());
    assert!(KltConfig::default().target_features >= 150);
    let bad = [
        KltConfig {
            target_features: 0,
            ..KltConfig::default()
        },
        KltConfig {
            window_px: 20,
            ..KltConfig::default()
        },
        KltConfig {
            fb_threshold_px: f64::NAN,
            ..KltConfig::default()
        },
        KltConfig {
            ransac_confidence: 1.0,
            ..KltConfig::default()
        },
        KltConfig {
            grid_rows: 0,
            ..KltConfig::default()
        },
        KltConfig {
            max_width_px: 10,
            ..KltConfig::default()
        },
        KltConfig {
            detect_below_fraction: 0.0,
            ..KltConfig::default()
        },
        KltConfig {
            clahe_clip_limit: -1.0,
            ..KltConfig::default()
        },
        KltConfig {
            rotation_check_px: f64::INFINITY,
            ..KltConfig::default()
        },
    ];
    for c in bad {
        assert!(
            matches!(
                KltTracker::new(0, camera(), c.clone()),
                Err(TrackError::Config(_))
            ),
            "{c:?}"
        );
    }
}

#[test]
fn inputs_that_do_not_fit_are_errors_not_panics() {
    let mut t = KltTracker::new(1, camera(), KltConfig::default()).expect("tracker");
    let pixels = vec![0u8; 64 * 48];
    let image = GrayImage {
        width: 64,
        height: 48,
        data: &pixels,
    };
    let input = |camera, image| ImageInput {
        stamp_ns: 0,
        camera,
        image,
    };
    assert!(matches!(
        t.track(&input(0, Some(image))),
        Err(TrackError::WrongCamera {
            expected: 1,
            got: 0
        })
    ));
    assert!(matches!(t.track(&input(1, None)), Err(TrackError::NoImage)));
    let wide = GrayImage { width: 32, ..image };
    assert!(matches!(
        t.track(&input(1, Some(wide))),
        Err(TrackError::ImageSize { .. })
    ));
    let short = GrayImage {
        data: &pixels[..100],
        ..image
    };
    assert!(matches!(
        t.track(&input(1, Some(short))),
        Err(TrackError::ImageData { .. })
    ));
    // A blank image: nothing to track, and no failure either.
    let frame = t.track(&input(1, Some(image))).expect("blank image");
    assert!(frame.features.is_empty());
    assert!(Mask::new(10, 10, vec![0; 99]).is_none());
    assert!(t
        .with_mask(Mask::new(10, 10, vec![0; 100]).expect("mask"))
        .is_err());
}

#[test]
fn wide_images_are_reduced_by_powers_of_two() {
    let c = KltConfig::default();
    assert_eq!(c.reduction_for(752), 1);
    assert_eq!(c.reduction_for(1280), 2);
    assert_eq!(c.reduction_for(2560), 4);
    let full = KltConfig {
        max_width_px: 0,
        ..KltConfig::default()
    };
    assert_eq!(full.reduction_for(4000), 1);
}

#[test]
fn a_gyro_rotation_moves_the_search_to_where_the_features_went() {
    // A chequerboard shifted by 12 px between two frames, and a gyro
    // turn that predicts the shift: with the prediction LK starts at
    // the answer and every track survives; the prediction's map from
    // a rotation to pixels is what is checked.
    let (w, h) = (200usize, 160usize);
    let board = |shift: usize| -> Vec<u8> {
        (0..w * h)
            .map(|i| {
                let (x, y) = (i % w + 200 - shift, i / w);
                if (x / 10 + y / 10) % 2 == 0 {
                    40
                } else {
                    220
                }
            })
            .collect()
    };
    let k = CameraIntrinsics {
        width: w as u32,
        height: h as u32,
        fx: 300.0,
        fy: 300.0,
        cx: 100.0,
        cy: 80.0,
        distortion: isfm_proto::Distortion::RadTan {
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
        },
    };
    // Features kept a whole window from the edge: LK's template of a
    // corner closer than half a window reads the pyramid's border
    // extension, which the shift does not move, and lands a pixel off.
    let config = KltConfig {
        border_px: 11,
        ..KltConfig::default()
    };
    let mut t = KltTracker::new(0, k, config)
        .expect("tracker")
        .with_body_from_camera(UnitQuaternion::identity());
    let (a, b) = (board(0), board(12));
    fn input(data: &[u8], w: usize, h: usize) -> Option<GrayImage<'_>> {
        Some(GrayImage {
            width: w as u32,
            height: h as u32,
            data,
        })
    }
    let first = t
        .track(&ImageInput {
            stamp_ns: 0,
            camera: 0,
            image: input(&a, w, h),
        })
        .expect("tracks");
    assert!(!first.features.is_empty());
    // Features move +12 px in u: the camera turned about -y by
    // atan(12 / 300) (camera now from before rotates +x rays to -x).
    let angle = (12.0f64 / 300.0).atan();
    let before_from_now = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, -angle, 0.0));
    t.predict_body_rotation(before_from_now);
    let r = t.pending_rotation.expect("a prediction is pending");
    let predicted = t.rotate_points(&r).expect("rotates");
    for (i, f) in first.features.iter().enumerate() {
        let q = predicted.get(i).expect("point");
        // The turn about y in closed form, at infinite depth.
        let [x, y] = f.normalized;
        let z = -x * angle.sin() + angle.cos();
        let (u, v) = (
            300.0 * (x * angle.cos() + angle.sin()) / z + 100.0,
            300.0 * y / z + 80.0,
        );
        assert!(
            (q.x as f64 - u).abs() < 1e-3 && (q.y as f64 - v).abs() < 1e-3,
            "{:?} predicted at {q:?}, not ({u}, {v})",
            f.pixel
        );
    }
    let second = t
        .track(&ImageInput {
            stamp_ns: 1,
            camera: 0,
            image: input(&b, w, h),
        })
        .expect("tracks");
    let moved: Vec<_> = second
        .features
        .iter()
        .filter_map(|f| {
            first
                .features
                .iter()
                .find(|g| g.track_id == f.track_id)
                .map(|g| f.pixel[0] - g.pixel[0])
        })
        .collect();
    assert!(
        moved.len() * 2 >= first.features.len(),
        "{} of {}",
        moved.len(),
        first.features.len()
    );
    assert!(moved.iter().all(|d| (d - 12.0).abs() < 0.5), "{moved:?}");
}

#[test]
fn ids_are_never_reused_after_a_reset() {
    let (w, h) = (160usize, 120usize);
    // A chequerboard gives corners everywhere.
    let pixels: Vec<u8> = (0..w * h)
        .map(|i| {
            if ((i % w) / 10 + (i / w) / 10) % 2 == 0 {
                40
            } else {
                220
            }
        })
        .collect();
    let k = CameraIntrinsics {
        width: w as u32,
        height: h as u32,
        ..CameraIntrinsics::euroc_cam0()
    };
    let mut t = KltTracker::new(0, k, KltConfig::default()).expect("tracker");
    let input = ImageInput {
        stamp_ns: 0,
        camera: 0,
        image: Some(GrayImage {
            width: w as u32,
            height: h as u32,
            data: &pixels,
        }),
    };
    let a = t.track(&input).expect("tracks");
    assert!(!a.features.is_empty());
    t.reset();
    let b = t.track(&input).expect("tracks");
    let max_a = a.features.iter().map(|f| f.track_id).max().expect("some");
    assert!(b.features.iter().all(|f| f.track_id > max_a));
}
