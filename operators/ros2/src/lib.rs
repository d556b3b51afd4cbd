//! ROS 2 interoperability (issue 17, in progress): the CDR encoding ([`cdr`]) and the ROS 2
//! message types ([`msg`]) that a real robot's topics and its rosbag2 logs carry. Checked against
//! the Python `rosbags` package (its CDR serialiser is the peer: `tests/golden/cdr.json`, made by
//! `tests/python/ros2_golden.py`).

pub mod bag;
pub mod bench;
pub mod cdr;
pub mod msg;
pub mod operator;
pub mod tf;

pub use cdr::{CdrError, Endianness, RosMessage, decode, encode};
