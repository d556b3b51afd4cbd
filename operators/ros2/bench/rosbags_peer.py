"""The peer of `dataflow bench ros2`: a 1280x720 rgb8 image and a 16UC1 depth image serialised
by `rosbags` (ROS 2 Humble types, little endian) into DIR/rgb.cdr and DIR/depth.cdr, then timed
deserialising the pair with `rosbags`' CDR deserialiser (its own fast path), N times:

    rosbags_peer.py DIR N

Prints {"rosbags_p50_ms": ..., "samples": N, "rgb_bytes": ..., "depth_bytes": ...}.
"""

import json
import sys
import time
from pathlib import Path

import numpy as np
from rosbags.typesys import Stores, get_typestore

STORE = get_typestore(Stores.ROS2_HUMBLE)
T = STORE.types
IMAGE = "sensor_msgs/msg/Image"


def image(encoding: str, step: int, data: np.ndarray):
    return T[IMAGE](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=1700000000, nanosec=5), frame_id="xtion_rgb_optical_frame"),
        height=720, width=1280, encoding=encoding, is_bigendian=0, step=step, data=data,
    )


def main(out: Path, n: int) -> None:
    rng = np.random.default_rng(7)
    rgb = image("rgb8", 1280 * 3, rng.integers(0, 256, 1280 * 720 * 3, dtype=np.uint8))
    mm = rng.integers(400, 8000, 1280 * 720, dtype=np.uint16)
    depth = image("16UC1", 1280 * 2, mm.view(np.uint8))
    rgb_cdr, depth_cdr = bytes(STORE.serialize_cdr(rgb, IMAGE)), bytes(STORE.serialize_cdr(depth, IMAGE))
    (out / "rgb.cdr").write_bytes(rgb_cdr)
    (out / "depth.cdr").write_bytes(depth_cdr)
    times = []
    for _ in range(n):
        t = time.perf_counter()
        a = STORE.deserialize_cdr(rgb_cdr, IMAGE)
        b = STORE.deserialize_cdr(depth_cdr, IMAGE)
        times.append((time.perf_counter() - t) * 1e3)
        assert a.width == 1280 and b.encoding == "16UC1"
    times.sort()
    print(json.dumps({"rosbags_p50_ms": times[n // 2], "samples": n, "rgb_bytes": len(rgb_cdr), "depth_bytes": len(depth_cdr)}))


if __name__ == "__main__":
    main(Path(sys.argv[1]), int(sys.argv[2]))
