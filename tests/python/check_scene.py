"""Reads a recording's 3-D scene with the official `mcap` package (not our reader) and prints
what it found as JSON: the transform chain, the point cloud against the back-projected points,
the candidates shown per round against the sampler's, and the robot the IK validator posed
(its bodies against the triangle lists drawn).

    check_scene.py REC.mcap
"""

import base64
import json
import struct
import sys

from mcap.reader import make_reader


def main(path: str) -> None:
    tf_chain = []
    cloud_vs_points = []
    native_points = []
    cloud_points = []
    candidates = []
    scene_labels = []
    robot_bodies = []
    robot_drawn = []
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            topic = channel.topic
            if topic.endswith("/camera_info/foxglove_tf") and not tf_chain:
                for t in json.loads(message.data)["transforms"]:
                    tf_chain.append([t["parent_frame_id"], t["child_frame_id"]])
            elif topic == "/backproject/points":
                # The wire format (docs/wire-format.md): count, invalid_count, frame, 0 (u32 each),
                # then count x (x, y, z) f32.
                count = struct.unpack_from("<I", message.data, 0)[0]
                native_points.append(struct.unpack_from(f"<{3 * count}f", message.data, 16))
            elif topic == "/backproject/points/foxglove":
                view = json.loads(message.data)
                data = base64.b64decode(view["data"])
                cloud_points.append(struct.unpack(f"<{len(data) // 4}f", data))
                assert view["point_stride"] == 12 and view["frame_id"] == "world", view
            elif topic == "/sampler/candidates":
                candidates.append(len(json.loads(message.data)["candidates"]))
            elif topic == "/ik/robot":
                robot_bodies.append([b["vertices"] for b in json.loads(message.data)["bodies"]])
            elif topic == "/ik/robot/foxglove":
                entity = json.loads(message.data)["entities"][0]
                assert entity["frame_id"] == "world", entity["frame_id"]
                drawn = []
                for t in entity["triangles"]:
                    assert len(t["indices"]) % 3 == 0 and max(t["indices"]) < len(t["points"]), t["indices"]
                    drawn.append([[p["x"], p["y"], p["z"]] for p in t["points"]])
                robot_drawn.append(drawn)
            elif topic == "/sampler/candidates/foxglove":
                entity = json.loads(message.data)["entities"][0]
                # One number per candidate, and g's label.
                scene_labels.append(len(entity["texts"]) - 1)
    for native, cloud in zip(native_points, cloud_points):
        # The view keeps every k-th point beyond 20,000 (POINT_CLOUD_VIEW_MAX in record.rs).
        n = len(native) // 3
        k = max(1, -(-n // 20000))
        kept = [native[i : i + 3] for i in range(0, 3 * n, 3 * k)]
        shown = [cloud[i : i + 3] for i in range(0, len(cloud), 3)]
        cloud_vs_points.append(kept == shown)
    rounds = list(zip(candidates, scene_labels))
    # Each validated trajectory's robot: (bodies, triangle lists drawn, every list's points are
    # its body's vertices).
    robots = []
    for bodies, drawn in zip(robot_bodies, robot_drawn):
        same = len(bodies) == len(drawn) and all(
            len(b) == len(d) and all(abs(u - v) < 1e-6 for bv, dv in zip(b, d) for u, v in zip(bv, dv))
            for b, d in zip(bodies, drawn)
        )
        robots.append([len(bodies), len(drawn), same])
    print(
        json.dumps(
            {
                "tf_chain": tf_chain,
                "clouds": len(cloud_points),
                "clouds_equal_points": cloud_vs_points,
                "rounds": rounds,
                "robots": robots,
            },
            sort_keys=True,
        )
    )


if __name__ == "__main__":
    main(sys.argv[1])
