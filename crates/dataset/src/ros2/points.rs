//! The points in isfm's state as `sensor_msgs/msg/PointCloud2`, encoded in
//! CDR ([`super::cdr`]) as a ROS 2 publisher puts it on the wire and in a
//! bag, for RViz, Foxglove or a ROS node.
//!
//! The cloud is in isfm's world, the Odometry's header frame
//! ([`super::Frames::odom`]), one row (`height` 1), one point per point
//! of the state, [`POINT_STEP`] bytes each, little endian:
//!
//! | field | offset | type | what |
//! | --- | --- | --- | --- |
//! | `x`, `y`, `z` | 0, 4, 8 | `FLOAT32` | position in the world, m |
//! | `log_depth_sigma` | 12 | `FLOAT32` | 1σ of the log of its depth (the depth's relative 1σ) |
//! | `track_id` | 16 | `UINT32` | its camera's track id, modulo 2³² |
//! | `camera` | 20 | `UINT8` | the camera whose track it is |
//!
//! `FLOAT32` positions because that is what PCL and RViz's fast paths
//! take; at a kilometre from the origin they still resolve 0.1 mm, well
//! below any point's σ. The track id is isfm's `u64` cut to the field's
//! 32 bits: a tracker starting 6,000 tracks a second wraps after eight
//! days, and a viewer colours by it, it does not join on it.
//!
//! A point with a non-finite position (or one past `f32`'s range) is left
//! out of the cloud and counted, so `is_dense` is always true: the cloud
//! holds no invalid points.

use super::cdr::CdrWriter;
use super::messages::Header;
use super::odometry::Frames;
use isfm_proto::{Invalid, MapPoints};

/// `sensor_msgs/msg/PointCloud2`'s name in a bag's schema.
pub const POINT_CLOUD2_TYPE: &str = "sensor_msgs/msg/PointCloud2";

/// `sensor_msgs/msg/PointCloud2`'s definition with its dependencies, as
/// MCAP's `ros2msg` schema encoding and rosbag2 write it (the form
/// `rosbags` generates for ROS 2 Humble, `PointField`'s constants
/// included).
pub const POINT_CLOUD2_MSGDEF: &str = concat!(
    "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\n",
    "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
    "================================================================================\n",
    "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n",
    "================================================================================\n",
    "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n",
    "================================================================================\n",
    "MSG: sensor_msgs/PointField\nuint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\n",
    "uint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n",
    "string name\nuint32 offset\nuint8 datatype\nuint32 count\n",
);

/// `sensor_msgs/msg/PointField`'s `UINT8`.
pub const UINT8: u8 = 2;
/// `sensor_msgs/msg/PointField`'s `UINT32`.
pub const UINT32: u8 = 6;
/// `sensor_msgs/msg/PointField`'s `FLOAT32`.
pub const FLOAT32: u8 = 7;

/// Bytes per point: the fields of the module's table, padded to a
/// multiple of 4 so that every point's floats stay aligned.
pub const POINT_STEP: u32 = 24;

/// `sensor_msgs/msg/PointField`: one field of a point.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct PointField {
    /// The field's name (`x`, `rgb`, …).
    pub name: String,
    /// Its byte offset within a point.
    pub offset: u32,
    /// Its type, one of `PointField`'s constants.
    pub datatype: u8,
    /// How many elements of that type.
    pub count: u32,
}

/// `sensor_msgs/msg/PointCloud2`.
#[derive(Clone, Debug, PartialEq)]
pub struct PointCloud2 {
    /// Stamp and the points' frame.
    pub header: Header,
    /// Rows (1 for an unordered cloud).
    pub height: u32,
    /// Points per row.
    pub width: u32,
    /// The layout of a point.
    pub fields: Vec<PointField>,
    /// Whether `data` is big endian.
    pub is_bigendian: bool,
    /// Bytes per point.
    pub point_step: u32,
    /// Bytes per row.
    pub row_step: u32,
    /// The points, `row_step · height` bytes.
    pub data: Vec<u8>,
    /// Whether every point is valid (no NaN).
    pub is_dense: bool,
}

