//! isfm's state as the ROS 2 messages a ROS user reads: `nav_msgs/msg/Odometry`
//! and `tf2_msgs/msg/TFMessage`, encoded in CDR ([`super::cdr`]) as a ROS 2
//! publisher puts them on the wire and in a bag.
//!
//! # Frames (REP-103, REP-105)
//!
//! - The Odometry's `header.frame_id` ([`Frames::odom`], `odom` by
//!   default) is isfm's world `W`: the IMU frame at the filter's first
//!   sample. Like REP-105's `odom` it is fixed, continuous and drifts; unlike
//!   REP-103's convention it is *not* gravity-aligned (z is not up): isfm
//!   estimates gravity as a state in `W` instead of levelling the world, so
//!   a consumer that needs "up" takes it from the estimate
//!   (`gravity_world_m_s2`), not from this frame.
//! - Its `child_frame_id` ([`Frames::body`], `imu`) is the body `B`, the
//!   IMU. The pose is `world_from_body`; the twist is the IMU's, in `B`.
//! - The transform `odom → imu` on `/tf` is the same pose; each camera's
//!   estimated mounting is `imu → cam{n}` ([`Frames::camera`]), from
//!   `body_from_camera` (EuRoC's `T_BS`), for `/tf_static`.
//!
//! # Covariances
//!
//! ROS orders both 6×6 blocks (x, y, z, rot x, rot y, rot z), row-major.
//! isfm's [`isfm_proto::state::cov_index`] holds the rotation error as a
//! right perturbation in the body frame (`R = R̂·Exp(δθ)`), position and
//! velocity in `W`, angular velocity in `B`. So:
//!
//! - pose (in the header frame, as `geometry_msgs/PoseWithCovariance`'s
//!   "fixed-axis" rotation): position as it is, rotation rotated into `W`
//!   (`δφ = R̂·δθ`, the left perturbation `R = Exp(δφ)·R̂`);
//! - twist (in `child_frame_id`, REP-105): the linear velocity is `R̂ᵀ·v`,
//!   which depends on the rotation too, so its covariance is `J Σ Jᵀ` with
//!   `J = [[R̂ᵀv]×, R̂ᵀ]` over (δθ, δv): the attitude's uncertainty enters
//!   the body-frame velocity. The angular velocity is a state of isfm's
//!   filter, in `B` already, with its own block and its cross-covariances.
//!
//! A state whose covariance lacks these blocks (a producer that sends
//! none) is published with [`UNKNOWN_VARIANCE`] on the diagonals and zeros
//! elsewhere: Odometry has no "unknown" flag of its own (unlike
//! `sensor_msgs/Imu`'s `-1`), and a huge variance is what consumers such as
//! robot_localization take to mean "do not trust".

use super::cdr::CdrWriter;
use super::messages::{Header, Time};
use isfm_proto::state::cov_index;
use isfm_proto::{Invalid, Pose, StateEstimate};
use nalgebra::{Matrix3, SMatrix, UnitQuaternion, Vector3};

/// `nav_msgs/msg/Odometry`'s name in a bag's schema.
pub const ODOMETRY_TYPE: &str = "nav_msgs/msg/Odometry";
/// `tf2_msgs/msg/TFMessage`'s name in a bag's schema.
pub const TF_MESSAGE_TYPE: &str = "tf2_msgs/msg/TFMessage";

/// The variance given to every pose and twist component of a state that
/// carries no covariance (m², rad², (m/s)², (rad/s)²).
pub const UNKNOWN_VARIANCE: f64 = 1e6;

/// `nav_msgs/msg/Odometry`'s definition with its dependencies, as MCAP's
/// `ros2msg` schema encoding and rosbag2 write it (the form `rosbags`
/// generates for ROS 2 Humble).
pub const ODOMETRY_MSGDEF: &str = concat!(
    "std_msgs/Header header\nstring child_frame_id\n",
    "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n",
    "================================================================================\n",
    "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n",
    "================================================================================\n",
    "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n",
    "================================================================================\n",
    "MSG: geometry_msgs/PoseWithCovariance\ngeometry_msgs/Pose pose\nfloat64[36] covariance\n",
    "================================================================================\n",
    "MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    "================================================================================\n",
    "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n",
    "================================================================================\n",
    "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
    "================================================================================\n",
    "MSG: geometry_msgs/TwistWithCovariance\ngeometry_msgs/Twist twist\nfloat64[36] covariance\n",
    "================================================================================\n",
    "MSG: geometry_msgs/Twist\ngeometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
    "================================================================================\n",
    "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n",
);

