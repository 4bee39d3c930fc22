//! isfm's states as a ROS 2 bag: one MCAP file (profile `ros2`, schemas
//! in `ros2msg`, messages in `cdr`) with `/odom` (`nav_msgs/msg/Odometry`),
//! `/tf` (`odom → imu`), `/tf_static` (`imu → cam{n}`) and `/points`
//! (`sensor_msgs/msg/PointCloud2`, the points in the state), the messages
//! the ROS 2 bridge publishes ([`super::odometry`], [`super::points`]), so
//! that `rosbags`, `ros2 bag play`, RViz and `evo_traj bag2` read isfm's
//! trajectory and map.
//!
//! Every message's log time is its sensor stamp: a bag written after the
//! fact has no reception time, and tools that go by log time then still
//! see the trajectory's own timing. The camera mountings go out with the
//! first state that has them and again each [`STATIC_PERIOD_NS`] of sensor
//! time after, as the bridge republishes them.

use super::odometry::{
    self, Frames, ODOMETRY_MSGDEF, ODOMETRY_TYPE, TF_MESSAGE_MSGDEF, TF_MESSAGE_TYPE,
};
use super::points::{self, POINT_CLOUD2_MSGDEF, POINT_CLOUD2_TYPE};
use crate::{Error, Result};
use isfm_proto::{Invalid, MapPoints, StateEstimate};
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
    /// `/points` messages.
    pub point_clouds: usize,
    /// Points with a non-finite position, left out of their cloud.
    pub points_left_out: usize,
    /// States and point sets left out, with their stamp and why.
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

/// An MCAP writer that numbers its messages and stamps them with their
/// sensor time.
struct Out<'a> {
    w: mcap::Writer<BufWriter<std::fs::File>>,
    sequence: u32,
    path: &'a Path,
}

/// Why writing the bag at `path` failed.
fn bag_error(path: &Path, e: mcap::McapError) -> Error {
    Error::invalid(path, format!("writing the bag: {e}"))
}

impl Out<'_> {
    fn put(&mut self, channel_id: u16, stamp_ns: i64, data: &[u8]) -> Result<()> {
        // Checked non-negative by the conversions to ROS messages.
        let time = u64::try_from(stamp_ns).unwrap_or(0);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: time,
            publish_time: time,
        };
        self.sequence = self.sequence.wrapping_add(1);
        self.w
            .write_to_known_channel(&header, data)
            .map_err(|e| bag_error(self.path, e))
    }

    fn cloud(
        &mut self,
        channel_id: u16,
        p: &MapPoints,
        frames: &Frames,
        report: &mut StateBagReport,
    ) -> Result<()> {
        match points::point_cloud(p, frames) {
            Ok(c) => {
                self.put(channel_id, p.stamp_ns, &c.cloud.encode())?;
                report.point_clouds += 1;
                report.points_left_out += c.left_out;
            }
            Err(e) => report.skipped.push((p.stamp_ns, e)),
        }
        Ok(())
    }
}

/// Writes `states` and `points` to `path` as a ROS 2 bag in `frames`,
/// each in its order, the two merged by stamp (a state before the points
/// of its own instant). A state or point set that cannot be published is
/// left out and listed in the report.
pub fn write_state_bag(
    path: &Path,
    states: &[StateEstimate],
    points: &[MapPoints],
    frames: &Frames,
) -> Result<StateBagReport> {
    let bad = |e| bag_error(path, e);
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
    // No /points channel for a recording without points; the channel id
    // is then never used, since only points are written to it.
    let cloud = if points.is_empty() {
        0
    } else {
        let schema = w
            .add_schema(POINT_CLOUD2_TYPE, "ros2msg", POINT_CLOUD2_MSGDEF.as_bytes())
            .map_err(bad)?;
        w.add_channel(schema, "/points", "cdr", &meta(false))
            .map_err(bad)?
    };
    let mut out = Out {
        w,
        sequence: 0,
        path,
    };
    let mut report = StateBagReport::default();
    let mut pending = points.iter().peekable();
    let mut last_static: Option<i64> = None;
    for s in states {
        while let Some(p) = pending.next_if(|p| p.stamp_ns < s.stamp_ns) {
            out.cloud(cloud, p, frames, &mut report)?;
        }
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
        let due = last_static.is_none_or(|t| s.stamp_ns - t >= STATIC_PERIOD_NS);
        out.put(odom, s.stamp_ns, &o.encode())?;
        out.put(tf, s.stamp_ns, &body.encode())?;
        if !cams.transforms.is_empty() && due {
            out.put(tf_static, s.stamp_ns, &cams.encode())?;
            last_static = Some(s.stamp_ns);
            report.tf_static += 1;
        }
        report.odometry += 1;
    }
    for p in pending {
        out.cloud(cloud, p, frames, &mut report)?;
    }
    out.w.finish().map_err(bad)?;
    Ok(report)
}
