//! Property tests: any value of every message type survives encode/decode
//! unchanged.

use isfm_proto::state::StatusFlags;
use isfm_proto::*;
use proptest::prelude::*;

fn real() -> impl Strategy<Value = f64> {
    prop_oneof![
        proptest::num::f64::NORMAL | proptest::num::f64::ZERO | proptest::num::f64::SUBNORMAL,
        -1e3..1e3f64,
    ]
}

fn v3() -> impl Strategy<Value = [f64; 3]> {
    [real(), real(), real()]
}

fn pose() -> impl Strategy<Value = Pose> {
    (v3(), [real(), real(), real(), real()]).prop_map(|(t, q)| Pose {
        translation: t,
        rotation: Quat {
            w: q[0],
            x: q[1],
            y: q[2],
            z: q[3],
        },
    })
}

fn roundtrip<T: Message + PartialEq + std::fmt::Debug>(seq: u64, msg: &T) {
    let bytes = encode(seq, msg).expect("encodes");
    let back = decode::<T>(&bytes).expect("decodes");
    assert_eq!(&back.payload, msg);
    assert_eq!(back.header.seq, seq);
}

proptest! {
    #[test]
    fn imu(stamp in any::<i64>(), g in v3(), a in v3(), seq in any::<u64>()) {
        roundtrip(seq, &ImuSample { stamp_ns: stamp, gyro_rad_s: g, accel_m_s2: a });
    }

    #[test]
    fn image(stamp in any::<i64>(), cam in any::<u8>(), w in 0u32..64, h in 0u32..64,
             data in proptest::collection::vec(any::<u8>(), 0..4096)) {
        roundtrip(0, &CameraImage {
            stamp_ns: stamp, camera: cam, width: w, height: h, format: PixelFormat::Mono8, data,
        });
    }

    #[test]
    fn features(stamp in any::<i64>(), cam in any::<u8>(),
                f in proptest::collection::vec((any::<u64>(), real(), real(), real(), real()), 0..300)) {
        roundtrip(9, &FeatureFrame {
            stamp_ns: stamp,
            camera: cam,
            features: f.into_iter().map(|(id, u, v, x, y)| Feature {
                track_id: id, pixel: [u, v], normalized: [x, y],
            }).collect(),
        });
    }

    #[test]
    fn state(stamp in any::<i64>(), p in pose(), vs in proptest::collection::vec(v3(), 6),
             cams in proptest::collection::vec((any::<u8>(), pose()), 0..4),
             cov in proptest::collection::vec(real(), 0..100), n in any::<u32>(), flags in any::<u32>()) {
        roundtrip(1, &StateEstimate {
            stamp_ns: stamp,
            world_from_body: p,
            velocity_world_m_s: vs[0],
            angular_velocity_body_rad_s: vs[1],
            acceleration_world_m_s2: vs[2],
            gravity_world_m_s2: vs[3],
            gyro_bias_rad_s: vs[4],
            accel_bias_m_s2: vs[5],
            cameras: cams.into_iter().map(|(c, p)| CameraExtrinsics { camera: c, body_from_camera: p }).collect(),
            time_offset_s: 0.0,
            time_offset_sigma_s: 0.0,
            covariance: Covariance { dim: (cov.len() as f64).sqrt() as u32, data: cov },
            num_points: n,
            flags: StatusFlags(flags),
        });
    }

    #[test]
    fn calibration(stamp in any::<i64>(), p in pose(), s in v3(), t in v3(), k in [real(), real(), real(), real()],
                   with_intrinsics in any::<bool>(), fisheye in any::<bool>()) {
        let distortion = if fisheye {
            Distortion::Equidistant { k1: k[0], k2: k[1], k3: k[2], k4: k[3] }
        } else {
            Distortion::RadTan { k1: k[0], k2: k[1], p1: k[2], p2: k[3] }
        };
        roundtrip(2, &CalibrationEstimate {
            stamp_ns: stamp,
            cameras: vec![CameraCalibration {
                camera: 0,
                intrinsics: with_intrinsics.then_some(CameraIntrinsics {
                    width: 752, height: 480, fx: k[0], fy: k[1], cx: k[2], cy: k[3], distortion,
                }),
                body_from_camera: p,
                rotation_sigma_rad: s,
                translation_sigma_m: t,
            }],
            gravity_world_m_s2: s,
            gravity_sigma_m_s2: t,
            time_offset_s: 0.0,
            time_offset_sigma_s: 0.0,
            flags: StatusFlags(3),
        });
    }

    #[test]
    fn groundtruth(stamp in any::<i64>(), p in pose(), vs in proptest::collection::vec(v3(), 5)) {
        roundtrip(3, &GroundTruth {
            stamp_ns: stamp, world_from_body: p, velocity_world_m_s: vs[0],
            angular_velocity_body_rad_s: vs[1], gyro_bias_rad_s: vs[2], accel_bias_m_s2: vs[3],
            gravity_world_m_s2: vs[4],
        });
    }

    #[test]
    fn health(stamp in any::<i64>(), name in "[a-z-]{1,20}", counts in proptest::collection::vec(("[a-z_]{1,20}", any::<u64>()), 0..8),
              status in ".{0,80}") {
        let cc: Vec<CauseCount> = counts.into_iter().map(|(c, n)| CauseCount { cause: c, count: n }).collect();
        roundtrip(4, &Health {
            stamp_ns: stamp, service: name, uptime_ms: 5, received: 6, published: 7,
            dropped: cc.clone(), invalid: cc, status,
        });
    }

    #[test]
    fn metrics(stamp in any::<i64>(), pairs in any::<u64>(), xs in proptest::collection::vec(proptest::option::of(real()), 8)) {
        roundtrip(5, &Metrics {
            stamp_ns: stamp, pairs, ate_rmse_m: xs[0], ate_rot_deg: xs[1], position_error_m: xs[2],
            nees_pos: xs[3], nees_rot: xs[4], calib_rot_err_deg: xs[5], calib_trans_err_m: xs[6],
            gravity_dir_err_deg: xs[7],
        });
    }

    #[test]
    fn points(stamp in any::<i64>(), ps in proptest::collection::vec((any::<u8>(), any::<u64>(), v3(), real()), 0..20)) {
        roundtrip(6, &MapPoints {
            stamp_ns: stamp,
            points: ps.into_iter().map(|(camera, track_id, p, s)| MapPoint {
                camera, track_id, position_world_m: p, log_depth_sigma: s,
            }).collect(),
        });
    }
}
