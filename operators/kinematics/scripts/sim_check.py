"""End-to-end check of the validator against the simulator (the judge): for each task and
trial, move the base to the scene's reference pose (`sim_bridge.demo.base_for`), validate the
first step with our validator (`examples/validate_json`), and execute the trajectory.

Usage (from the repo root, after `cargo build --release -p dataflow-kinematics --example validate_json`):
    .venv/bin/python operators/kinematics/scripts/sim_check.py BIN [TRIALS] [KINDS]
KINDS: comma-separated `demo.base_for` kinds, default "good" (also "too_far", "beside_hinge").
Prints one line per trial and a JSON summary.
"""
import json
import os
import subprocess
import sys

REPO = os.path.abspath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..", ".."))
sys.path.insert(0, REPO)

from sim_bridge import demo, occupancy, truth, wire  # noqa: E402
from sim_bridge.bridge import Bridge  # noqa: E402
from sim_bridge.scene import available_tasks  # noqa: E402


def command(bridge, value):
    return json.loads(bridge.handle(wire.encode_json(value))[-1][2])


def main():
    binary = sys.argv[1]
    trials = int(sys.argv[2]) if len(sys.argv) > 2 else 1
    kinds = sys.argv[3].split(",") if len(sys.argv) > 3 else ["good"]
    bridge = Bridge()
    summary = {}
    rid = 1
    for task in available_tasks():
        for trial, kind in [(t, k) for t in range(trials) for k in kinds]:
            command(bridge, {"type": "reset", "request_id": rid, "task": task, "trial": trial})
            world = bridge.world
            if kind == "beside_hinge" and world.bodies[world.trial.scene.steps[0].object].placed.spec.articulation is None:
                continue
            x, y, yaw = demo.base_for(world, 0, kind)
            counts = summary.setdefault(kind, {"trials": 0, "valid": 0, "executed_success": 0, "reasons": {}})
            moved = command(bridge, {"type": "move_base", "request_id": rid + 1, "pose": wire.pose2(x, y, yaw)})
            gt = truth.ground_truth(world)
            grid = occupancy.occupancy_grid(world)
            inp = {"base_pose": {"x": x, "y": y, "yaw": yaw}, "ground_truth": gt, "step": 0,
                   "occupancy": {"width": int(grid.cells.shape[1]), "height": int(grid.cells.shape[0]),
                                 "resolution": grid.resolution, "origin_x": grid.origin_x, "origin_y": grid.origin_y,
                                 "cells": grid.cells.ravel().tolist()}}
            out = subprocess.run([binary], input=json.dumps(inp), capture_output=True, text=True)
            if out.returncode != 0:
                print(task, trial, "validator error", out.stderr.strip())
                continue
            r = json.loads(out.stdout)
            counts["trials"] += 1
            line = f"{task} trial {trial} {kind}: base ok={moved['ok']} valid={r['ok']}"
            if r["ok"]:
                counts["valid"] += 1
                o = command(bridge, {"type": "execute", "request_id": rid + 2, "step": 0, "trajectory": r["trajectory"]})
                counts["executed_success"] += bool(o.get("success"))
                line += f" executed success={o.get('success')} failure={o.get('failure')}"
            else:
                reason = r["failure"]["kind"]
                counts["reasons"][reason] = counts["reasons"].get(reason, 0) + 1
                line += f" failure={r['failure']}"
            print(line, flush=True)
            rid += 3
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
