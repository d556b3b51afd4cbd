"""CLI: ``python -m sim_bridge validate | demo --task T --trial I | node | timing``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

EXAMPLES = Path(__file__).parent / "examples"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m sim_bridge")
    sub = ap.add_subparsers(dest="cmd", required=True)
    v = sub.add_parser("validate", help="check all trials of all tasks")
    v.add_argument("--trials", type=int, default=20)
    v.add_argument("--task", action="append")
    d = sub.add_parser("demo", help="scripted reference: good base pose + pybullet IK")
    d.add_argument("--task", required=True)
    d.add_argument("--trial", type=int, default=0)
    d.add_argument("--pose", default="good", choices=["good", "too_far", "beside_hinge"])
    d.add_argument("--png", type=Path, help="save the initial camera image here (default examples/<task>.png)")
    sub.add_parser("node", help="run as a dataflow node (DATAFLOW_* environment)")
    sub.add_parser("timing", help="time reset, 1280x720 render and trajectory execution (JSON)")
    args = ap.parse_args(argv)

    if args.cmd == "node":
        from .node import run
        return run()
    if args.cmd == "timing":
        from .timing import measure
        print(json.dumps(measure(), indent=1))
        return 0

    import pybullet as pb
    from .scene import available_tasks, load_task

    if args.cmd == "validate":
        from .robot import load_robot
        from .validate import check_task
        client = pb.connect(pb.DIRECT)
        robot = load_robot(client)
        all_ok = True
        for task in args.task or available_tasks():
            checks = check_task(client, robot, load_task(task), args.trials)
            good = sum(c.ok for c in checks)
            print(f"{task}: {good}/{len(checks)} ok", flush=True)
            for c in checks:
                for p in c.problems:
                    print(f"  trial {c.trial}: {p}")
            all_ok &= good == len(checks)
        return 0 if all_ok else 1

    from .bridge import Bridge, BridgeConfig
    from .demo import run_demo
    from .png import write_png
    from . import sensors
    bridge = Bridge(BridgeConfig(occupancy=False, width=320, height=180))
    bridge.handle(json.dumps({"type": "reset", "request_id": 0, "task": args.task, "trial": args.trial}).encode())
    if bridge.world is not None:
        frame = sensors.render(bridge.world, sensors.CameraSpec(640, 360))
        write_png(args.png or EXAMPLES / f"{args.task}.png", frame.rgb)
    outcomes = run_demo(bridge, args.task, args.trial, args.pose)
    for o in outcomes:
        print(json.dumps(o))
    if bridge.world is not None and args.png is None and args.pose == "good":
        write_png(EXAMPLES / f"{args.task}_after.png", sensors.render_observer(bridge.world, sensors.CameraSpec(640, 360, 60.0)))
    last = outcomes[-1]
    return 0 if last.get("ok") and last.get("success", True) else 1


if __name__ == "__main__":
    sys.exit(main())
