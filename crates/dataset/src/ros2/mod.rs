//! ROS 2 bags as input: CDR ([`cdr`]), the sensor messages isfm reads
//! ([`messages`]) and bags in MCAP storage ([`bag`]); and as output, the
//! state as `nav_msgs/Odometry` and TF ([`odometry`]), live or in a bag
//! ([`state_bag`]).

pub mod bag;
pub mod cdr;
pub mod messages;
pub mod odometry;
pub mod state_bag;

pub use bag::{is_bag, read_bag, BadMessage, Bag, BagFiles, BagImage, ImageMessage, TopicChoice};
pub use cdr::{CdrError, CdrReader, CdrWriter};
pub use odometry::{Frames, Odometry, TfMessage, TransformStamped};
pub use state_bag::{write_state_bag, StateBagReport};
