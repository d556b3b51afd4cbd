from __future__ import annotations

import json
from pathlib import Path

import pybullet as pb
import pytest

from sim_bridge import wire
from sim_bridge.bridge import Bridge, BridgeConfig
from sim_bridge.demo import run_demo
from sim_bridge.scene import SceneError, available_tasks, generate_trial, load_task, parse_scene

FIVE = ["move_pot", "mug_on_shelf", "open_cabinet", "open_dishwasher", "throw_can"]


def test_the_five_tasks_exist() -> None:
    assert available_tasks() == FIVE


@pytest.mark.parametrize("task", FIVE)
def test_trials_are_deterministic_and_distinct(task: str) -> None:
    scene = load_task(task)
    a, b = generate_trial(scene, 3), generate_trial(scene, 3)
    assert [(o.x, o.y, o.yaw) for o in a.objects] == [(o.x, o.y, o.yaw) for o in b.objects]
    assert a.base == b.base
    c = generate_trial(scene, 4)
    assert a.base != c.base
    assert generate_trial(scene, 3, seed=7).base != a.base


@pytest.mark.parametrize("raw, needle", [
    ({"task": "x"}, "missing field"),
    ({"task": "x", "instruction": "i", "objects": [], "steps": [], "initial_base": {}, "colour": 1}, "unknown field"),
    ({"task": "x", "instruction": "i", "initial_base": {}, "steps": [],
      "objects": [{"name": "a", "pose": {}, "parts": [{"name": "p", "shape": "cone"}]}]}, "shape"),
    ({"task": "x", "instruction": "i", "initial_base": {}, "steps": [],
      "objects": [{"name": "a", "pose": {}, "parts": [{"name": "p", "shape": "box", "size": [1, float("nan"), 1]}]}]}, "finite"),
    ({"task": "x", "instruction": "i", "initial_base": {}, "objects": [],
      "steps": [{"object": "ghost", "part": "p", "sub_instruction": "s", "primitive": "pick", "motion": {}, "success": {}}]}, "unknown object"),
])
def test_bad_scene_files_name_the_field(raw: dict, needle: str) -> None:
    with pytest.raises(SceneError, match=needle):
        parse_scene(raw, "test.json")


SIXTH = {
    "task": "pick_box", "instruction": "pick up the box",
    "objects": [
        {"name": "table", "pose": {"x": [-0.1, 0.1], "y": [1.0, 1.1], "yaw_deg": [-95, -85]},
         "parts": [{"name": "top", "shape": "box", "size": [0.6, 0.9, 0.04], "pos": [0, 0, 0.72]},
                   {"name": "leg", "shape": "box", "size": [0.5, 0.8, 0.7], "pos": [0, 0, 0.35]}]},
        {"name": "box", "on": "table", "mass": 0.3, "color": [0.9, 0.6, 0.1, 1],
         "pose": {"x": [0.1, 0.15], "y": [-0.1, 0.1]},
         "parts": [{"name": "body", "shape": "box", "size": [0.06, 0.06, 0.15], "pos": [0, 0, 0.075]}]}],
    "steps": [{"object": "box", "part": "body", "sub_instruction": "pick up the box", "primitive": "pick",
               "grasps": [{"position": [0, 0, 0.1], "approach": [-0.866, 0, -0.5], "up": [0, 0, 1]}],
               "motion": {"type": "lift", "height_m": 0.15, "samples": 3},
               "success": {"type": "lifted", "object": "box"}, "reference_base": {"reach_m": 0.7, "lateral_m": 0.12}}],
    "initial_base": {"object": "box", "distance_m": [1.3, 1.5], "bearing_deg": [-30, 30]},
}


def test_a_sixth_task_needs_only_a_scene_file(tmp_path: Path) -> None:
    (tmp_path / "pick_box.json").write_text(json.dumps(SIXTH))
    bridge = Bridge(BridgeConfig(width=96, height=54, occupancy=False, scenes_dir=tmp_path))
    try:
        outcomes = run_demo(bridge, "pick_box", 0)
        assert outcomes[0]["ok"], outcomes[0]
        assert outcomes[-1]["success"] is True, outcomes[-1]
        assert outcomes[-1]["measured"]["lift_height_m"] >= 0.08
        task = [m for m in bridge.handle(wire.encode_json({"type": "reset", "request_id": 5, "task": "pick_box", "trial": 1}))
                if m[0] == "task"][0]
        assert json.loads(task[2])["instruction"] == "pick up the box"
    finally:
        bridge.close()


def test_validate_rule_on_some_trials() -> None:
    from sim_bridge.robot import load_robot
    from sim_bridge.validate import check_trial
    client = pb.connect(pb.DIRECT)
    try:
        robot = load_robot(client)
        for task in FIVE:
            for trial in (0, 19):
                check = check_trial(client, robot, load_task(task), trial)
                assert check.ok, (task, trial, check.problems)
    finally:
        pb.disconnect(client)


# Trial 0's initial base pose of every task, pinned: a change here changes every experiment.
PINNED_BASE = {"move_pot": (-0.207043, -0.486575, 1.549846), "mug_on_shelf": (-2.07148, -0.033161, 0.853097),
               "open_cabinet": (0.279905, -0.301288, 1.667689), "open_dishwasher": (-0.23987, -0.100024, 1.526199),
               "throw_can": (0.271012, -0.403539, 1.560985)}


@pytest.mark.parametrize("task", FIVE)
def test_trial_zero_is_pinned(task: str) -> None:
    base = generate_trial(load_task(task), 0).base
    assert tuple(round(v, 6) for v in base) == PINNED_BASE[task]
