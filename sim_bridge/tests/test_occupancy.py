"""The occupancy grid and its heights layer: the taller ray span keeps the occupancy of the old
1.6 m rule on every task, the heights are the tops of what stands in the cells, and the free
object in the robot's hand is no obstacle."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim_bridge import occupancy, wire
from sim_bridge.bridge import Bridge, BridgeConfig
from sim_bridge.demo import run_demo
from sim_bridge.scene import load_task, object_height

FIVE = ["move_pot", "mug_on_shelf", "open_cabinet", "open_dishwasher", "throw_can"]
OLD_RULE_TOP_Z = 1.6  # the ray span before the heights layer: 0.02 m .. 1.6 m


def cell_of(grid: wire.Grid, x: float, y: float) -> tuple[int, int]:
    """(row, col) of a world point."""
    return int(math.floor((y - grid.origin_y) / grid.resolution)), int(math.floor((x - grid.origin_x) / grid.resolution))


@pytest.mark.parametrize("task", FIVE)
def test_trial_zero_occupancy_is_the_old_rule_and_heights_are_the_tops(bridge: Bridge, task: str) -> None:
    bridge.reset_scene(load_task(task), 0)
    world = bridge.world
    assert world is not None
    grid = occupancy.occupancy_grid(world)
    old = occupancy.occupancy_grid(world, top_z=OLD_RULE_TOP_Z)
    assert grid.heights is not None and grid.heights.dtype == np.float32 and grid.heights.shape == grid.cells.shape
    assert np.array_equal(grid.cells, old.cells), "nothing in the scenes stands above 1.6 m: same occupancy"
    occupied = grid.cells == 100
    assert occupied.sum() > 1000 and set(np.unique(grid.cells).tolist()) == {0, 100}
    assert np.all(grid.heights[~occupied] == 0.0)
    assert np.all((grid.heights[occupied] >= occupancy.RAY_BOTTOM_Z) & (grid.heights[occupied] < OLD_RULE_TOP_Z))
    assert np.allclose(grid.heights, old.heights, atol=1e-4)
    # The top of the walls, and of every object at its own centre (where its top part is).
    assert grid.heights.max() == pytest.approx(max(1.0, *(o.z + object_height(o.spec) for o in world.trial.objects)), abs=1e-4)
    for placed in world.trial.objects:
        if placed.spec.name in ("trash_bin", "dishwasher"):
            continue  # the bin's centre is its 2 cm floor (free); the dishwasher's top is its door
        row, col = cell_of(grid, placed.x, placed.y)
        assert grid.heights[row, col] == pytest.approx(placed.z + object_height(placed.spec), abs=1e-4), placed.spec.name


def test_the_cast_leaves_robot_and_held_object_where_they_were(bridge: Bridge) -> None:
    bridge.reset_scene(load_task("throw_can"), 0)
    world = bridge.world
    assert world is not None
    can, base = world.object_pose("can"), world.robot.base_pose()
    occupancy.occupancy_grid(world, hidden=["can"])
    assert np.allclose(world.object_pose("can"), can) and np.allclose(world.robot.base_pose(), base)


def test_the_held_can_is_no_obstacle_after_a_scripted_pick() -> None:
    bridge = Bridge(BridgeConfig(width=32, height=18, occupancy=True))
    try:
        reset = {name: body for name, _, body in bridge.handle(wire.encode_json(
            {"type": "reset", "request_id": 1, "task": "throw_can", "trial": 0}))}
        world = bridge.world
        assert world is not None
        at_reset = wire.decode_grid(reset["occupancy"])
        without_can = occupancy.occupancy_grid(world, hidden=["can"])  # the same room with no can at all
        row, col = cell_of(at_reset, *world.object_pose("can")[:2, 3])
        assert at_reset.heights[row, col] == pytest.approx(0.89, abs=1e-4)  # type: ignore[index]
        assert without_can.heights[row, col] == pytest.approx(0.74, abs=1e-4)  # type: ignore[index]  # the table under it

        outcomes = run_demo(bridge, "throw_can", 0, steps=1)  # reset (the same trial), move_base, pick and lift
        assert outcomes[-1]["success"] is True, outcomes[-1]
        world = bridge.world
        assert world is not None
        assert bridge.actuator is not None and bridge.actuator.held is not None and bridge.actuator.held.name == "can"
        after_pick = wire.decode_grid([b for name, _, b in bridge.observe() if name == "occupancy"][0])
        # The can's cells are gone (its old place is the bare table top) and it is nowhere else.
        assert np.array_equal(after_pick.cells, without_can.cells)
        assert np.array_equal(after_pick.heights, without_can.heights)  # type: ignore[arg-type]
        # The defect this guards against: casting with the can in the hand puts it in the grid
        # beside the robot (here above the table edge, as a taller column).
        hand = world.robot.world_from_grasp()[:2, 3]
        with_can = occupancy.occupancy_grid(world)
        changed = np.argwhere((with_can.cells != without_can.cells) | (with_can.heights != without_can.heights))
        assert len(changed) > 0
        centres = (changed[:, ::-1] + 0.5) * with_can.resolution + np.array([with_can.origin_x, with_can.origin_y])
        base = np.array(world.robot.base_pose()[:2])
        assert np.linalg.norm(centres - hand, axis=1).max() < 0.1 and np.linalg.norm(centres - base, axis=1).max() < 1.0
    finally:
        bridge.close()


def test_occupancy_output_carries_heights_on_the_wire() -> None:
    bridge = Bridge(BridgeConfig(width=32, height=18, occupancy=True))
    try:
        msgs = {name: body for name, _, body in bridge.handle(wire.encode_json(
            {"type": "reset", "request_id": 1, "task": "open_cabinet", "trial": 2}))}
        assert json.loads(msgs["outcome"])["ok"]
        grid = wire.decode_grid(msgs["occupancy"])
        assert grid.heights is not None and grid.heights.max() == pytest.approx(1.0, abs=1e-4)  # the walls
    finally:
        bridge.close()
