//! ROS 2 interoperability: the CDR encoding ([`cdr`]) and the ROS 2 message types ([`msg`])
//! that a real robot's topics and its rosbag2 logs carry; a tf tree ([`tf`]); rosbag2 logs as
//! the sensor source ([`bag`], operator `ros2-bag-sensors`); a live robot over Zenoh with
//! rmw_zenoh's key expressions ([`rmw_zenoh`], operator `ros2-bridge`). Checked against
//! the Python `rosbags` package (its CDR serialiser is the peer: `tests/golden/cdr.json`, made by
//! `tests/python/ros2_golden.py`).

pub mod bag;
pub mod bench;
pub mod bridge;
pub mod cdr;
pub mod msg;
pub mod operator;
pub mod rmw_zenoh;
pub mod tf;

/// Registers `ros2-bag-sensors` and `ros2-bridge`.
pub fn register(registry: &mut dataflow_api::Registry) {
    operator::register(registry);
    bridge::register(registry);
}

pub use cdr::{CdrError, Endianness, RosMessage, decode, encode};