impl PointCloud2 {
    /// The CDR payload, encapsulation header included.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::default();
        self.header.write(&mut w);
        w.u32(self.height);
        w.u32(self.width);
        w.u32(u32::try_from(self.fields.len()).unwrap_or(u32::MAX));
        for f in &self.fields {
            w.string(&f.name);
            w.u32(f.offset);
            w.u8(f.datatype);
            w.u32(f.count);
        }
        w.u8(u8::from(self.is_bigendian));
        w.u32(self.point_step);
        w.u32(self.row_step);
        w.bytes(&self.data);
        w.u8(u8::from(self.is_dense));
        w.finish()
    }
}

/// The fields of isfm's points (the module docs' table).
fn fields() -> Vec<PointField> {
    let field = |name: &str, offset, datatype| PointField {
        name: name.to_owned(),
        offset,
        datatype,
        count: 1,
    };
    vec![
        field("x", 0, FLOAT32),
        field("y", 4, FLOAT32),
        field("z", 8, FLOAT32),
        field("log_depth_sigma", 12, FLOAT32),
        field("track_id", 16, UINT32),
        field("camera", 20, UINT8),
    ]
}

/// A cloud and how many of the state's points it left out.
#[derive(Clone, Debug, PartialEq)]
pub struct Cloud {
    /// The message.
    pub cloud: PointCloud2,
    /// Points with a non-finite or out-of-range position, not in it.
    pub left_out: usize,
}

