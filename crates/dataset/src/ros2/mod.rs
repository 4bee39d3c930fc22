//! ROS 2 bags as input: CDR ([`cdr`]), the sensor messages isfm reads
//! ([`messages`]) and bags in MCAP storage ([`bag`]); and as output, the
//! state as `nav_msgs/Odometry` and TF ([`odometry`]) and its points as
//! `sensor_msgs/PointCloud2` ([`points`]), live or in a bag ([`state_bag`]).

pub mod bag;
pub mod cdr;
pub mod messages;
pub mod odometry;
pub mod points;
pub mod state_bag;

pub use bag::{is_bag, read_bag, BadMessage, Bag, BagFiles, BagImage, ImageMessage, TopicChoice};
pub use cdr::{CdrError, CdrReader, CdrWriter};
pub use odometry::{Frames, Odometry, TfMessage, TransformStamped};
pub use points::{point_cloud, Cloud, PointCloud2, PointField};
pub use state_bag::{write_state_bag, StateBagReport};
