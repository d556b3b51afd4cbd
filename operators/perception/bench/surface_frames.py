"""Frames for `bench_surface`: the simulator bridge's first observation (the reset of each
trial) of every task, as the message bodies the graph would carry: depth, camera info and the
occupancy grid with its ground-truth heights layer (the bridge's vertical ray casts).

Usage: python surface_frames.py OUT_DIR WIDTH HEIGHT TRIALS [SEED]

Writes OUT_DIR/<task>_t<trial>/{depth,camera_info,occupancy}.bin and prints one JSON object:
{"frames": [{"task", "trial", "dir"}], "tasks": [...], "seed": ...}.
"""

import json
import sys
from pathlib import Path

# The repository root (operators/perception/bench/ -> ../../..), for the `sim_bridge` package.
sys.path.insert(0, str(Path(__file__).resolve().parents[3]))

from sim_bridge.bridge import Bridge, BridgeConfig  # noqa: E402
from sim_bridge.scene import DEFAULT_SEED, available_tasks  # noqa: E402


def main() -> None:
    out, width, height, trials = Path(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    seed = int(sys.argv[5]) if len(sys.argv) > 5 else DEFAULT_SEED
    bridge = Bridge(BridgeConfig(seed=seed, width=width, height=height))
    frames = []
    try:
        for task in available_tasks():
            for trial in range(trials):
                command = {"type": "reset", "request_id": 1, "task": task, "trial": trial}
                messages = bridge.handle(json.dumps(command).encode())
                frame_dir = out / f"{task}_t{trial}"
                frame_dir.mkdir(parents=True, exist_ok=True)
                wanted = {"depth", "camera_info", "occupancy"}
                for name, _kind, body in messages:
                    if name in wanted:
                        (frame_dir / f"{name}.bin").write_bytes(body)
                        wanted.discard(name)
                if wanted:
                    raise SystemExit(f"{task} trial {trial}: the bridge sent no {sorted(wanted)}")
                frames.append({"task": task, "trial": trial, "dir": str(frame_dir)})
    finally:
        bridge.close()
    print(json.dumps({"frames": frames, "tasks": available_tasks(), "seed": seed}))


if __name__ == "__main__":
    main()
