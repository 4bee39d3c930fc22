//! ROS 2 bags as input: CDR ([`cdr`]), the sensor messages isfm reads
//! ([`messages`]) and bags in MCAP storage ([`bag`]).

pub mod bag;
pub mod cdr;
pub mod messages;

pub use bag::{is_bag, read_bag, BadMessage, Bag, BagFiles, BagImage, ImageMessage, TopicChoice};
pub use cdr::{CdrError, CdrReader, CdrWriter};
