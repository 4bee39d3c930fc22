//! What the live view shows, channel by channel, and how often.
//!
//! | channel | schema | sent |
//! | --- | --- | --- |
//! | `/isfm/{v}/pose` | `foxglove.PoseInFrame` | every state |
//! | `/isfm/{v}/tf` | `foxglove.FrameTransform` (`isfm_world` → `isfm_imu`) | every state |
//! | `/isfm/{v}/trajectory` | `foxglove.SceneUpdate`, a line strip | every 0.5 s of sensor time |
//! | `/isfm/{v}/covariance` | `foxglove.SceneUpdate`, the position's 3σ ellipsoid | every 0.1 s |
//! | `/isfm/{v}/points` | `foxglove.PointCloud` (x, y, z, sigma) | every 0.1 s: `isfm run`'s own, or the estimator's `points` topic |
//! | `/isfm/{v}/calibration` | `isfm.CalibrationConvergence` | every 0.1 s |
//! | `/isfm/{v}/metrics` | `isfm.Metrics` | each of the validator's |
//! | `/isfm/{v}/groundtruth/pose` | `foxglove.PoseInFrame` | each sample |
//!
//! The pose, transform and ground truth are the recording's messages
//! (`isfm_logger::foxglove`), on the recording's topics. The slower
//! channels are paced by sensor time, so that a flat-out run sends them
//! as often per simulated second as a real-time one, and the view stays
//! in step with the recording; nothing is encoded for a channel no client
//! subscribes to.

use crate::protocol::Channel;
use crate::scene::{self, CameraConvergence};
use crate::server::LiveHandle;
use isfm_logger::foxglove::{self, GROUNDTRUTH_FRAME, WORLD_FRAME};
use isfm_proto::state::cov_index;
use isfm_proto::{Metrics, Pose, StateEstimate};
use nalgebra::{Isometry3, Matrix3, Vector3};

/// The channel ids, fixed so that a client's layout keeps its
/// subscriptions across runs.
pub mod ids {
    /// The IMU pose.
    pub const POSE: u32 = 1;
    /// The world → IMU transform.
    pub const TF: u32 = 2;
    /// The trajectory so far.
    pub const TRAJECTORY: u32 = 3;
    /// The position covariance.
    pub const COVARIANCE: u32 = 4;
    /// The points in the state.
    pub const POINTS: u32 = 5;
    /// The calibration's convergence.
    pub const CALIBRATION: u32 = 6;
    /// The validator's metrics.
    pub const METRICS: u32 = 7;
    /// The ground truth's pose.
    pub const GROUNDTRUTH: u32 = 8;
}

/// Sensor time between two covariance, calibration and point messages.
const DETAIL_PERIOD_NS: i64 = 100_000_000;
/// Sensor time between two trajectory messages (each carries the whole
/// path).
const TRAJECTORY_PERIOD_NS: i64 = 500_000_000;
/// The trajectory keeps a point every this far, m.
const TRAJECTORY_SPACING_M: f64 = 0.01;
/// At this many points the trajectory keeps every other one, so that a
/// long run's message stays under a megabyte.
const TRAJECTORY_MAX_POINTS: usize = 10_000;

/// The channels of `vehicle`'s live view, as advertised.
pub fn channels(vehicle: &str) -> Vec<Channel> {
    let ch = |id: u32, topic: &str, (name, schema): (&str, String)| Channel {
        id,
        topic: format!("/isfm/{vehicle}/{topic}"),
        schema_name: name.to_owned(),
        schema,
    };
    let fixed = |(n, s): (&'static str, &'static str)| (n, s.to_owned());
    vec![
        ch(ids::POSE, "pose", fixed(foxglove::POSE_IN_FRAME)),
        ch(ids::TF, "tf", fixed(foxglove::FRAME_TRANSFORM)),
        ch(ids::TRAJECTORY, "trajectory", scene::scene_update_schema()),
        ch(ids::COVARIANCE, "covariance", scene::scene_update_schema()),
        ch(ids::POINTS, "points", fixed(foxglove::POINT_CLOUD)),
        ch(ids::CALIBRATION, "calibration", scene::calibration_schema()),
        ch(ids::METRICS, "metrics", scene::metrics_schema()),
        ch(
            ids::GROUNDTRUTH,
            "groundtruth/pose",
            fixed(foxglove::POSE_IN_FRAME),
        ),
    ]
}

/// What the view compares the estimate with, where it is known.
#[derive(Clone, Debug, Default)]
pub struct Reference {
    /// Each camera's true (or reference) camera-to-IMU transform.
    pub body_from_camera: Vec<(u8, Isometry3<f64>)>,
    /// The true camera-IMU time offset, s.
    pub time_offset_s: Option<f64>,
}