/// `tf2_msgs/msg/TFMessage`'s definition with its dependencies (see
/// [`ODOMETRY_MSGDEF`]).
pub const TF_MESSAGE_MSGDEF: &str = concat!(
    "geometry_msgs/TransformStamped[] transforms\n",
    "================================================================================\n",
    "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n",
    "geometry_msgs/Transform transform\n",
    "================================================================================\n",
    "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n",
    "================================================================================\n",
    "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n",
    "================================================================================\n",
    "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\n",
    "geometry_msgs/Quaternion rotation\n",
    "================================================================================\n",
    "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n",
    "================================================================================\n",
    "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n",
);

/// The ROS frame names isfm's frames are published under (see the module
/// docs for which is which).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Frames {
    /// isfm's world `W`: the Odometry's `header.frame_id`, the parent of
    /// the body on `/tf`.
    pub odom: String,
    /// The body `B` (the IMU): the Odometry's `child_frame_id`.
    pub body: String,
    /// Camera `n`'s frame is this followed by `n` (`cam0`, `cam1`, …).
    pub camera_prefix: String,
}

impl Default for Frames {
    fn default() -> Self {
        Frames {
            odom: "odom".to_owned(),
            body: "imu".to_owned(),
            camera_prefix: "cam".to_owned(),
        }
    }
}

impl Frames {
    /// Camera `n`'s frame.
    pub fn camera(&self, n: u8) -> String {
        format!("{}{n}", self.camera_prefix)
    }
}

/// `nav_msgs/msg/Odometry`.
#[derive(Clone, Debug, PartialEq)]
pub struct Odometry {
    /// Stamp and the pose's frame.
    pub header: Header,
    /// The twist's frame.
    pub child_frame_id: String,
    /// `pose.pose.position`, m.
    pub position: [f64; 3],
    /// `pose.pose.orientation`, x y z w.
    pub orientation: [f64; 4],
    /// `pose.covariance`, row-major.
    pub pose_covariance: [f64; 36],
    /// `twist.twist.linear`, m/s.
    pub linear: [f64; 3],
    /// `twist.twist.angular`, rad/s.
    pub angular: [f64; 3],
    /// `twist.covariance`, row-major.
    pub twist_covariance: [f64; 36],
}

impl Odometry {
    /// The CDR payload, encapsulation header included.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::default();
        self.header.write(&mut w);
        w.string(&self.child_frame_id);
        w.f64s(&self.position);
        w.f64s(&self.orientation);
        w.f64s(&self.pose_covariance);
        w.f64s(&self.linear);
        w.f64s(&self.angular);
        w.f64s(&self.twist_covariance);
        w.finish()
    }
}

/// `geometry_msgs/msg/TransformStamped`: the pose of `child_frame_id` in
/// `header.frame_id` (tf's `parent_from_child`).
#[derive(Clone, Debug, PartialEq)]
pub struct TransformStamped {
    /// Stamp and parent frame.
    pub header: Header,
    /// The child frame.
    pub child_frame_id: String,
    /// The child's origin in the parent, m.
    pub translation: [f64; 3],
    /// The rotation taking child coordinates to parent ones, x y z w.
    pub rotation: [f64; 4],
}

impl TransformStamped {
    fn write(&self, w: &mut CdrWriter) {
        self.header.write(w);
        w.string(&self.child_frame_id);
        w.f64s(&self.translation);
        w.f64s(&self.rotation);
    }
}

/// `tf2_msgs/msg/TFMessage`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TfMessage {
    /// The transforms.
    pub transforms: Vec<TransformStamped>,
}

impl TfMessage {
    /// The CDR payload, encapsulation header included.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::default();
        w.u32(u32::try_from(self.transforms.len()).unwrap_or(u32::MAX));
        for t in &self.transforms {
            t.write(&mut w);
        }
        w.finish()
    }
}

/// A sensor stamp as a ROS time, or why it is none: before the epoch, or
/// past `int32` seconds (2038).
pub(crate) fn ros_time(stamp_ns: i64) -> Result<Time, Invalid> {
    if stamp_ns < 0 {
        return Err(Invalid::NegativeStamp(stamp_ns));
    }
    Time::from_ns(stamp_ns).map_err(|_| Invalid::Implausible {
        field: "stamp_ns",
        value: stamp_ns as f64,
        limit: f64::from(i32::MAX) * 1e9,
    })
}

/// A state checked and taken apart for publishing.
struct Checked {
    stamp: Time,
    rotation: UnitQuaternion<f64>,
    translation: Vector3<f64>,
}

