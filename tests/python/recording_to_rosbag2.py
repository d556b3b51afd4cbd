"""A rosbag2 (MCAP storage) of the sensor frames of one of our recordings, as a real TIAGo++
would log them, written by the Python `rosbags` package (its CDR serialiser and rosbag2 writer):

    recording_to_rosbag2.py REC.mcap OUT_DIR [--depth 32FC1|16UC1] [--node sim]

For each observation the simulator bridge published (node `sim`: rgb, depth, camera_info,
base pose, occupancy), at the stamp it was published:
  /xtion/rgb/image_raw              sensor_msgs/msg/Image rgb8
  /xtion/depth_registered/image_raw sensor_msgs/msg/Image 32FC1 metres (exact) or 16UC1 mm
  /xtion/rgb/camera_info            sensor_msgs/msg/CameraInfo (K, P from fx, fy, cx, cy)
  /tf                               map -> odom (a fixed offset), odom -> base_footprint (the base
                                    pose), torso_lift_link -> xtion_rgb_optical_frame
  /tf_static                        base_footprint -> torso_lift_link (once)
  /map                              nav_msgs/msg/OccupancyGrid (when it changes)
  /map_heights                      sensor_msgs/msg/Image 32FC1, the map's heights layer
The tf tree composes to the recorded world_from_base and base_from_camera; the split of
base_from_camera at torso_lift_link is ours (0.8 m up the column), not TIAGo's exact link
offsets.
"""

from __future__ import annotations

import argparse
import json
import struct
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
FRAME_HEADER = 24  # docs/wire-format.md: the frame header is stripped in recordings already

RGB, DEPTH, INFO, TF, TF_STATIC, MAP, HEIGHTS = (
    "/xtion/rgb/image_raw",
    "/xtion/depth_registered/image_raw",
    "/xtion/rgb/camera_info",
    "/tf",
    "/tf_static",
    "/map",
    "/map_heights",
)
# map -> odom: a fixed offset, so that map -> base_footprint is a real two-link chain.
MAP_FROM_ODOM = (np.array([0.5, -0.25, 0.0]), np.array([0.0, 0.0, np.sin(0.1), np.cos(0.1)]))
# base_footprint -> torso_lift_link, static.
BASE_FROM_TORSO = (np.array([-0.062, 0.0, 0.8]), np.array([0.0, 0.0, 0.0, 1.0]))


def quat_mul(a, b):
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def quat_conj(q):
    return np.array([-q[0], -q[1], -q[2], q[3]])


def rotate(q, v):
    return quat_mul(quat_mul(q, np.array([v[0], v[1], v[2], 0.0])), quat_conj(q))[:3]


def inverse(t):
    p, q = t
    qi = quat_conj(q)
    return -rotate(qi, p), qi


def compose(a, b):
    return a[0] + rotate(a[1], b[0]), quat_mul(a[1], b[1])


def stamp(ns):
    return T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def header(ns, frame):
    return T["std_msgs/msg/Header"](stamp=stamp(ns), frame_id=frame)


