//! isfm's states as a ROS 2 bag: one MCAP file (profile `ros2`, schemas
//! in `ros2msg`, messages in `cdr`) with `/odom` (`nav_msgs/msg/Odometry`),
//! `/tf` (`odom → imu`) and `/tf_static` (`imu → cam{n}`), the messages
//! the ROS 2 bridge publishes ([`super::odometry`]), so that `rosbags`,
//! `ros2 bag play` and `evo_traj bag2` read isfm's trajectory.
//!
//! Every message's log time is its sensor stamp: a bag written after the
//! fact has no reception time, and tools that go by log time then still
//! see the trajectory's own timing. The camera mountings go out with the
//! first state that has them and again each [`STATIC_PERIOD_NS`] of sensor
//! time after, as the bridge republishes them.

use super::odometry::{
    self, Frames, ODOMETRY_MSGDEF, ODOMETRY_TYPE, TF_MESSAGE_MSGDEF, TF_MESSAGE_TYPE,
};
use crate::{Error, Result};
use isfm_proto::{Invalid, StateEstimate};
use std::collections::BTreeMap;
use std::io::BufWriter;
use std::path::Path;

/// Sensor time between two `/tf_static` messages, ns.
pub const STATIC_PERIOD_NS: i64 = 1_000_000_000;

/// What [`write_state_bag`] wrote.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StateBagReport {
    /// `/odom` messages (one per state written).
    pub odometry: usize,
    /// `/tf_static` messages.
    pub tf_static: usize,
    /// States left out, with their stamp and why.
    pub skipped: Vec<(i64, Invalid)>,
}

/// rosbag2's QoS of a topic (`offered_qos_profiles`), which `ros2 bag
/// play` republishes with: reliable, volatile for the streams; transient
/// local for `/tf_static`, as tf2's static broadcaster offers it.
fn qos(transient_local: bool) -> String {
    format!(
        "- history: 3\n  depth: 0\n  reliability: 1\n  durability: {}\n  deadline:\n    sec: 2147483647\n    nsec: 4294967295\n  lifespan:\n    sec: 2147483647\n    nsec: 4294967295\n  liveliness: 1\n  liveliness_lease_duration:\n    sec: 2147483647\n    nsec: 4294967295\n  avoid_ros_namespace_conventions: false\n",
        if transient_local { 1 } else { 2 }
    )
}

/// Writes `states` (in their order) to `path` as a ROS 2 bag in `frames`.
/// A state that cannot be published is left out and listed in the report.
pub fn write_state_bag(
    path: &Path,
    states: &[StateEstimate],
    frames: &Frames,
) -> Result<StateBagReport> {
    let bad = |e: mcap::McapError| Error::invalid(path, format!("writing the bag: {e}"));
    let file = std::fs::File::create(path).map_err(|e| Error::io(path, e))?;
    let mut w = mcap::WriteOptions::new()
        .profile("ros2")
        .create(BufWriter::new(file))
        .map_err(bad)?;
    let odom_schema = w
        .add_schema(ODOMETRY_TYPE, "ros2msg", ODOMETRY_MSGDEF.as_bytes())
        .map_err(bad)?;
    let tf_schema = w
        .add_schema(TF_MESSAGE_TYPE, "ros2msg", TF_MESSAGE_MSGDEF.as_bytes())
        .map_err(bad)?;
    let meta = |transient| BTreeMap::from([("offered_qos_profiles".to_owned(), qos(transient))]);
    let odom = w
        .add_channel(odom_schema, "/odom", "cdr", &meta(false))
        .map_err(bad)?;
    let tf = w
        .add_channel(tf_schema, "/tf", "cdr", &meta(false))
        .map_err(bad)?;
    let tf_static = w
        .add_channel(tf_schema, "/tf_static", "cdr", &meta(true))
        .map_err(bad)?;
    let mut report = StateBagReport::default();
    let mut sequence = 0u32;
    let mut last_static: Option<i64> = None;
    for s in states {
        let messages = odometry::odometry(s, frames).and_then(|o| {
            Ok((
                o,
                odometry::body_transform(s, frames)?,
                odometry::camera_transforms(s, frames)?,
            ))
        });
        let (o, body, cams) = match messages {
            Ok(m) => m,
            Err(e) => {
                report.skipped.push((s.stamp_ns, e));
                continue;
            }
        };
        // Checked non-negative by the conversion.
        let time = u64::try_from(s.stamp_ns).unwrap_or(0);
        let due = last_static.is_none_or(|t| s.stamp_ns - t >= STATIC_PERIOD_NS);
        let mut out = vec![(odom, o.encode()), (tf, body.encode())];
        if !cams.transforms.is_empty() && due {
            out.push((tf_static, cams.encode()));
            last_static = Some(s.stamp_ns);
            report.tf_static += 1;
        }
        for (channel_id, data) in out {
            let header = mcap::records::MessageHeader {
                channel_id,
                sequence,
                log_time: time,
                publish_time: time,
            };
            w.write_to_known_channel(&header, &data).map_err(bad)?;
            sequence = sequence.wrapping_add(1);
        }
        report.odometry += 1;
    }
    w.finish().map_err(bad)?;
    Ok(report)
}