/// The state's stamp and pose, or why it cannot be published: a NaN or a
/// zero quaternion, or a stamp that is no ROS time.
fn check(s: &StateEstimate) -> Result<Checked, Invalid> {
    let stamp = ros_time(s.stamp_ns)?;
    let iso = s.world_from_body.to_nalgebra().ok_or(Invalid::NonFinite {
        field: "world_from_body",
    })?;
    let finite = |field, v: &[f64]| {
        v.iter()
            .all(|x| x.is_finite())
            .then_some(())
            .ok_or(Invalid::NonFinite { field })
    };
    finite("velocity_world_m_s", &s.velocity_world_m_s)?;
    finite(
        "angular_velocity_body_rad_s",
        &s.angular_velocity_body_rad_s,
    )?;
    finite("covariance", &s.covariance.data)?;
    Ok(Checked {
        stamp,
        rotation: iso.rotation,
        translation: iso.translation.vector,
    })
}

fn xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.i, q.j, q.k, q.w]
}

fn row_major(m: &SMatrix<f64, 6, 6>) -> [f64; 36] {
    // Symmetrised: J Σ Jᵀ is symmetric up to rounding, and a consumer
    // that checks (or Cholesky-factors) it should not see the rounding.
    let m = (m + m.transpose()) * 0.5;
    std::array::from_fn(|i| m[(i / 6, i % 6)])
}

fn unknown() -> [f64; 36] {
    std::array::from_fn(|i| if i % 7 == 0 { UNKNOWN_VARIANCE } else { 0.0 })
}

/// The state as an Odometry in `frames` (see the module docs for the
/// conventions); an error naming the field for a state that cannot be
/// published (non-finite values, a stamp before the epoch or past 2038).
pub fn odometry(s: &StateEstimate, frames: &Frames) -> Result<Odometry, Invalid> {
    let c = check(s)?;
    let r = c.rotation.to_rotation_matrix().into_inner();
    let v_world = Vector3::from(s.velocity_world_m_s);
    let v_body = r.transpose() * v_world;
    let (pose_covariance, twist_covariance) = match s.covariance.block(0, 12) {
        Some(block) => {
            let sigma = SMatrix::<f64, 12, 12>::from_row_slice(&block);
            // Rows: ROS's (x y z, rot x y z); columns: isfm's (δθ, p, v, ω).
            let mut j_pose = SMatrix::<f64, 6, 12>::zeros();
            j_pose
                .fixed_view_mut::<3, 3>(0, cov_index::POSITION)
                .copy_from(&Matrix3::identity());
            j_pose
                .fixed_view_mut::<3, 3>(3, cov_index::ROTATION)
                .copy_from(&r);
            let mut j_twist = SMatrix::<f64, 6, 12>::zeros();
            j_twist
                .fixed_view_mut::<3, 3>(0, cov_index::ROTATION)
                .copy_from(&v_body.cross_matrix());
            j_twist
                .fixed_view_mut::<3, 3>(0, cov_index::VELOCITY)
                .copy_from(&r.transpose());
            j_twist
                .fixed_view_mut::<3, 3>(3, cov_index::ANGULAR_VELOCITY)
                .copy_from(&Matrix3::identity());
            (
                row_major(&(j_pose * sigma * j_pose.transpose())),
                row_major(&(j_twist * sigma * j_twist.transpose())),
            )
        }
        None => (unknown(), unknown()),
    };
    Ok(Odometry {
        header: Header {
            stamp: c.stamp,
            frame_id: frames.odom.clone(),
        },
        child_frame_id: frames.body.clone(),
        position: c.translation.into(),
        orientation: xyzw(&c.rotation),
        pose_covariance,
        linear: v_body.into(),
        angular: s.angular_velocity_body_rad_s,
        twist_covariance,
    })
}

/// The state's pose as the transform `odom → body`, for `/tf`.
pub fn body_transform(s: &StateEstimate, frames: &Frames) -> Result<TfMessage, Invalid> {
    let c = check(s)?;
    Ok(TfMessage {
        transforms: vec![TransformStamped {
            header: Header {
                stamp: c.stamp,
                frame_id: frames.odom.clone(),
            },
            child_frame_id: frames.body.clone(),
            translation: c.translation.into(),
            rotation: xyzw(&c.rotation),
        }],
    })
}