/// The producer's side of a live view: turns states into the channels'
/// messages and hands them to the server.
pub struct LiveView {
    handle: LiveHandle,
    vehicle: String,
    reference: Reference,
    trajectory: Vec<[f64; 3]>,
    last_trajectory_ns: i64,
    last_detail_ns: i64,
    last_points_ns: i64,
}

impl LiveView {
    /// A view of `vehicle` on `handle`'s server (whose channels are
    /// [`channels`] of the same vehicle).
    pub fn new(handle: LiveHandle, vehicle: &str, reference: Reference) -> LiveView {
        LiveView {
            handle,
            vehicle: vehicle.to_owned(),
            reference,
            trajectory: Vec::new(),
            last_trajectory_ns: i64::MIN,
            last_detail_ns: i64::MIN,
            last_points_ns: i64::MIN,
        }
    }

    /// The server's handle (for its counters).
    pub fn handle(&self) -> &LiveHandle {
        &self.handle
    }

    fn send(&self, channel: u32, stamp_ns: i64, msg: &serde_json::Value) {
        self.handle
            .publish(channel, stamp_ns, msg.to_string().as_bytes());
    }

    /// The IMU pose at `stamp_ns`: the pose and transform channels, and
    /// the trajectory.
    pub fn pose(&mut self, stamp_ns: i64, world_from_body: &Isometry3<f64>) {
        let (want_pose, want_tf) = (self.handle.wants(ids::POSE), self.handle.wants(ids::TF));
        if want_pose || want_tf {
            let pose = Pose::from_nalgebra(world_from_body);
            for d in foxglove::from_body_pose(&self.vehicle, stamp_ns, &pose) {
                let id = if d.topic.ends_with("/tf") {
                    ids::TF
                } else {
                    ids::POSE
                };
                if self.handle.wants(id) {
                    self.handle.publish(id, stamp_ns, &d.data);
                }
            }
        }
        // The path is kept whether or not anyone watches now, so that a
        // client that connects late sees it from the start.
        let p = world_from_body.translation.vector;
        let far = self
            .trajectory
            .last()
            .is_none_or(|q| (Vector3::from(*q) - p).norm() >= TRAJECTORY_SPACING_M);
        if far && p.iter().all(|v| v.is_finite()) {
            self.trajectory.push(p.into());
            if self.trajectory.len() > TRAJECTORY_MAX_POINTS {
                let mut keep = false;
                self.trajectory.retain(|_| {
                    keep = !keep;
                    keep
                });
            }
        }
        if due(&mut self.last_trajectory_ns, stamp_ns, TRAJECTORY_PERIOD_NS)
            && self.handle.wants(ids::TRAJECTORY)
        {
            let msg = scene::trajectory(stamp_ns, WORLD_FRAME, &self.trajectory);
            self.send(ids::TRAJECTORY, stamp_ns, &msg);
        }
    }

    /// A whole state: its pose (as [`LiveView::pose`]) and, paced, its
    /// position covariance and calibration.
    pub fn state(&mut self, s: &StateEstimate) {
        let Some(world_from_body) = s.world_from_body.to_nalgebra() else {
            return;
        };
        self.pose(s.stamp_ns, &world_from_body);
        if !due(&mut self.last_detail_ns, s.stamp_ns, DETAIL_PERIOD_NS) {
            return;
        }
        if self.handle.wants(ids::COVARIANCE) {
            if let Some(block) = s.covariance.block(cov_index::POSITION, 3) {
                let cov = Matrix3::from_row_slice(&block);
                let p = world_from_body.translation.vector;
                if let Some(msg) = scene::covariance_ellipsoid(s.stamp_ns, WORLD_FRAME, &p, &cov) {
                    self.send(ids::COVARIANCE, s.stamp_ns, &msg);
                }
            }
        }
        if self.handle.wants(ids::CALIBRATION) {
            let msg = self.calibration(s);
            self.send(ids::CALIBRATION, s.stamp_ns, &msg);
        }
    }

