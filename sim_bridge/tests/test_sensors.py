from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from sim_bridge import occupancy, sensors, wire
from sim_bridge.bridge import Bridge
from sim_bridge.scene import load_task


def test_intrinsics_match_the_projection_matrix() -> None:
    spec = sensors.CameraSpec(1280, 720, 45.0)
    fx, fy, cx, cy = sensors.intrinsics(spec)
    assert (cx, cy) == (640.0, 360.0)
    assert fy == pytest.approx(360.0 / np.tan(np.radians(22.5)), rel=1e-6)
    assert fx == pytest.approx(fy, rel=1e-6)  # square pixels


def test_depth_linearisation() -> None:
    near, far = 0.1, 8.0
    z = np.array([0.1, 1.0, 4.0], np.float64)
    b = (far / (far - near)) * (1 - near / z)  # OpenGL depth of metric z
    out = sensors.linearise_depth(np.append(b, 1.0).astype(np.float32)[None], near, far)[0]
    assert np.allclose(out[:3], z, rtol=1e-3) and np.isnan(out[3])


@pytest.mark.parametrize("task, target", [("open_cabinet", "cabinet"), ("throw_can", "can"), ("move_pot", "pot")])
def test_rgb_depth_segmentation_agree(bridge: Bridge, task: str, target: str) -> None:
    """The target's mask pixels back-project onto the target's own geometry within 1 cm."""
    bridge.reset_scene(load_task(task), 2)
    world = bridge.world
    assert world is not None
    frame = sensors.render(world, sensors.CameraSpec(320, 180))
    mask = frame.ids == frame.table[target]
    assert mask.sum() > 20
    points = sensors.backproject(frame.depth, frame.camera_info, frame.world_from_camera, mask)
    probe_shape = pb.createCollisionShape(pb.GEOM_SPHERE, radius=0.001, physicsClientId=world.client)
    probe = pb.createMultiBody(0, probe_shape, physicsClientId=world.client)
    body = world.bodies[target].body
    try:
        rng = np.random.default_rng(0)
        worst = 0.0
        for p in points[rng.choice(len(points), min(150, len(points)), replace=False)]:
            pb.resetBasePositionAndOrientation(probe, p.tolist(), [0, 0, 0, 1], physicsClientId=world.client)
            close = pb.getClosestPoints(probe, body, distance=0.05, physicsClientId=world.client)
            d = min((c[8] for c in close), default=1.0) + 0.001
            worst = max(worst, abs(d))
        assert worst <= 0.01, f"a {target} mask pixel back-projects {worst:.4f} m from the {target}"
    finally:
        pb.removeBody(probe, physicsClientId=world.client)
    # The camera info pose chain reproduces the camera pose.
    info = frame.camera_info
    def mat(p: dict) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = np.array(pb.getMatrixFromQuaternion(p["rotation_xyzw"])).reshape(3, 3)
        m[:3, 3] = p["translation"]
        return m
    assert np.allclose(mat(info["world_from_base"]) @ mat(info["base_from_camera"]), frame.world_from_camera, atol=1e-6)


def test_occupancy_grid_marks_the_scene(bridge: Bridge) -> None:
    bridge.reset_scene(load_task("open_cabinet"), 0)
    world = bridge.world
    assert world is not None
    grid = occupancy.occupancy_grid(world)
    assert grid.cells.shape == (200, 200) and grid.resolution == 0.05 and grid.origin_x == -5.0
    def cell(x: float, y: float) -> int:
        return int(grid.cells[int((y - grid.origin_y) / grid.resolution), int((x - grid.origin_x) / grid.resolution)])
    cab = world.object_pose("cabinet")
    assert cell(cab[0, 3], cab[1, 3]) == 100
    x, y, _ = world.robot.base_pose()
    assert cell(x, y) == 0, "the robot itself is not an obstacle"
    assert cell(0.0, 2.95) == 0 and cell(0.0, 3.05) == 100, "walls at y = 3 m"
    assert np.array_equal(occupancy.occupancy_grid(world, prefilter=False).cells, grid.cells), "the prefilter changes nothing"
    back = wire.decode_grid(wire.encode_grid(grid))
    assert np.array_equal(back.cells, grid.cells)


def test_occupancy_follows_the_opened_door() -> None:
    """The grid is recast after execute: the opened cabinet door occupies new cells."""
    from sim_bridge.bridge import BridgeConfig
    from sim_bridge.demo import run_demo

    b = Bridge(BridgeConfig(width=32, height=18, occupancy=True))
    try:
        run_demo(b, "open_cabinet", 0, steps=0)
        before = wire.decode_grid([m for m in b.handle(wire.encode_json({"type": "observe", "request_id": 1}))
                                   if m[0] == "occupancy"][0][2]).cells
        outcomes = run_demo(b, "open_cabinet", 0)
        assert outcomes[-1]["success"] is True
        after = wire.decode_grid([m for m in b.handle(wire.encode_json({"type": "observe", "request_id": 2}))
                                  if m[0] == "occupancy"][0][2]).cells
        # run_demo resets, so compare against a fresh reset's grid: only the door may differ.
        assert int(((after == 100) & (before == 0)).sum()) >= 3, "the open door blocks cells in front of the cabinet"
    finally:
        b.close()
