"""Captures one pybullet frame from the sim bridge (`sim_bridge.bridge.Bridge`) as wire bodies.

    .venv/bin/python operators/projection/scripts/capture_pybullet_frame.py OUT_DIR [TASK] [TRIAL]

Writes `<output>.bin` for every message a `reset` answers (task, ground_truth, camera_info, rgb,
depth, segmentation, base_pose, occupancy, outcome): the exact bodies the graph carries. The
example `render_pybullet` turns them into the projection images.
"""
import json
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[3]
sys.path.insert(0, str(ROOT))

from sim_bridge.bridge import Bridge  # noqa: E402


def main() -> None:
    out = pathlib.Path(sys.argv[1])
    task = sys.argv[2] if len(sys.argv) > 2 else "open_cabinet"
    trial = int(sys.argv[3]) if len(sys.argv) > 3 else 0
    out.mkdir(parents=True, exist_ok=True)
    bridge = Bridge()
    try:
        command = json.dumps({"type": "reset", "request_id": 1, "task": task, "trial": trial}).encode()
        for name, _kind, body in bridge.handle(command):
            (out / f"{name}.bin").write_bytes(body)
            print(name, len(body))
    finally:
        bridge.close()


if __name__ == "__main__":
    main()