    fn calibration(&self, s: &StateEstimate) -> serde_json::Value {
        let cov = &s.covariance;
        let max = |v: [f64; 3]| v.into_iter().fold(f64::NAN, f64::max);
        let cameras: Vec<CameraConvergence> = s
            .cameras
            .iter()
            .enumerate()
            .filter_map(|(k, c)| {
                let est = c.body_from_camera.to_nalgebra()?;
                let base = cov_index::CAMERAS + 6 * k;
                let error = self
                    .reference
                    .body_from_camera
                    .iter()
                    .find(|(n, _)| *n == c.camera)
                    .map(|(_, truth)| isfm_validator::calib_errors(&est, truth));
                Some(CameraConvergence {
                    camera: c.camera,
                    body_from_camera: est,
                    rotation_sigma_rad: max(cov.sigma3(base)),
                    translation_sigma_m: max(cov.sigma3(base + 3)),
                    error,
                })
            })
            .collect();
        scene::calibration(
            s.stamp_ns,
            &cameras,
            (s.time_offset_s, s.time_offset_sigma_s),
            self.reference
                .time_offset_s
                .map(|t| (s.time_offset_s - t).abs()),
            s.num_points,
            &s.flags.names(),
        )
    }

    /// The points in the state (world frame, m, with the 1σ of their
    /// log-depth), paced as the covariance.
    pub fn points(&mut self, stamp_ns: i64, points: &[([f64; 3], f64)]) {
        if due(&mut self.last_points_ns, stamp_ns, DETAIL_PERIOD_NS)
            && self.handle.wants(ids::POINTS)
        {
            let msg = scene::point_cloud(stamp_ns, WORLD_FRAME, points);
            self.send(ids::POINTS, stamp_ns, &msg);
        }
    }

    /// The validator's running metrics.
    pub fn metrics(&mut self, m: &Metrics) {
        if self.handle.wants(ids::METRICS) {
            self.send(ids::METRICS, m.stamp_ns, &scene::metrics(m));
        }
    }

    /// A ground-truth pose: in the estimator's world (`isfm_world`) when
    /// `in_estimator_world`, else in the ground truth's own
    /// (`groundtruth_world`, as the recording has it).
    pub fn groundtruth(
        &mut self,
        stamp_ns: i64,
        world_from_body: &Isometry3<f64>,
        in_estimator_world: bool,
    ) {
        if !self.handle.wants(ids::GROUNDTRUTH) {
            return;
        }
        let frame = if in_estimator_world {
            WORLD_FRAME
        } else {
            GROUNDTRUTH_FRAME
        };
        let msg = serde_json::json!({
            "timestamp": foxglove::time(stamp_ns),
            "frame_id": frame,
            "pose": foxglove::pose(&Pose::from_nalgebra(world_from_body)),
        });
        self.send(ids::GROUNDTRUTH, stamp_ns, &msg);
    }
}

/// Whether `period` of sensor time has passed since `*last`, which it
/// then moves to `now` (time going backwards, a restart, counts as due).
fn due(last: &mut i64, now: i64, period: i64) -> bool {
    if *last == i64::MIN || now < *last || now - *last >= period {
        *last = now;
        true
    } else {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn channel_ids_are_unique_and_topics_are_the_recording_s() {
        let ch = channels("demo");
        let mut ids: Vec<u32> = ch.iter().map(|c| c.id).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), ch.len());
        let topic = |id| ch.iter().find(|c| c.id == id).map(|c| c.topic.as_str());
        // The same topics as the logger's Foxglove channels.
        let vehicle = isfm_proto::VehicleId::new("demo").unwrap();
        let recorded = foxglove::from_state(
            vehicle.as_str(),
            &isfm_proto::StateEstimate {
                stamp_ns: 0,
                world_from_body: Pose::from_nalgebra(&Isometry3::identity()),
                velocity_world_m_s: [0.0; 3],
                angular_velocity_body_rad_s: [0.0; 3],
                acceleration_world_m_s2: [0.0; 3],
                gravity_world_m_s2: [0.0; 3],
                gyro_bias_rad_s: [0.0; 3],
                accel_bias_m_s2: [0.0; 3],
                cameras: vec![],
                time_offset_s: 0.0,
                time_offset_sigma_s: 0.0,
                covariance: Default::default(),
                num_points: 0,
                flags: Default::default(),
            },
        );
        assert_eq!(topic(ids::POSE), Some(recorded[0].topic.as_str()));
        assert_eq!(topic(ids::TF), Some(recorded[1].topic.as_str()));
        assert_eq!(topic(ids::GROUNDTRUTH), Some("/isfm/demo/groundtruth/pose"));
    }

    #[test]
    fn pacing_is_by_sensor_time() {
        let mut last = i64::MIN;
        assert!(due(&mut last, 0, 100));
        assert!(!due(&mut last, 99, 100));
        assert!(due(&mut last, 100, 100));
        assert!(due(&mut last, 50, 100), "time going back starts over");
    }
}
