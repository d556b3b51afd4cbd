"""The scripted reference: a good base pose succeeds, bad ones fail with the right reason."""

from __future__ import annotations

import pytest

from sim_bridge.bridge import Bridge
from sim_bridge.demo import run_demo

GOOD = [(t, i) for t in ("throw_can", "move_pot", "mug_on_shelf", "open_cabinet", "open_dishwasher") for i in (0, 1, 5)]


@pytest.mark.parametrize("task, trial", GOOD)
def test_good_base_pose_succeeds(bridge: Bridge, task: str, trial: int) -> None:
    outcomes = run_demo(bridge, task, trial)
    executes = [o for o in outcomes if o["command"] == "execute"]
    assert len(executes) == len(bridge.world.trial.scene.steps)  # type: ignore[union-attr]
    assert all(o["success"] for o in executes), outcomes[-1]
    m = executes[0]["measured"]
    if task.startswith("open"):
        assert m["opening_m"] >= 0.2
    else:
        assert executes[-1]["measured"]["distance_to_target_m"] <= 0.3


@pytest.mark.parametrize("task, trial", [(t, i) for t in ("throw_can", "move_pot", "mug_on_shelf", "open_cabinet", "open_dishwasher")
                                         for i in (0, 1)])
def test_too_far_is_unreachable(bridge: Bridge, task: str, trial: int) -> None:
    last = run_demo(bridge, task, trial, "too_far")[-1]
    assert last["command"] == "execute" and last["success"] is False
    assert last["failure"]["kind"] == "unreachable", last


@pytest.mark.parametrize("trial", [0, 2, 3])
def test_beside_the_cabinet_facing_the_hinge_fails(bridge: Bridge, trial: int) -> None:
    last = run_demo(bridge, "open_cabinet", trial, "beside_hinge")[-1]
    assert last.get("success") is not True
    assert last["failure"]["kind"] in {"unreachable", "arm_collision", "grasp_slipped", "base_collision"}, last
