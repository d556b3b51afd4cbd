"""Golden CDR vectors of the ROS 2 message types `dataflow-ros2` reads and writes, made by the
Python `rosbags` package (its ROS 2 Humble type store and CDR serialiser: code no one here
wrote), little and big endian:

    ros2_golden.py OUT.json

Each entry: {"type": "sensor_msgs/msg/Image", "name": ..., "fields": the message as JSON (byte
sequences as lists of ints), "le": hex, "be": hex}. `operators/ros2/tests/golden.rs` decodes
every payload with our types and compares the fields, encodes them back and compares the
bytes, and checks that this script still makes the checked-in file
(`operators/ros2/tests/golden/cdr.json`).
"""

import dataclasses
import json
import sys

import numpy as np
from rosbags.typesys import Stores, get_typestore

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types


def time(sec, nanosec):
    return T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def header(sec, nanosec, frame_id):
    return T["std_msgs/msg/Header"](stamp=time(sec, nanosec), frame_id=frame_id)


def quaternion(x, y, z, w):
    return T["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w)


def pose(px, py, pz, q):
    return T["geometry_msgs/msg/Pose"](position=T["geometry_msgs/msg/Point"](x=px, y=py, z=pz), orientation=q)


def samples():
    """(name, type, message): odd-length strings and byte sequences so that every alignment rule
    (4 after a string, 8 before a double) is exercised."""
    u8 = lambda values: np.array(values, dtype=np.uint8)  # noqa: E731
    yield "rgb8 2x2", "sensor_msgs/msg/Image", T["sensor_msgs/msg/Image"](
        header=header(1700000000, 123456789, "xtion_rgb_optical_frame"),
        height=2, width=2, encoding="rgb8", is_bigendian=0, step=6, data=u8(range(12)),
    )
    yield "16UC1 3x1", "sensor_msgs/msg/Image", T["sensor_msgs/msg/Image"](
        header=header(5, 7, "xtion_depth_optical_frame"),
        height=1, width=3, encoding="16UC1", is_bigendian=0, step=6, data=u8([0xE8, 0x03, 0, 0, 0xFF, 0xFF]),
    )
    yield "png", "sensor_msgs/msg/CompressedImage", T["sensor_msgs/msg/CompressedImage"](
        header=header(2, 3, "cam"), format="png", data=u8([0x89, 0x50, 0x4E, 0x47, 1]),
    )
    yield "xtion", "sensor_msgs/msg/CameraInfo", T["sensor_msgs/msg/CameraInfo"](
        header=header(9, 10, "xtion_rgb_optical_frame"), height=480, width=640, distortion_model="plumb_bob",
        d=np.array([0.1, -0.2, 0.0, 0.001, 0.0]),
        k=np.array([525.0, 0.0, 319.5, 0.0, 525.0, 239.5, 0.0, 0.0, 1.0]),
        r=np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
        p=np.array([525.0, 0.0, 319.5, 0.0, 0.0, 525.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]),
        binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=1, y_offset=2, height=3, width=4, do_rectify=True),
    )
    transform = lambda parent, child, x, q: T["geometry_msgs/msg/TransformStamped"](  # noqa: E731
        header=header(11, 12, parent), child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=x, y=-0.5, z=0.25), rotation=q,
        ),
    )
    yield "map->odom->base_footprint", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](
        transforms=[
            transform("map", "odom", 1.5, quaternion(0.0, 0.0, 0.0, 1.0)),
            transform("odom", "base_footprint", 0.125, quaternion(0.0, 0.0, 0.38268343236, 0.92387953251)),
        ],
    )
    yield "empty tf", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=[])
    yield "map 3x2", "nav_msgs/msg/OccupancyGrid", T["nav_msgs/msg/OccupancyGrid"](
        header=header(13, 14, "map"),
        info=T["nav_msgs/msg/MapMetaData"](
            map_load_time=time(1, 2), resolution=0.05, width=3, height=2,
            origin=pose(-5.0, -5.0, 0.0, quaternion(0.0, 0.0, 0.0, 1.0)),
        ),
        data=np.array([0, 100, -1, 50, 0, 0], dtype=np.int8),
    )
    yield "goal", "geometry_msgs/msg/PoseStamped", T["geometry_msgs/msg/PoseStamped"](
        header=header(15, 16, "map"), pose=pose(1.25, -0.5, 0.0, quaternion(0.0, 0.0, 0.7071067811865476, 0.7071067811865476)),
    )
    yield "arm", "trajectory_msgs/msg/JointTrajectory", T["trajectory_msgs/msg/JointTrajectory"](
        header=header(17, 18, "base_footprint"),
        joint_names=["arm_left_1_joint", "arm_left_2_joint", "torso_lift_joint"],
        points=[
            T["trajectory_msgs/msg/JointTrajectoryPoint"](
                positions=np.array([0.1, 0.2, 0.3]), velocities=np.array([]), accelerations=np.array([]),
                effort=np.array([]), time_from_start=T["builtin_interfaces/msg/Duration"](sec=1, nanosec=500000000),
            ),
            T["trajectory_msgs/msg/JointTrajectoryPoint"](
                positions=np.array([0.4, 0.5, 0.6]), velocities=np.array([0.0, 0.0, 0.0]),
                accelerations=np.array([]), effort=np.array([]),
                time_from_start=T["builtin_interfaces/msg/Duration"](sec=3, nanosec=0),
            ),
        ],
    )
    yield "outcome", "std_msgs/msg/String", T["std_msgs/msg/String"](data='{"success": true}')
    yield "joint states", "sensor_msgs/msg/JointState", T["sensor_msgs/msg/JointState"](
        header=header(11, 12, ""), name=["torso_lift_joint", "arm_left_1_joint", "gripper_left_left_finger_joint"],
        position=np.array([0.15, -1.25, 0.044]), velocity=np.array([0.0, 0.5, 0.0]), effort=np.array([], dtype=np.float64),
    )
    goal = lambda first, sec, status: T["action_msgs/msg/GoalStatus"](  # noqa: E731
        goal_info=T["action_msgs/msg/GoalInfo"](
            goal_id=T["unique_identifier_msgs/msg/UUID"](uuid=u8(range(first, first + 16))), stamp=time(sec, 5)),
        status=status,
    )
    yield "nav2 status", "action_msgs/msg/GoalStatusArray", T["action_msgs/msg/GoalStatusArray"](
        status_list=[goal(0, 1700000000, 6), goal(100, 1700000009, 4)],
    )