/// The state's points as a PointCloud2 in `frames.odom`; an error for a
/// stamp that is no ROS time (before the epoch or past 2038).
pub fn point_cloud(points: &MapPoints, frames: &Frames) -> Result<Cloud, Invalid> {
    let stamp = super::odometry::ros_time(points.stamp_ns)?;
    let mut data = Vec::with_capacity(points.points.len() * POINT_STEP as usize);
    let mut left_out = 0;
    for p in &points.points {
        let xyz = p.position_world_m.map(|v| v as f32);
        if !xyz.iter().all(|v| v.is_finite()) {
            left_out += 1;
            continue;
        }
        for v in xyz {
            data.extend_from_slice(&v.to_le_bytes());
        }
        // A σ that is not a number is still a point worth showing; NaN is
        // the field's own "unknown".
        data.extend_from_slice(&(p.log_depth_sigma as f32).to_le_bytes());
        // Cut to the field's width, as the module docs say.
        data.extend_from_slice(&(p.track_id as u32).to_le_bytes());
        data.push(p.camera);
        data.extend_from_slice(&[0; 3]);
    }
    let width = u32::try_from(points.points.len() - left_out).unwrap_or(u32::MAX);
    Ok(Cloud {
        cloud: PointCloud2 {
            header: Header {
                stamp,
                frame_id: frames.odom.clone(),
            },
            height: 1,
            width,
            fields: fields(),
            is_bigendian: false,
            point_step: POINT_STEP,
            row_step: width.saturating_mul(POINT_STEP),
            data,
            is_dense: true,
        },
        left_out,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use isfm_proto::MapPoint;

    fn points() -> MapPoints {
        MapPoints {
            stamp_ns: 3_000_000_005,
            points: vec![
                MapPoint {
                    camera: 1,
                    track_id: 7,
                    position_world_m: [1.0, -2.0, 0.5],
                    log_depth_sigma: 0.25,
                },
                MapPoint {
                    camera: 0,
                    track_id: (1 << 32) + 9,
                    position_world_m: [f64::NAN, 0.0, 0.0],
                    log_depth_sigma: 0.1,
                },
                MapPoint {
                    camera: 0,
                    track_id: (1 << 32) + 9,
                    position_world_m: [3.0, 4.0, 1e300],
                    log_depth_sigma: 0.1,
                },
                MapPoint {
                    camera: 0,
                    track_id: (1 << 32) + 9,
                    position_world_m: [-0.125, 8.0, 2.0],
                    log_depth_sigma: 1.0,
                },
            ],
        }
    }

    /// Every length, padding and offset of XCDR1 after the 4-byte
    /// encapsulation header, laid out by hand.
    #[test]
    fn a_cloud_is_laid_out_as_by_hand() {
        let c = point_cloud(&points(), &Frames::default()).expect("valid");
        assert_eq!(c.left_out, 2, "the NaN and the point past f32's range");
        let p = c.cloud.encode();
        let body = &p[4..];
        let u32_at = |off: usize| u32::from_le_bytes(body[off..off + 4].try_into().expect("4"));
        assert_eq!(&p[..4], &[0, 1, 0, 0]);
        assert_eq!(u32_at(0), 3, "sec");
        assert_eq!(u32_at(4), 5, "nanosec");
        assert_eq!(u32_at(8), 5, "\"odom\" with its NUL");
        assert_eq!(&body[12..17], b"odom\0");
        assert_eq!(u32_at(20), 1, "height, after 3 bytes of padding");
        assert_eq!(u32_at(24), 2, "width");
        assert_eq!(u32_at(28), 6, "fields");
        // Field "x": name at 32, offset at 40, datatype at 44, count at 48.
        assert_eq!(u32_at(32), 2);
        assert_eq!(&body[36..38], b"x\0");
        assert_eq!(u32_at(40), 0);
        assert_eq!(body[44], FLOAT32);
        assert_eq!(u32_at(48), 1);
        // The header, the three counts and six fields of 16 to 32 bytes
        // each end where is_bigendian starts.
        let mut off = 32;
        for f in fields() {
            let name_end = off + 4 + f.name.len() + 1;
            off = name_end.div_ceil(4) * 4 + 4; // offset
            assert_eq!(u32_at(off - 4), f.offset, "{}", f.name);
            assert_eq!(body[off], f.datatype, "{}", f.name);
            off = (off + 1).div_ceil(4) * 4 + 4; // count
            assert_eq!(u32_at(off - 4), 1, "{}", f.name);
        }
        assert_eq!(body[off], 0, "is_bigendian");
        let off = (off + 1).div_ceil(4) * 4;
        assert_eq!(u32_at(off), POINT_STEP);
        assert_eq!(u32_at(off + 4), 2 * POINT_STEP, "row_step");
        assert_eq!(u32_at(off + 8), 2 * POINT_STEP, "data's length");
        let data = &body[off + 12..off + 12 + 2 * POINT_STEP as usize];
        let f32_at = |i: usize, o: usize| {
            let at = i * POINT_STEP as usize + o;
            f32::from_le_bytes(data[at..at + 4].try_into().expect("4"))
        };
        assert_eq!([f32_at(0, 0), f32_at(0, 4), f32_at(0, 8)], [1.0, -2.0, 0.5]);
        assert_eq!(f32_at(0, 12), 0.25);
        assert_eq!(&data[16..20], &7u32.to_le_bytes());
        assert_eq!(data[20], 1, "camera");
        assert_eq!(f32_at(1, 0), -0.125);
        let second = POINT_STEP as usize;
        assert_eq!(&data[second + 16..second + 20], &9u32.to_le_bytes());
        assert_eq!(body[off + 12 + 2 * POINT_STEP as usize], 1, "is_dense");
        assert_eq!(body.len(), off + 12 + 2 * POINT_STEP as usize + 1);
    }

    #[test]
    fn an_empty_state_is_an_empty_cloud_and_a_bad_stamp_an_error() {
        let empty = MapPoints {
            stamp_ns: 1,
            points: Vec::new(),
        };
        let c = point_cloud(&empty, &Frames::default()).expect("valid");
        assert_eq!((c.cloud.width, c.cloud.row_step, c.left_out), (0, 0, 0));
        assert!(c.cloud.data.is_empty());
        let before = MapPoints {
            stamp_ns: -1,
            ..empty.clone()
        };
        assert_eq!(
            point_cloud(&before, &Frames::default()).err(),
            Some(Invalid::NegativeStamp(-1))
        );
        let far = MapPoints {
            stamp_ns: i64::MAX,
            ..empty
        };
        assert!(point_cloud(&far, &Frames::default()).is_err());
    }
}
