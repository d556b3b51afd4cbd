"""Timing figures for the report: reset (scene build + ground truth, no render), one 1280x720
render (RGB + depth + segmentation), the occupancy grid, and one trajectory execution (the
scripted open_cabinet primitive, collision checks at every interpolated step). Medians of a
few runs on this machine; printed as JSON by ``python -m sim_bridge timing``."""

from __future__ import annotations

import statistics
import time
from typing import Any

from . import occupancy, sensors, truth, wire
from .bridge import Bridge, BridgeConfig
import numpy as np

from .demo import base_for, plan_step, run_demo
from .scene import generate_trial, load_task
from .world import build_world


def _median(fn: Any, n: int) -> tuple[float, list[float]]:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def measure(runs: int = 5) -> dict[str, Any]:
    bridge = Bridge(BridgeConfig(width=1280, height=720, occupancy=False))
    scene = load_task("open_cabinet")
    state: dict[str, Any] = {"i": 0}

    def reset() -> None:
        if bridge.world is not None:
            bridge.world.remove()
        bridge.world = build_world(bridge.client, bridge.robot, generate_trial(scene, state["i"] % 20))
        truth.ground_truth(bridge.world)
        state["i"] += 1

    reset_s, _ = _median(reset, runs)
    full = Bridge(BridgeConfig(width=1280, height=720, occupancy=True))
    full_reset_s, _ = _median(lambda: full.handle(wire.encode_json(
        {"type": "reset", "request_id": 0, "task": "open_cabinet", "trial": 1})), 3)
    full.close()
    import pybullet as pb
    w = bridge.world
    assert w is not None
    view = pb.computeViewMatrix([0, 0, 1.2], [0, 1, 0.8], [0, 0, 1])
    proj = sensors.projection(sensors.CameraSpec())
    rgb_only_s, _ = _median(lambda: pb.getCameraImage(1280, 720, view, proj, renderer=pb.ER_TINY_RENDERER,
                                                      flags=pb.ER_NO_SEGMENTATION_MASK, physicsClientId=w.client), runs)
    render_s, _ = _median(lambda: sensors.render(bridge.world, sensors.CameraSpec(1280, 720)), runs)  # type: ignore[arg-type]
    grid_s, _ = _median(lambda: occupancy.occupancy_grid(bridge.world), 3)  # type: ignore[arg-type]
    encode_s, _ = _median(lambda: wire.encode_depth(sensors.render(bridge.world, sensors.CameraSpec(320, 180)).depth), 3)  # type: ignore[arg-type]
    small = Bridge(BridgeConfig(width=64, height=36, occupancy=False))
    execute_s, ik_s = [], []
    for trial in range(runs):
        run_demo(small, "open_cabinet", trial, steps=0)
        assert small.world is not None and small.actuator is not None
        x, y, yaw = base_for(small.world, 0)
        small.actuator.move_base(x, y, yaw)
        t0 = time.perf_counter()
        cmd = wire.parse_command(wire.encode_json(plan_step(small, 0, np.random.default_rng(trial), 2)))
        ik_s.append(time.perf_counter() - t0)
        assert cmd.trajectory is not None
        t0 = time.perf_counter()
        small.actuator.execute(0, cmd.trajectory)
        execute_s.append(time.perf_counter() - t0)
    bridge.close()
    small.close()
    return {
        "machine_note": "2 shared cores, pybullet 3.2.7 DIRECT + TinyRenderer",
        "reset_s_median": reset_s,
        "render_1280x720_s_median": render_s,
        "render_1280x720_rgb_depth_only_s_median": rgb_only_s,
        "bridge_reset_command_full_s_median (build + truth + 1280x720 sensors + grid + encode)": full_reset_s,
        "occupancy_grid_200x200_s_median": grid_s,
        "render_320x180_plus_depth_encode_s_median": encode_s,
        "execute_trajectory_s_median": statistics.median(execute_s),
        "demo_ik_planning_s_median (test-only)": statistics.median(ik_s),
        "runs": runs,
    }