def transform(ns, parent, child, t):
    p, q = t
    return T["geometry_msgs/msg/TransformStamped"](
        header=header(ns, parent),
        child_frame_id=child,
        transform=T["geometry_msgs/msg/Transform"](
            translation=T["geometry_msgs/msg/Vector3"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
            rotation=T["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
        ),
    )


def pose3(p):
    return np.array(p["translation"], float), np.array(p["rotation_xyzw"], float)


def observations(path: Path, node: str):
    """The bridge's observations: {rgb, depth, camera_info, occupancy} bodies with the rgb's time."""
    current: dict = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            if not channel.topic.startswith(f"/{node}/") or channel.topic.count("/") != 2:
                continue
            output = channel.topic.split("/")[2]
            if output in ("rgb", "depth", "camera_info", "occupancy"):
                current[output] = (message.publish_time, message.data)
            if output == "occupancy" and {"rgb", "depth", "camera_info"} <= current.keys():
                yield current
                current = {}


def image_msg(ns, body):
    width, height, encoding, step = struct.unpack_from("<IIII", body, 0)
    if encoding != 1:
        raise SystemExit(f"rgb encoding {encoding}: only rgb8 (1) is converted")
    data = np.frombuffer(body, np.uint8, height * step, 16)
    return T["sensor_msgs/msg/Image"](
        header=header(ns, "xtion_rgb_optical_frame"), height=height, width=width, encoding="rgb8",
        is_bigendian=0, step=step, data=data.copy(),
    )


def depth_msg(ns, body, encoding):
    width, height = struct.unpack_from("<II", body, 0)
    metres = np.frombuffer(body, "<f4", width * height, 16)
    if encoding == "32FC1":
        data, step = metres.view(np.uint8).copy(), width * 4
    else:  # 16UC1 millimetres, 0 = no reading (ROS's depth convention)
        valid = np.isfinite(metres) & (metres > 0)
        mm = np.where(valid, np.clip(np.round(metres * 1000.0), 1, 65535), 0).astype("<u2")
        data, step = mm.view(np.uint8).copy(), width * 2
    return T["sensor_msgs/msg/Image"](
        header=header(ns, "xtion_rgb_optical_frame"), height=height, width=width, encoding=encoding,
        is_bigendian=0, step=step, data=data,
    )


def info_msg(ns, c):
    fx, fy, cx, cy = c["fx"], c["fy"], c["cx"], c["cy"]
    return T["sensor_msgs/msg/CameraInfo"](
        header=header(ns, "xtion_rgb_optical_frame"), height=c["height"], width=c["width"],
        distortion_model="plumb_bob", d=np.zeros(5),
        k=np.array([fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0]),
        r=np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
        p=np.array([fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0]),
        binning_x=0, binning_y=0,
        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
    )


def grid_msgs(ns, body):
    width, height, resolution, layers, ox, oy = struct.unpack_from("<IIfIdd", body, 0)
    cells = np.frombuffer(body, np.uint8, width * height, 32)
    data = np.where(cells == 255, -1, cells).astype(np.int8)
    grid = T["nav_msgs/msg/OccupancyGrid"](
        header=header(ns, "map"),
        info=T["nav_msgs/msg/MapMetaData"](
            map_load_time=stamp(ns), resolution=float(resolution), width=width, height=height,
            origin=T["geometry_msgs/msg/Pose"](
                position=T["geometry_msgs/msg/Point"](x=ox, y=oy, z=0.0),
                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
            ),
        ),
        data=data,
    )
    heights = None
    if layers & 1:
        offset = 32 + width * height
        offset += (-offset) % 8
        h = np.frombuffer(body, "<f4", width * height, offset)
        heights = T["sensor_msgs/msg/Image"](
            header=header(ns, "map"), height=height, width=width, encoding="32FC1", is_bigendian=0,
            step=width * 4, data=h.view(np.uint8).copy(),
        )
    return grid, heights


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("recording", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--depth", choices=["32FC1", "16UC1"], default="32FC1")
    ap.add_argument("--node", default="sim")
    args = ap.parse_args()
    count = 0
    with Writer(args.out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = {
            topic: w.add_connection(topic, msgtype, typestore=STORE)
            for topic, msgtype in [
                (RGB, "sensor_msgs/msg/Image"),
                (DEPTH, "sensor_msgs/msg/Image"),
                (INFO, "sensor_msgs/msg/CameraInfo"),
                (TF, "tf2_msgs/msg/TFMessage"),
                (TF_STATIC, "tf2_msgs/msg/TFMessage"),
                (MAP, "nav_msgs/msg/OccupancyGrid"),
                (HEIGHTS, "sensor_msgs/msg/Image"),
            ]
        }

        def write(topic, ns, msg, typename):
            w.write(conn[topic], ns, bytes(STORE.serialize_cdr(msg, typename)))

        last_grid = None
        for obs in observations(args.recording, args.node):
            ns, rgb = obs["rgb"]
            info = json.loads(obs["camera_info"][1])
            if count == 0:
                tf_static = T["tf2_msgs/msg/TFMessage"](
                    transforms=[transform(ns, "base_footprint", "torso_lift_link", BASE_FROM_TORSO)]
                )
                write(TF_STATIC, ns, tf_static, "tf2_msgs/msg/TFMessage")
            world_from_base = pose3(info["world_from_base"])
            odom_from_base = compose(inverse(MAP_FROM_ODOM), world_from_base)
            torso_from_camera = compose(inverse(BASE_FROM_TORSO), pose3(info["base_from_camera"]))
            tf = T["tf2_msgs/msg/TFMessage"](
                transforms=[
                    transform(ns, "map", "odom", MAP_FROM_ODOM),
                    transform(ns, "odom", "base_footprint", odom_from_base),
                    transform(ns, "torso_lift_link", "xtion_rgb_optical_frame", torso_from_camera),
                ]
            )
            write(TF, ns, tf, "tf2_msgs/msg/TFMessage")
            grid_body = obs["occupancy"][1]
            if grid_body != last_grid:
                grid, heights = grid_msgs(ns, grid_body)
                write(MAP, ns, grid, "nav_msgs/msg/OccupancyGrid")
                if heights is not None:
                    write(HEIGHTS, ns, heights, "sensor_msgs/msg/Image")
                last_grid = grid_body
            write(INFO, ns, info_msg(ns, info), "sensor_msgs/msg/CameraInfo")
            write(RGB, ns, image_msg(ns, rgb), "sensor_msgs/msg/Image")
            write(DEPTH, ns, depth_msg(ns, obs["depth"][1], args.depth), "sensor_msgs/msg/Image")
            count += 1
    print(json.dumps({"observations": count, "bag": str(args.out)}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
