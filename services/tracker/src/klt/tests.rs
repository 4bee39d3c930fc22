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
        KltConfig {
            fb_fine_only_px: -1.0,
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

/// A smooth random texture (seeded): values on a 6 px lattice, bilinearly
/// interpolated, read `shift` px to the left so the content moves right.
fn texture(w: usize, h: usize, shift: usize) -> Vec<u8> {
    assert!(shift <= 64);
    let (cols, rows) = ((w + 64) / 6 + 2, h / 6 + 2);
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let lattice: Vec<f64> = (0..cols * rows)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state % 200) as f64 + 28.0
        })
        .collect();
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w + 64 - shift) as f64 / 6.0, (i / w) as f64 / 6.0);
            let (x0, y0) = (x.floor() as usize, y.floor() as usize);
            let (fx, fy) = (x - x0 as f64, y - y0 as f64);
            let at = |c: usize, r: usize| lattice[r * cols + c];
            let top = at(x0, y0) * (1.0 - fx) + at(x0 + 1, y0) * fx;
            let bottom = at(x0, y0 + 1) * (1.0 - fx) + at(x0 + 1, y0 + 1) * fx;
            (top * (1.0 - fy) + bottom * fy).round() as u8
        })
        .collect()
}

/// A `w`×`h` grey image of camera 0 at `stamp_ns`.
fn camera0(data: &[u8], w: usize, h: usize, stamp_ns: i64) -> ImageInput<'_> {
    ImageInput {
        stamp_ns,
        camera: 0,
        image: Some(GrayImage {
            width: w as u32,
            height: h as u32,
            data,
        }),
    }
}

/// Tracks of one pair of textures `shift` px apart with `config`: the
/// first frame's features and the second's.
fn track_pair(config: KltConfig, shift: usize) -> (FeatureFrame, FeatureFrame) {
    let (w, h) = (240usize, 180usize);
    let k = CameraIntrinsics {
        width: w as u32,
        height: h as u32,
        ..CameraIntrinsics::euroc_cam0()
    };
    let config = KltConfig {
        border_px: 11,
        geometric_check: GeometricCheck::None,
        ..config
    };
    let mut t = KltTracker::new(0, k, config).expect("tracker");
    let mut frame =
        |data: &[u8], stamp_ns| t.track(&camera0(data, w, h, stamp_ns)).expect("tracks");
    let first = frame(&texture(w, h, 0), 0);
    let second = frame(&texture(w, h, shift), 1);
    (first, second)
}

#[test]
fn a_short_way_back_is_checked_on_the_tracked_image_alone_with_the_same_result() {
    let whole = KltConfig {
        fb_fine_only_px: 0.0,
        ..KltConfig::default()
    };
    // One pixel, within a limit of two: every way back is short, and the
    // answers are the whole pyramid's.
    let short = KltConfig {
        fb_fine_only_px: 2.0,
        ..KltConfig::default()
    };
    let (_, a) = track_pair(short, 1);
    let (_, b) = track_pair(whole.clone(), 1);
    assert!(a.features.len() > 50, "{} features", a.features.len());
    assert_eq!(a.features.len(), b.features.len());
    for (f, g) in a.features.iter().zip(&b.features) {
        assert_eq!(f.track_id, g.track_id);
        assert!((f.pixel[0] - g.pixel[0]).abs() < 1e-3 && (f.pixel[1] - g.pixel[1]).abs() < 1e-3);
    }
    // Fifteen pixels: too far for the tracked image alone, so those ways
    // back go through the pyramid, and the tracks live as with it.
    let survivors = |config: KltConfig| {
        let (first, second) = track_pair(config, 15);
        let kept = second
            .features
            .iter()
            .filter(|f| first.features.iter().any(|g| g.track_id == f.track_id))
            .count();
        (kept, first.features.len())
    };
    let (kept, of) = survivors(KltConfig::default());
    let (kept_whole, _) = survivors(whole);
    assert!(kept * 2 >= of, "{kept} of {of} kept");
    assert!(kept + 2 >= kept_whole, "{kept} against {kept_whole}");
    // Were they searched on the tracked image alone, most would fail.
    let (kept_fine, _) = survivors(KltConfig {
        fb_fine_only_px: 100.0,
        ..KltConfig::default()
    });
    assert!(
        kept_fine * 3 < kept,
        "{kept_fine} of {of} kept on one level, {kept} by the split"
    );
}

#[test]
fn a_prediction_worse_than_none_is_counted() {
    // The texture moves 4 px right; a gyro turn that predicts it, and one
    // that predicts 4 px left.
    let (w, h) = (240usize, 180usize);
    let k = CameraIntrinsics {
        width: w as u32,
        height: h as u32,
        fx: 300.0,
        fy: 300.0,
        cx: 120.0,
        cy: 90.0,
        distortion: isfm_proto::Distortion::RadTan {
            k1: 0.0,
            k2: 0.0,
            p1: 0.0,
            p2: 0.0,
        },
    };
    let stats = |angle: f64| {
        let config = KltConfig {
            border_px: 11,
            geometric_check: GeometricCheck::None,
            ..KltConfig::default()
        };
        let mut t = KltTracker::new(0, k, config)
            .expect("tracker")
            .with_body_from_camera(UnitQuaternion::identity());
        for (stamp_ns, shift) in [(0, 0), (1, 4)] {
            let data = texture(w, h, shift);
            if stamp_ns > 0 {
                t.predict_body_rotation(UnitQuaternion::from_scaled_axis(Vector3::new(
                    0.0, -angle, 0.0,
                )));
            }
            t.track(&camera0(&data, w, h, stamp_ns)).expect("tracks");
        }
        t.stats()
    };
    let angle = (4.0f64 / 300.0).atan();
    let right = stats(angle);
    assert!(right.predicted > 100, "{right:?}");
    assert_eq!(right.predicted_worse, 0, "{right:?}");
    let wrong = stats(-angle);
    assert!(
        wrong.predicted_worse * 10 >= wrong.predicted * 9,
        "{wrong:?}"
    );
    // One frame of each is enough to judge with a hundred tracks.
    assert!(right.prediction_hurts().is_none());
    assert!(wrong.prediction_hurts().is_some());
}
