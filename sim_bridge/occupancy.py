"""The global occupancy grid (appendix A: 200 x 200 cells of 0.05 m, world-aligned) from the
scene geometry itself: a cell is occupied when a vertical ray through any of its 2 x 2 sample
points hits a scene body between ``BLOCK_Z_MIN`` and ``BLOCK_Z_MAX``, the heights at which a
body blocks the robot's base and torso. The robot is moved out of the way while casting."""

from __future__ import annotations

import numpy as np
import pybullet as pb

from .wire import Grid
from .world import World

SIZE = 200
RESOLUTION = 0.05
BLOCK_Z_MIN = 0.02  # above the floor (the floor itself never blocks)
BLOCK_Z_MAX = 1.6   # the robot's height with the torso down
RAY_BATCH = 8000    # below pybullet's MAX_RAY_INTERSECTION_BATCH_SIZE


def occupancy_grid(world: World, size: int = SIZE, resolution: float = RESOLUTION,
                   origin: tuple[float, float] | None = None, prefilter: bool = True) -> Grid:
    """``prefilter`` casts only the rays inside some body's xy bounding box (same result, faster)."""
    if origin is None:
        origin = (-size * resolution / 2, -size * resolution / 2)
    offsets = (np.array([0.25, 0.75]) * resolution)
    cols = origin[0] + np.arange(size) * resolution
    rows = origin[1] + np.arange(size) * resolution
    xs = (cols[:, None] + offsets[None, :]).reshape(-1)  # 2 samples per column
    ys = (rows[:, None] + offsets[None, :]).reshape(-1)
    gx, gy = np.meshgrid(xs, ys)  # (2*size rows (y), 2*size cols (x))
    starts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, BLOCK_Z_MAX)], 1)
    ends = starts.copy()
    ends[:, 2] = BLOCK_Z_MIN
    robot = world.robot
    saved = pb.getBasePositionAndOrientation(robot.body, physicsClientId=world.client)
    pb.resetBasePositionAndOrientation(robot.body, [0, 0, -50.0], [0, 0, 0, 1], physicsClientId=world.client)
    floor = world.bodies["floor"].body
    # Only rays inside some body's bounding box (xy) can hit it: cast those alone.
    candidate = np.full(len(starts), not prefilter)
    for sb in (world.bodies.values() if prefilter else ()):
        if sb.body == floor:
            continue
        for link in range(-1, pb.getNumJoints(sb.body, physicsClientId=world.client)):
            lo, hi = pb.getAABB(sb.body, link, physicsClientId=world.client)
            if hi[2] < BLOCK_Z_MIN or lo[2] > BLOCK_Z_MAX:
                continue
            candidate |= ((starts[:, 0] >= lo[0]) & (starts[:, 0] <= hi[0]) & (starts[:, 1] >= lo[1]) & (starts[:, 1] <= hi[1]))
    idx = np.nonzero(candidate)[0]
    hit = np.zeros(len(starts), bool)
    try:
        for i in range(0, len(idx), RAY_BATCH):
            batch = idx[i:i + RAY_BATCH]
            res = pb.rayTestBatch(starts[batch].tolist(), ends[batch].tolist(), physicsClientId=world.client)
            hit[batch] = [r[0] >= 0 and r[0] != floor for r in res]
    finally:
        pb.resetBasePositionAndOrientation(robot.body, saved[0], saved[1], physicsClientId=world.client)
    sub = hit.reshape(2 * size, 2 * size)
    cells = sub.reshape(size, 2, size, 2).any(axis=(1, 3))
    return Grid(np.where(cells, 100, 0).astype(np.uint8), resolution, origin[0], origin[1])
