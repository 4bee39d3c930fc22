//! Message builders shared by the integration tests.

use isfm_proto::{CameraExtrinsics, Covariance, GroundTruth, Pose, StateEstimate, StatusFlags};
use nalgebra::{Isometry3, Vector3};

/// Ground truth with only the pose and gravity set.
pub fn ground_truth(
    stamp_ns: i64,
    world_from_body: &Isometry3<f64>,
    gravity: [f64; 3],
) -> GroundTruth {
    GroundTruth {
        stamp_ns,
        world_from_body: Pose::from_nalgebra(world_from_body),
        velocity_world_m_s: [0.0; 3],
        angular_velocity_body_rad_s: [0.0; 3],
        gyro_bias_rad_s: [0.0; 3],
        accel_bias_m_s2: [0.0; 3],
        gravity_world_m_s2: gravity,
    }
}

/// A state with only the pose, gravity, cameras and covariance set.
pub fn state(
    stamp_ns: i64,
    world_from_body: &Isometry3<f64>,
    gravity: &Vector3<f64>,
    cameras: Vec<CameraExtrinsics>,
    covariance: Covariance,
) -> StateEstimate {
    StateEstimate {
        stamp_ns,
        world_from_body: Pose::from_nalgebra(world_from_body),
        velocity_world_m_s: [0.0; 3],
        angular_velocity_body_rad_s: [0.0; 3],
        acceleration_world_m_s2: [0.0; 3],
        gravity_world_m_s2: (*gravity).into(),
        gyro_bias_rad_s: [0.0; 3],
        accel_bias_m_s2: [0.0; 3],
        cameras,
        time_offset_s: 0.0,
        time_offset_sigma_s: 0.0,
        covariance,
        num_points: 0,
        flags: StatusFlags::empty(),
    }
}