/// Each camera's estimated mounting as `body → cam{n}`, stamped with the
/// state's time, for `/tf_static`; an empty message for a state without
/// cameras, an error for a non-finite mounting.
pub fn camera_transforms(s: &StateEstimate, frames: &Frames) -> Result<TfMessage, Invalid> {
    let c = check(s)?;
    let mut transforms = Vec::with_capacity(s.cameras.len());
    for cam in &s.cameras {
        let iso = Pose::to_nalgebra(&cam.body_from_camera).ok_or(Invalid::NonFinite {
            field: "body_from_camera",
        })?;
        transforms.push(TransformStamped {
            header: Header {
                stamp: c.stamp,
                frame_id: frames.body.clone(),
            },
            child_frame_id: frames.camera(cam.camera),
            translation: iso.translation.vector.into(),
            rotation: xyzw(&iso.rotation),
        });
    }
    Ok(TfMessage { transforms })
}

#[cfg(test)]
mod tests {
    use super::*;
    use isfm_proto::{CameraExtrinsics, Covariance, Quat, StatusFlags};

    fn state(cov: Covariance) -> StateEstimate {
        let q = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        StateEstimate {
            stamp_ns: 1_403_715_273_262_142_976,
            world_from_body: Pose {
                translation: [1.0, -2.0, 0.5],
                rotation: Quat::from_nalgebra(&q),
            },
            velocity_world_m_s: [0.4, 0.1, -0.2],
            angular_velocity_body_rad_s: [0.01, -0.02, 0.3],
            acceleration_world_m_s2: [0.0; 3],
            gravity_world_m_s2: [0.0, 0.0, -9.81],
            gyro_bias_rad_s: [0.0; 3],
            accel_bias_m_s2: [0.0; 3],
            cameras: vec![CameraExtrinsics {
                camera: 0,
                body_from_camera: Pose {
                    translation: [0.05, 0.0, -0.01],
                    rotation: Quat::IDENTITY,
                },
            }],
            time_offset_s: 0.0,
            time_offset_sigma_s: 0.0,
            covariance: cov,
            num_points: 0,
            flags: StatusFlags::empty(),
        }
    }

    /// A TFMessage of one transform, laid out by hand: every string
    /// length, padding and float offset of XCDR1 after the 4-byte
    /// encapsulation header.
    #[test]
    fn a_tf_message_is_laid_out_as_by_hand() {
        let m = TfMessage {
            transforms: vec![TransformStamped {
                header: Header {
                    stamp: Time { sec: 1, nanosec: 2 },
                    frame_id: "a".into(),
                },
                child_frame_id: "bc".into(),
                translation: [1.0, 2.0, 3.0],
                rotation: [0.0, 0.0, 0.0, 1.0],
            }],
        };
        let mut want = vec![0, 1, 0, 0];
        want.extend_from_slice(&1u32.to_le_bytes()); // 0: one transform
        want.extend_from_slice(&1i32.to_le_bytes()); // 4: sec
        want.extend_from_slice(&2u32.to_le_bytes()); // 8: nanosec
        want.extend_from_slice(&2u32.to_le_bytes()); // 12: "a" with its NUL
        want.extend_from_slice(b"a\0"); // 16
        want.extend_from_slice(&[0, 0]); // 18: pad to 20
        want.extend_from_slice(&3u32.to_le_bytes()); // 20: "bc" with its NUL
        want.extend_from_slice(b"bc\0"); // 24
        want.extend_from_slice(&[0; 5]); // 27: pad to 32 for the float64s
        for v in [1.0f64, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0] {
            want.extend_from_slice(&v.to_le_bytes()); // 32 … 88
        }
        assert_eq!(m.encode(), want);
        assert_eq!(want.len(), 4 + 88);
    }

    /// An Odometry with frames "odom" and "imu": the two strings leave the
    /// first float64 at body offset 32, and the message is 712 bytes.
    #[test]
    fn an_odometry_message_is_laid_out_as_by_hand() {
        let mut m = odometry(&state(Covariance::default()), &Frames::default()).expect("valid");
        m.header.stamp = Time { sec: 7, nanosec: 9 };
        let p = m.encode();
        assert_eq!(p.len(), 4 + 712);
        let body = &p[4..];
        assert_eq!(&body[0..4], &7i32.to_le_bytes());
        assert_eq!(&body[4..8], &9u32.to_le_bytes());
        assert_eq!(&body[8..12], &5u32.to_le_bytes());
        assert_eq!(&body[12..17], b"odom\0");
        assert_eq!(&body[17..20], &[0, 0, 0]);
        assert_eq!(&body[20..24], &4u32.to_le_bytes());
        assert_eq!(&body[24..28], b"imu\0");
        assert_eq!(&body[28..32], &[0; 4]);
        let f = |off: usize| f64::from_le_bytes(body[off..off + 8].try_into().expect("8 bytes"));
        assert_eq!(f(32), 1.0); // position.x
        assert_eq!(f(56 + 24), m.orientation[3]); // orientation.w
        assert_eq!(f(88), UNKNOWN_VARIANCE); // pose.covariance[0]
        assert_eq!(f(88 + 8), 0.0);
        assert_eq!(f(376), m.linear[0]); // twist.linear.x
        assert_eq!(f(400 + 16), 0.3); // twist.angular.z
        assert_eq!(f(424 + 35 * 8), UNKNOWN_VARIANCE); // twist.covariance[35]
    }

