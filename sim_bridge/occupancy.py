"""The global occupancy grid (appendix A: 200 x 200 cells of 0.05 m, world-aligned) with the
height of what stands in each cell (a 2.5-D obstacle map), from the scene geometry itself.

Vertical rays are cast down from ``RAY_TOP_Z`` to ``RAY_BOTTOM_Z`` through 2 x 2 sample points
per cell. A cell is occupied when any of its rays hits a scene body in that span; its height is
the highest hit z of its rays (a ray's first hit from above is the top of what it crosses);
free cells have height 0. The span reaches above anything in our rooms (walls 1 m, shelves
below 1.6 m), so the heights are the true tops and the occupancy is the one of the old 1.6 m
rule (``test_occupancy.py`` checks it on trial 0 of every task).

The robot and the free object in its hand are moved out of the way while casting: the grid is
the world the robot moves in, not the robot itself (a held can would otherwise show up as an
obstacle wherever the hand is, right next to the robot).
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np
import pybullet as pb

from .wire import Grid
from .world import World

SIZE = 200
RESOLUTION = 0.05
RAY_BOTTOM_Z = 0.02  # above the floor (the floor itself never blocks)
RAY_TOP_Z = 2.5      # above every scene body, so the first hit is the top of the column
RAY_BATCH = 8000     # below pybullet's MAX_RAY_INTERSECTION_BATCH_SIZE
OUT_OF_THE_WAY_Z = -50.0  # where the robot and the held object wait while the rays are cast


def occupancy_grid(world: World, size: int = SIZE, resolution: float = RESOLUTION,
                   origin: tuple[float, float] | None = None, prefilter: bool = True,
                   hidden: Iterable[str] = (), top_z: float = RAY_TOP_Z) -> Grid:
    """The grid with its heights layer. ``hidden``: scene objects left out (the free object in
    the robot's hand). ``prefilter`` casts only the rays inside some body's xy bounding box
    (same result, faster). ``top_z`` is the start of the rays (a parameter for the test that
    compares with the old 1.6 m rule)."""
    if origin is None:
        origin = (-size * resolution / 2, -size * resolution / 2)
    offsets = (np.array([0.25, 0.75]) * resolution)
    cols = origin[0] + np.arange(size) * resolution
    rows = origin[1] + np.arange(size) * resolution
    xs = (cols[:, None] + offsets[None, :]).reshape(-1)  # 2 samples per column
    ys = (rows[:, None] + offsets[None, :]).reshape(-1)
    gx, gy = np.meshgrid(xs, ys)  # (2*size rows (y), 2*size cols (x))
    starts = np.stack([gx.ravel(), gy.ravel(), np.full(gx.size, top_z)], 1)
    ends = starts.copy()
    ends[:, 2] = RAY_BOTTOM_Z
    client = world.client
    moved = [world.robot.body] + [world.bodies[name].body for name in hidden]
    saved = [pb.getBasePositionAndOrientation(b, physicsClientId=client) for b in moved]
    saved_velocity = [pb.getBaseVelocity(b, physicsClientId=client) for b in moved]
    hit_z = np.full(len(starts), -np.inf)
    try:
        for k, b in enumerate(moved):
            # Apart from each other, so nothing moved aside can touch anything else.
            pb.resetBasePositionAndOrientation(b, [10.0 * k, 0, OUT_OF_THE_WAY_Z], [0, 0, 0, 1], physicsClientId=client)
        floor = world.bodies["floor"].body
        # Only rays inside some body's bounding box (xy) can hit it: cast those alone.
        candidate = np.full(len(starts), not prefilter)
        for sb in (world.bodies.values() if prefilter else ()):
            if sb.body == floor or sb.body in moved:
                continue
            for link in range(-1, pb.getNumJoints(sb.body, physicsClientId=client)):
                lo, hi = pb.getAABB(sb.body, link, physicsClientId=client)
                if hi[2] < RAY_BOTTOM_Z or lo[2] > top_z:
                    continue
                candidate |= ((starts[:, 0] >= lo[0]) & (starts[:, 0] <= hi[0]) & (starts[:, 1] >= lo[1]) & (starts[:, 1] <= hi[1]))
        idx = np.nonzero(candidate)[0]
        for i in range(0, len(idx), RAY_BATCH):
            batch = idx[i:i + RAY_BATCH]
            res = pb.rayTestBatch(starts[batch].tolist(), ends[batch].tolist(), physicsClientId=client)
            hit_z[batch] = [r[3][2] if r[0] >= 0 and r[0] != floor else -np.inf for r in res]
    finally:
        for b, (pos, orn), (lin, ang) in zip(moved, saved, saved_velocity):
            pb.resetBasePositionAndOrientation(b, pos, orn, physicsClientId=client)
            pb.resetBaseVelocity(b, lin, ang, physicsClientId=client)
    top = hit_z.reshape(size, 2, size, 2).max(axis=(1, 3))  # per cell, over its 2 x 2 rays
    occupied = np.isfinite(top)
    cells = np.where(occupied, 100, 0).astype(np.uint8)
    heights = np.where(occupied, top, 0.0).astype(np.float32)
    return Grid(cells, resolution, origin[0], origin[1], heights)
