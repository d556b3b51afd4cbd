//! The ROS 2 message types the robot side speaks, field for field as their `.msg` files define
//! them (ROS 2 Humble, `common_interfaces` 4.x; unchanged through Jazzy), so that their CDR is
//! what rmw and rosbag2 write. Byte sequences (`uint8[]`, `int8[]`) are borrowed from the
//! payload: an image's pixels are not copied by decoding.

use serde::{Deserialize, Serialize};

use crate::cdr::RosMessage;

macro_rules! ros_message {
    ($t:ident $(<$l:lifetime>)?, $name:literal) => {
        impl $(<$l>)? RosMessage for $t $(<$l>)? {
            const TYPE_NAME: &'static str = $name;
        }
    };
}

/// builtin_interfaces/msg/Time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Time {
    pub sec: i32,
    pub nanosec: u32,
}

impl Time {
    /// Nanoseconds since the epoch (negative seconds, before 1970, clamp to 0).
    pub fn as_nanos(&self) -> u64 {
        (self.sec.max(0) as u64) * 1_000_000_000 + self.nanosec as u64
    }

    pub fn from_nanos(ns: u64) -> Time {
        Time { sec: (ns / 1_000_000_000).min(i32::MAX as u64) as i32, nanosec: (ns % 1_000_000_000) as u32 }
    }
}

/// builtin_interfaces/msg/Duration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Duration {
    pub sec: i32,
    pub nanosec: u32,
}

/// std_msgs/msg/Header.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Header {
    pub stamp: Time,
    pub frame_id: String,
}

/// sensor_msgs/msg/Image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Image<'a> {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub encoding: String,
    pub is_bigendian: u8,
    pub step: u32,
    #[serde(borrow, with = "serde_bytes")]
    pub data: &'a [u8],
}
ros_message!(Image<'a>, "sensor_msgs/msg/Image");

/// sensor_msgs/msg/CompressedImage.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CompressedImage<'a> {
    pub header: Header,
    pub format: String,
    #[serde(borrow, with = "serde_bytes")]
    pub data: &'a [u8],
}
ros_message!(CompressedImage<'a>, "sensor_msgs/msg/CompressedImage");

/// sensor_msgs/msg/RegionOfInterest.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RegionOfInterest {
    pub x_offset: u32,
    pub y_offset: u32,
    pub height: u32,
    pub width: u32,
    pub do_rectify: bool,
}

/// sensor_msgs/msg/CameraInfo.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraInfo {
    pub header: Header,
    pub height: u32,
    pub width: u32,
    pub distortion_model: String,
    pub d: Vec<f64>,
    pub k: [f64; 9],
    pub r: [f64; 9],
    pub p: [f64; 12],
    pub binning_x: u32,
    pub binning_y: u32,
    pub roi: RegionOfInterest,
}
ros_message!(CameraInfo, "sensor_msgs/msg/CameraInfo");

/// geometry_msgs/msg/Vector3.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// geometry_msgs/msg/Point.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// geometry_msgs/msg/Quaternion.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

impl Default for Quaternion {
    fn default() -> Self {
        Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }
    }
}

/// geometry_msgs/msg/Pose.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Pose {
    pub position: Point,
    pub orientation: Quaternion,
}

/// geometry_msgs/msg/PoseStamped (Nav2's `/goal_pose`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct PoseStamped {
    pub header: Header,
    pub pose: Pose,
}
ros_message!(PoseStamped, "geometry_msgs/msg/PoseStamped");

/// geometry_msgs/msg/Transform.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Transform {
    pub translation: Vector3,
    pub rotation: Quaternion,
}

/// geometry_msgs/msg/TransformStamped.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TransformStamped {
    pub header: Header,
    pub child_frame_id: String,
    pub transform: Transform,
}

/// tf2_msgs/msg/TFMessage (`/tf`, `/tf_static`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct TfMessage {
    pub transforms: Vec<TransformStamped>,
}
ros_message!(TfMessage, "tf2_msgs/msg/TFMessage");