    /// A covariance whose blocks are distinct, so that a wrong index shows.
    fn covariance() -> Covariance {
        let n = 27;
        let a = SMatrix::<f64, 27, 27>::from_fn(|r, c| ((r * 31 + c * 17) % 13) as f64 * 0.01);
        let spd = a * a.transpose() + SMatrix::<f64, 27, 27>::identity() * 0.1;
        Covariance {
            dim: n,
            // Symmetric, so nalgebra's column-major order is row-major too.
            data: spd.as_slice().to_vec(),
        }
    }

    #[test]
    fn the_covariances_follow_ros_s_frames() {
        let s = state(covariance());
        let m = odometry(&s, &Frames::default()).expect("valid");
        let q = s.world_from_body.rotation.to_nalgebra().expect("unit");
        let r = q.to_rotation_matrix().into_inner();
        let full = &s.covariance;
        let at = |rr: usize, cc: usize| full.get(rr, cc).expect("inside");
        let pose = |i: usize, j: usize| m.pose_covariance[i * 6 + j];
        // Position as it is.
        for i in 0..3 {
            for j in 0..3 {
                assert!((pose(i, j) - at(3 + i, 3 + j)).abs() < 1e-15);
            }
        }
        // A rotation error about the world's z axis, r's third row of the
        // body-frame error.
        let rot = SMatrix::<f64, 3, 3>::from_fn(at);
        let world = r * rot * r.transpose();
        assert!((pose(5, 5) - world[(2, 2)]).abs() < 1e-12);
        // The angular velocity's block is the body's own.
        for i in 0..3 {
            for j in 0..3 {
                assert!((m.twist_covariance[(3 + i) * 6 + 3 + j] - at(9 + i, 9 + j)).abs() < 1e-15);
            }
        }
        // The body velocity is the world one rotated.
        let vb = r.transpose() * Vector3::from(s.velocity_world_m_s);
        assert!((Vector3::from(m.linear) - vb).norm() < 1e-15);
        // Symmetric.
        for i in 0..6 {
            for j in 0..6 {
                assert_eq!(m.pose_covariance[i * 6 + j], m.pose_covariance[j * 6 + i]);
                assert_eq!(m.twist_covariance[i * 6 + j], m.twist_covariance[j * 6 + i]);
            }
        }
    }

    #[test]
    fn a_state_that_cannot_be_published_says_why() {
        let frames = Frames::default();
        let mut s = state(covariance());
        s.velocity_world_m_s[1] = f64::NAN;
        assert_eq!(
            odometry(&s, &frames).err().map(|e| e.cause()),
            Some("non_finite")
        );
        let mut s = state(covariance());
        s.world_from_body.rotation = Quat {
            w: 0.0,
            x: 0.0,
            y: 0.0,
            z: 0.0,
        };
        assert!(body_transform(&s, &frames).is_err());
        let mut s = state(covariance());
        s.stamp_ns = -1;
        assert_eq!(
            odometry(&s, &frames).err(),
            Some(Invalid::NegativeStamp(-1))
        );
        let mut s = state(covariance());
        s.cameras[0].body_from_camera.translation[0] = f64::INFINITY;
        assert!(camera_transforms(&s, &frames).is_err());
    }

    #[test]
    fn cameras_hang_from_the_body() {
        let t = camera_transforms(&state(covariance()), &Frames::default()).expect("valid");
        assert_eq!(t.transforms.len(), 1);
        let c = &t.transforms[0];
        assert_eq!(
            (c.header.frame_id.as_str(), c.child_frame_id.as_str()),
            ("imu", "cam0")
        );
        assert_eq!(c.translation, [0.05, 0.0, -0.01]);
        assert_eq!(c.rotation, [0.0, 0.0, 0.0, 1.0]);
    }
}
