//! One fixed, fully populated message of every type, shared by the wire
//! tests.

use isfm_proto::state::StatusFlags;
use isfm_proto::*;

pub fn imu() -> ImuSample {
    ImuSample {
        stamp_ns: 1_403_715_273_262_142_976,
        gyro_rad_s: [-0.002, 0.0175, 0.0775],
        accel_m_s2: [9.0875, 0.1308, -3.6938],
    }
}

pub fn image() -> CameraImage {
    CameraImage {
        stamp_ns: 1_000,
        camera: 1,
        width: 3,
        height: 2,
        format: PixelFormat::Mono8,
        data: vec![0, 1, 2, 253, 254, 255],
    }
}

pub fn features() -> FeatureFrame {
    FeatureFrame {
        stamp_ns: 50_000_000,
        camera: 0,
        features: vec![
            Feature {
                track_id: 7,
                pixel: [367.25, 248.5],
                normalized: [0.0, 0.001],
            },
            Feature {
                track_id: 300,
                pixel: [10.0, 470.0],
                normalized: [-0.75, 0.5],
            },
        ],
    }
}

fn pose() -> Pose {
    Pose {
        translation: [0.5, -0.25, 2.0],
        rotation: Quat {
            w: 0.5,
            x: 0.5,
            y: -0.5,
            z: 0.5,
        },
    }
}

pub fn state() -> StateEstimate {
    StateEstimate {
        stamp_ns: 123_456_789,
        world_from_body: pose(),
        velocity_world_m_s: [1.0, 2.0, 3.0],
        angular_velocity_body_rad_s: [0.125, 0.0, -0.125],
        acceleration_world_m_s2: [0.0, 0.5, 0.0],
        gravity_world_m_s2: [0.0, 0.0, -9.81],
        gyro_bias_rad_s: [0.001, 0.002, 0.003],
        accel_bias_m_s2: [0.01, 0.02, 0.03],
        cameras: vec![CameraExtrinsics {
            camera: 0,
            body_from_camera: Pose::IDENTITY,
        }],
        time_offset_s: 0.0125,
        time_offset_sigma_s: 0.001,
        covariance: Covariance {
            dim: 2,
            data: vec![1.0, 0.5, 0.5, 2.0],
        },
        num_points: 42,
        flags: StatusFlags::VISION_LOST | StatusFlags::GRAVITY_UNCONVERGED,
    }
}

pub fn calibration() -> CalibrationEstimate {
    CalibrationEstimate {
        stamp_ns: 2_000_000_000,
        cameras: vec![CameraCalibration {
            camera: 0,
            intrinsics: Some(CameraIntrinsics {
                width: 752,
                height: 480,
                fx: 458.5,
                fy: 457.25,
                cx: 367.0,
                cy: 248.0,
                distortion: Distortion::RadTan {
                    k1: -0.25,
                    k2: 0.0625,
                    p1: 0.0,
                    p2: 0.0,
                },
            }),
            body_from_camera: pose(),
            rotation_sigma_rad: [0.001, 0.002, 0.003],
            translation_sigma_m: [0.01, 0.02, 0.03],
        }],
        gravity_world_m_s2: [0.1, -0.2, -9.8],
        gravity_sigma_m_s2: [0.01, 0.01, 0.001],
        time_offset_s: 0.0125,
        time_offset_sigma_s: 0.001,
        flags: StatusFlags::CALIB_TRANSLATION_UNCONVERGED,
    }
}

pub fn groundtruth() -> GroundTruth {
    GroundTruth {
        stamp_ns: 5,
        world_from_body: pose(),
        velocity_world_m_s: [0.0, 2.75, 0.0],
        angular_velocity_body_rad_s: [0.0, 0.0, 0.25],
        gyro_bias_rad_s: [0.0; 3],
        accel_bias_m_s2: [0.0; 3],
        gravity_world_m_s2: [0.0, 0.0, -9.81],
    }
}

pub fn health() -> Health {
    Health {
        stamp_ns: 77,
        service: "estimator".into(),
        uptime_ms: 1_500,
        received: 1_000,
        published: 990,
        dropped: vec![CauseCount {
            cause: "late".into(),
            count: 3,
        }],
        invalid: vec![CauseCount {
            cause: "malformed_payload".into(),
            count: 7,
        }],
        status: "running".into(),
    }
}

pub fn metrics() -> Metrics {
    Metrics {
        stamp_ns: 9,
        pairs: 100,
        ate_rmse_m: Some(0.05),
        ate_rot_deg: Some(0.5),
        position_error_m: None,
        nees_pos: Some(3.1),
        nees_rot: Some(2.9),
        calib_rot_err_deg: Some(0.1),
        calib_trans_err_m: Some(0.004),
        gravity_dir_err_deg: None,
    }
}

pub fn points() -> MapPoints {
    MapPoints {
        stamp_ns: 10,
        points: vec![MapPoint {
            camera: 1,
            track_id: 300,
            position_world_m: [1.5, -2.0, 0.25],
            log_depth_sigma: 0.125,
        }],
    }
}