/// nav_msgs/msg/MapMetaData.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct MapMetaData {
    pub map_load_time: Time,
    pub resolution: f32,
    pub width: u32,
    pub height: u32,
    pub origin: Pose,
}

/// nav_msgs/msg/OccupancyGrid: `data` is `int8[]` (-1 unknown, 0..100 occupancy), row-major
/// from the origin, borrowed as its bytes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OccupancyGrid<'a> {
    pub header: Header,
    pub info: MapMetaData,
    #[serde(borrow, with = "serde_bytes")]
    pub data: &'a [u8],
}
ros_message!(OccupancyGrid<'a>, "nav_msgs/msg/OccupancyGrid");

/// trajectory_msgs/msg/JointTrajectoryPoint.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointTrajectoryPoint {
    pub positions: Vec<f64>,
    pub velocities: Vec<f64>,
    pub accelerations: Vec<f64>,
    pub effort: Vec<f64>,
    pub time_from_start: Duration,
}

/// trajectory_msgs/msg/JointTrajectory (`/arm_left_controller/joint_trajectory`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointTrajectory {
    pub header: Header,
    pub joint_names: Vec<String>,
    pub points: Vec<JointTrajectoryPoint>,
}
ros_message!(JointTrajectory, "trajectory_msgs/msg/JointTrajectory");

/// std_msgs/msg/String.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct StringMessage {
    pub data: String,
}
ros_message!(StringMessage, "std_msgs/msg/String");

/// unique_identifier_msgs/msg/UUID.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, Serialize, Deserialize)]
pub struct Uuid {
    pub uuid: [u8; 16],
}

/// action_msgs/msg/GoalInfo.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct GoalInfo {
    pub goal_id: Uuid,
    pub stamp: Time,
}

/// action_msgs/msg/GoalStatus: `status` is one of the `STATUS_*` constants.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct GoalStatus {
    pub goal_info: GoalInfo,
    pub status: i8,
}

impl GoalStatus {
    pub const STATUS_UNKNOWN: i8 = 0;
    pub const STATUS_ACCEPTED: i8 = 1;
    pub const STATUS_EXECUTING: i8 = 2;
    pub const STATUS_CANCELING: i8 = 3;
    pub const STATUS_SUCCEEDED: i8 = 4;
    pub const STATUS_CANCELED: i8 = 5;
    pub const STATUS_ABORTED: i8 = 6;

    /// The status's name in `action_msgs/msg/GoalStatus`.
    pub fn status_name(status: i8) -> &'static str {
        match status {
            Self::STATUS_UNKNOWN => "UNKNOWN",
            Self::STATUS_ACCEPTED => "ACCEPTED",
            Self::STATUS_EXECUTING => "EXECUTING",
            Self::STATUS_CANCELING => "CANCELING",
            Self::STATUS_SUCCEEDED => "SUCCEEDED",
            Self::STATUS_CANCELED => "CANCELED",
            Self::STATUS_ABORTED => "ABORTED",
            _ => "not a GoalStatus value",
        }
    }

    /// Whether the goal has ended (succeeded, canceled or aborted).
    pub fn is_terminal(&self) -> bool {
        matches!(self.status, Self::STATUS_SUCCEEDED | Self::STATUS_CANCELED | Self::STATUS_ABORTED)
    }
}

/// action_msgs/msg/GoalStatusArray: an action server's `<action>/_action/status` topic (Nav2's
/// `/navigate_to_pose/_action/status`, which also lists the goals bt_navigator starts for
/// `/goal_pose`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct GoalStatusArray {
    pub status_list: Vec<GoalStatus>,
}
ros_message!(GoalStatusArray, "action_msgs/msg/GoalStatusArray");

/// sensor_msgs/msg/JointState (`/joint_states`): `position[k]` is joint `name[k]`'s; any of the
/// value arrays may be empty.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct JointState {
    pub header: Header,
    pub name: Vec<String>,
    pub position: Vec<f64>,
    pub velocity: Vec<f64>,
    pub effort: Vec<f64>,
}
ros_message!(JointState, "sensor_msgs/msg/JointState");
