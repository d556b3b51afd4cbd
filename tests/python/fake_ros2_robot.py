"""A ROS 2 robot as rmw_zenoh puts it on Zenoh, for testing `ros2-bridge`: the sensor frames of
one of our recordings, CDR-encoded by the `rosbags` package, published under rmw_zenoh's key
expressions (`<domain>/<topic>/<DDS type>/<RIHS01 hash>`, ROS 2 Jazzy's hashes from rosbags),
and the bridge's base goals, trajectories and outcomes received and decoded by `rosbags`:

    fake_ros2_robot.py REC.mcap PORT OUT.json [--timeout S] [--latched TOPIC ...] [--drive-s S]

It listens (a Zenoh peer) on tcp/127.0.0.1:PORT, publishes observation 0 (tf_static, tf, map,
map heights, camera info, rgb, depth, all stamped as the recorded image) every 100 ms, and moves
to the next observation when a base goal or an arm trajectory arrives, as a robot that has
moved shows a new view.

A base goal is driven the way Nav2 does it: the goal is listed ACCEPTED on
`/navigate_to_pose/_action/status` (action_msgs/GoalStatusArray, a new goal id), the robot
shows the view it had, stamped anew, for `--drive-s` seconds (the way there), then the goal is
listed SUCCEEDED and the next observation is shown (`--abort-goals`: listed ABORTED, and the
robot stays).

A trajectory on a controller's topic (arm, torso, gripper) is executed in its own time: the
robot's `/joint_states` (published every cycle) take the last point's positions once its
`time_from_start` has passed; while the arm moves the robot shows the view it had, stamped
anew, and the next observation once the motion is over.

The ROS graph as the robot's rmw_zenoh sees it: the liveliness tokens under `@ros2_lv/0/**`,
parsed as rmw_zenoh_cpp's `Entity::make` parses them (`liveliness_utils.cpp`: the
`KeyexprIndex` layout, `%` for `/` in names, a 6-field QoS), go into OUT.json as `graph`.

`--latched` topics are transient-local, as a robot's `/tf_static` and `/map` are: `/tf_static`
is published once, the others when they change, each kept (its latest message) in a
publication cache the way rmw_zenoh's is, a queryable on `<this session's id>/<key>` that
answers with the publication's own key. They are published before any subscriber can be
there, so a subscriber gets them from the cache or not at all. It stops when a trial outcome arrives (or after the timeout) and writes
what it received to OUT.json: for each message its topic, key expression, decoded fields
(frame id, stamp, joint names, ...) and attachment length.
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

sys.path.insert(0, str(Path(__file__).resolve().parent))
import recording_to_rosbag2 as frames  # noqa: E402

JAZZY = get_typestore(Stores.ROS2_JAZZY)
NAV2_STATUS = "/navigate_to_pose/_action/status"
ACCEPTED, SUCCEEDED, ABORTED = 1, 4, 6


def key(topic: str, typename: str) -> str:
    pkg, kind, name = typename.split("/")
    return f"0/{topic.lstrip('/')}/{pkg}::{kind}::dds_::{name}_/{JAZZY.hash_rihs01(typename)}"


def observations(rec: Path, delay_ns: int = 0):
    """Each observation as [(topic, typename, message)], from the recording's bridge frames,
    stamped `delay_ns` after the recorded image (a later view of the same scene)."""
    out = []
    for index, obs in enumerate(frames.observations(rec, "sim")):
        ns, rgb = obs["rgb"]
        ns += delay_ns
        info = json.loads(obs["camera_info"][1])
        world_from_base = frames.pose3(info["world_from_base"])
        odom_from_base = frames.compose(frames.inverse(frames.MAP_FROM_ODOM), world_from_base)
        torso_from_camera = frames.compose(frames.inverse(frames.BASE_FROM_TORSO), frames.pose3(info["base_from_camera"]))
        tf_msg = frames.T["tf2_msgs/msg/TFMessage"]
        grid, heights = frames.grid_msgs(ns, obs["occupancy"][1])
        messages = [
            (frames.TF_STATIC, "tf2_msgs/msg/TFMessage",
             tf_msg(transforms=[frames.transform(ns, "base_footprint", "torso_lift_link", frames.BASE_FROM_TORSO)])),
            (frames.TF, "tf2_msgs/msg/TFMessage", tf_msg(transforms=[
                frames.transform(ns, "map", "odom", frames.MAP_FROM_ODOM),
                frames.transform(ns, "odom", "base_footprint", odom_from_base),
                frames.transform(ns, "torso_lift_link", "xtion_rgb_optical_frame", torso_from_camera),
            ])),
            (frames.MAP, "nav_msgs/msg/OccupancyGrid", grid),
        ]
        if heights is not None:
            messages.append((frames.HEIGHTS, "sensor_msgs/msg/Image", heights))
        messages += [
            (frames.INFO, "sensor_msgs/msg/CameraInfo", frames.info_msg(ns, info)),
            (frames.RGB, "sensor_msgs/msg/Image", frames.image_msg(ns, rgb)),
            (frames.DEPTH, "sensor_msgs/msg/Image", frames.depth_msg(ns, obs["depth"][1], "32FC1")),
        ]
        out.append([(t, ty, bytes(JAZZY.serialize_cdr(m, ty))) for t, ty, m in messages])
    return out


def parse_token(key: str):
    """A liveliness token as rmw_zenoh reads it, or None where rmw_zenoh would refuse it."""
    parts = key.split("/")
    kinds = {"NN": "node", "MP": "publisher", "MS": "subscription", "SS": "service", "SC": "client"}
    if len(parts) < 9 or parts[0] != "@ros2_lv" or parts[5] not in kinds or any(p == "" for p in parts):
        return None
    demangle = lambda name: name.replace("%", "/")  # noqa: E731
    entity = {"domain": int(parts[1]), "session": parts[2], "node_id": parts[3], "id": parts[4],
              "kind": kinds[parts[5]], "enclave": demangle(parts[6]), "namespace": demangle(parts[7]),
              "node": demangle(parts[8])}
    if entity["kind"] != "node":
        if len(parts) != 13:
            return None
        # keyexpr_to_qos: 6 fields; history, deadline, lifespan with 2 parts, liveliness with 3.
        qos = parts[12].split(":")
        if len(qos) < 6 or any(len(q.split(",")) < n for q, n in zip(qos[2:6], [2, 2, 2, 3])):
            return None
        entity.update({"topic": demangle(parts[9]), "type": demangle(parts[10]), "hash": parts[11], "qos": parts[12]})
    elif len(parts) != 9:
        return None
    return entity


def stamp_of(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("recording", type=Path)
    ap.add_argument("port", type=int)
    ap.add_argument("out", type=Path)
    ap.add_argument("--timeout", type=float, default=120.0)
    ap.add_argument("--latched", nargs="*", default=[])
    ap.add_argument("--drive-s", type=float, default=0.5)
    ap.add_argument("--abort-goals", action="store_true", help="Nav2 aborts every goal after the drive")
    args = ap.parse_args()
    obs = observations(args.recording)
    # The views on the way: each observation's, stamped 1 ms later.
    en_route = observations(args.recording, 1_000_000)
    latched = set(args.latched)

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{args.port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)

    lock = threading.Lock()
    state = {"current": 0, "done": False, "arrive_at": None, "arm_done_at": None}
    joints: dict[str, float] = {}  # the robot's joint positions, as /joint_states shows them
    motions = []  # [(monotonic end, {joint: position})], applied when they end
    joint_pub = session.declare_publisher(key("/joint_states", "sensor_msgs/msg/JointState"))
    received = []
    status_key = key(NAV2_STATUS, "action_msgs/msg/GoalStatusArray")
    status_pub = session.declare_publisher(status_key)
    goals = []  # [(uuid bytes, accepted ns, status)]

    def publish_status():
        """Nav2's goal status list (the caller holds the lock)."""
        T = JAZZY.types
        msg = T["action_msgs/msg/GoalStatusArray"](status_list=[
            T["action_msgs/msg/GoalStatus"](
                goal_info=T["action_msgs/msg/GoalInfo"](
                    goal_id=T["unique_identifier_msgs/msg/UUID"](uuid=np.frombuffer(uuid, np.uint8)),
                    stamp=T["builtin_interfaces/msg/Time"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)),
                status=status)
            for uuid, ns, status in goals])
        status_pub.put(bytes(JAZZY.serialize_cdr(msg, "action_msgs/msg/GoalStatusArray")))

    def on(topic: str, typename: str, advances: bool):
        def callback(sample):
            msg = JAZZY.deserialize_cdr(bytes(sample.payload.to_bytes()), typename)
            entry = {"topic": topic, "key": str(sample.key_expr), "type": typename, "received_ns": time.time_ns(),
                     "attachment_bytes": len(sample.attachment.to_bytes()) if sample.attachment is not None else 0}
            if typename == "std_msgs/msg/String":
                entry["data"] = json.loads(msg.data)
            else:
                entry["frame_id"] = msg.header.frame_id
                entry["stamp_ns"] = stamp_of(msg)
            if typename == "geometry_msgs/msg/PoseStamped":
                p, q = msg.pose.position, msg.pose.orientation
                entry["pose"] = [p.x, p.y, p.z, q.x, q.y, q.z, q.w]
            if typename == "trajectory_msgs/msg/JointTrajectory":
                entry["joint_names"] = list(msg.joint_names)
                entry["points"] = len(msg.points)
                entry["last_time_from_start"] = [msg.points[-1].time_from_start.sec, msg.points[-1].time_from_start.nanosec]
                entry["times"] = [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points]
                entry["positions"] = [[float(x) for x in p.positions] for p in msg.points]
            with lock:
                received.append(entry)
                if typename == "geometry_msgs/msg/PoseStamped":
                    # Nav2: accepted now, succeeded after the drive (the main loop).
                    goals.append((len(goals).to_bytes(16, "little"), time.time_ns(), ACCEPTED))
                    publish_status()
                    state["arrive_at"] = time.monotonic() + args.drive_s
                elif typename == "trajectory_msgs/msg/JointTrajectory":
                    # The controller: at the last point once its time has passed.
                    end = time.monotonic() + entry["times"][-1]
                    motions.append((end, dict(zip(msg.joint_names, entry["positions"][-1]))))
                    if advances:
                        state["arm_done_at"] = end
                if typename == "std_msgs/msg/String":
                    state["done"] = True
        return session.declare_subscriber(key(topic, typename), callback)

    graph = []

    def on_token(sample):
        if sample.kind == zenoh.SampleKind.PUT:
            with lock:
                graph.append(parse_token(str(sample.key_expr)) or {"refused": str(sample.key_expr)})

    tokens = session.liveliness().declare_subscriber("@ros2_lv/0/**", on_token, history=True)
    subs = [
        on("/goal_pose", "geometry_msgs/msg/PoseStamped", True),
        on("/arm_left_controller/joint_trajectory", "trajectory_msgs/msg/JointTrajectory", True),
        on("/torso_controller/joint_trajectory", "trajectory_msgs/msg/JointTrajectory", False),
        on("/gripper_left_controller/joint_trajectory", "trajectory_msgs/msg/JointTrajectory", False),
        on("/dataflow/trial_outcome", "std_msgs/msg/String", False),
    ]
    # The publication caches: key -> latest payload, answered from `<zid>/<key>`.
    cache: dict[str, bytes] = {}
    cache_replies: dict[str, int] = {}

    def answer(topic: str, k: str):
        def handler(query):
            with lock:
                payload = cache.get(k)
                if payload is not None:
                    cache_replies[topic] = cache_replies.get(topic, 0) + 1
            if payload is not None:
                query.reply(k, payload)
        return handler

    queryables = [session.declare_queryable(f"{session.zid()}/{key(topic, typename)}", answer(topic, key(topic, typename)), complete=True)
                  for topic, typename, _ in obs[0] if topic in latched]
    publishers = {}
    deadline = time.monotonic() + args.timeout
    published = 0
    while time.monotonic() < deadline:
        with lock:
            if state["done"]:
                break
            driving = state["arrive_at"] is not None and time.monotonic() < state["arrive_at"]
            if state["arrive_at"] is not None and not driving:
                state["arrive_at"] = None
                uuid, ns, _ = goals[-1]
                if args.abort_goals:
                    goals[-1] = (uuid, ns, ABORTED)
                else:
                    state["current"] = min(state["current"] + 1, len(obs) - 1)
                    goals[-1] = (uuid, ns, SUCCEEDED)
                publish_status()
            now = time.monotonic()
            for end, positions in [m for m in motions if m[0] <= now]:
                joints.update(positions)
            motions[:] = [m for m in motions if m[0] > now]
            if state["arm_done_at"] is not None and now >= state["arm_done_at"]:
                state["arm_done_at"] = None
                state["current"] = min(state["current"] + 1, len(obs) - 1)
            # While the arm moves, the view it had, stamped anew.
            driving = driving or state["arm_done_at"] is not None
            current = state["current"]
            T = JAZZY.types
            joint_state = T["sensor_msgs/msg/JointState"](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](sec=time.time_ns() // 10**9, nanosec=time.time_ns() % 10**9),
                    frame_id=""),
                name=list(joints), position=np.array(list(joints.values()), np.float64),
                velocity=np.array([], np.float64), effort=np.array([], np.float64))
            joint_pub.put(bytes(JAZZY.serialize_cdr(joint_state, "sensor_msgs/msg/JointState")))
        view = en_route[current] if driving else obs[current]
        for topic, typename, payload in view:
            k = key(topic, typename)
            if topic in latched:
                with lock:
                    if k in cache and (topic == frames.TF_STATIC or cache[k] == payload):
                        continue  # static: once; latched: on change
                    cache[k] = payload
            if k not in publishers:
                publishers[k] = session.declare_publisher(k)
            publishers[k].put(payload)
        published += 1
        time.sleep(0.1)
    with lock:
        summary = {"observations": len(obs), "last_observation": state["current"], "cycles": published,
                   "finished": state["done"], "received": received, "cache_replies": cache_replies,
                   "graph": graph}
    args.out.write_text(json.dumps(summary, indent=1))
    del subs, queryables, tokens
    session.close()
    return 0 if summary["finished"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