def as_json(value):
    """A message as plain JSON: fields by name, arrays as lists, uint8/int8 arrays as byte lists."""
    if isinstance(value, np.ndarray):
        if value.dtype == np.int8:
            return [int(v) & 0xFF for v in value]
        return [v.item() for v in value]
    if isinstance(value, list):
        return [as_json(v) for v in value]
    if dataclasses.is_dataclass(value):
        # Fields only: rosbags also lists __msgtype__ and a type's constants (GoalStatus.STATUS_*),
        # which ROS 2 names in upper case (field names must be lower case).
        return {f.name: as_json(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.name != "__msgtype__" and not f.name.isupper()}
    if isinstance(value, (np.generic,)):
        return value.item()
    return value


def main(out: str) -> None:
    entries = []
    for name, typename, message in samples():
        le = bytes(STORE.serialize_cdr(message, typename, little_endian=True))
        be = bytes(STORE.serialize_cdr(message, typename, little_endian=False))
        # rosbags reads back what it wrote, in both byte orders (float32 fields as their float32
        # value: 0.05 reads back as 0.05000000074505806).
        fields = as_json(STORE.deserialize_cdr(le, typename))
        assert as_json(STORE.deserialize_cdr(be, typename)) == fields, (name, typename)
        entries.append({"name": name, "type": typename, "fields": fields, "le": le.hex(), "be": be.hex()})
    with open(out, "w") as f:
        json.dump({"generator": "rosbags 0.11.9, Stores.ROS2_HUMBLE", "entries": entries}, f, indent=1, sort_keys=True)
        f.write("\n")


if __name__ == "__main__":
    main(sys.argv[1])
