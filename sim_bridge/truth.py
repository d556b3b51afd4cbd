"""Ground truth of a trial (known only to the simulator): G_t grasp poses in the world, the
affordance point, the approach yaw and the primitive's end-effector motion, per step.
Grasp frames follow ``operators/api`` StepTruth: z = approach axis (from the hand into the part),
x = ``up`` (the held bar's axis)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .robot import quat_of
from .scene import GraspSpec, StepSpec
from .world import World
from . import wire


def grasp_matrix(g: GraspSpec) -> np.ndarray:
    """owner_from_grasp for a scene grasp (owner = object or link frame)."""
    z = np.array(g.approach, float)
    z /= np.linalg.norm(z)
    x = np.array(g.up, float)
    x = x - z * (x @ z)
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    m[:3, 3] = g.position
    return m


def world_grasps(world: World, step: StepSpec) -> list[np.ndarray]:
    return [world.world_from_link(step.object, g.link) @ grasp_matrix(g) for g in step.grasps]


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * k @ k


def hinge(world: World, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(point on the hinge axis, unit axis), world frame."""
    sb = world.bodies[name]
    assert sb.placed is not None and sb.placed.spec.articulation is not None
    link = world.world_from_link(name, sb.placed.spec.articulation.name)
    axis = np.array(sb.placed.spec.articulation.axis, float)
    return link[:3, 3], link[:3, :3] @ (axis / np.linalg.norm(axis))


def place_pose(world: World, step: StepSpec, object_from_grasp: np.ndarray) -> np.ndarray:
    """world_from_grasp that puts the held object's frame at the step's place point, turned so
    the hand reaches in along the target's -front direction."""
    motion = step.motion
    target = world.object_pose(step.object)
    if motion.get("frame") == "support":
        # Offset in the frame of what the target stands on (e.g. towards the table's front).
        support_name = world.bodies[step.object].placed.spec.on  # type: ignore[union-attr]
        support = world.object_pose(support_name)
        point = np.append(target[:3, 3] + support[:3, :3] @ np.array(motion["point"]), 1.0)
        front = support[:3, 0]
    else:
        point = target @ np.array([*motion["point"], 1.0])
        front = target[:3, 0]
    approach = object_from_grasp[:3, 2]
    ref = approach if math.hypot(approach[0], approach[1]) > 0.5 else object_from_grasp[:3, 0]
    theta = math.atan2(-front[1], -front[0]) - math.atan2(ref[1], ref[0])
    world_from_object = np.eye(4)
    world_from_object[:3, :3] = rotation_about(np.array([0, 0, 1.0]), theta)
    world_from_object[:3, 3] = point[:3]
    return world_from_object @ object_from_grasp


def step_motion(world: World, step: StepSpec, first_grasp: np.ndarray, object_from_grasp: np.ndarray | None) -> list[np.ndarray]:
    motion = step.motion
    kind = motion.get("type")
    if kind == "lift":
        n = int(motion.get("samples", 3))
        out = []
        for i in range(1, n + 1):
            m = first_grasp.copy()
            m[2, 3] += motion["height_m"] * i / n
            out.append(m)
        return out
    if kind == "articulate":
        c, a = hinge(world, step.object)
        n = int(motion.get("samples", 6))
        out = []
        for i in range(1, n + 1):
            r = np.eye(4)
            r[:3, :3] = rotation_about(a, motion["angle"] * i / n)
            r[:3, 3] = c - r[:3, :3] @ c
            out.append(r @ first_grasp)
        return out
    if kind == "place":
        if object_from_grasp is None:
            return []
        at = place_pose(world, step, object_from_grasp)
        above = at.copy()
        above[2, 3] += 0.06
        return [above, at]
    raise ValueError(f"unknown motion type {kind!r}")


def pose3_of(m: np.ndarray) -> dict[str, list[float]]:
    return wire.pose3(m[:3, 3], quat_of(m))


def ground_truth(world: World) -> dict[str, Any]:
    scene = world.trial.scene
    steps = []
    held_from_grasp: dict[str, np.ndarray] = {}
    for step in scene.steps:
        grasps = world_grasps(world, step)
        obj = world.object_pose(step.object)
        if grasps:
            affordance = grasps[0][:3, 3]
            held_from_grasp[step.object] = np.linalg.inv(obj) @ grasps[0]
            motion = step_motion(world, step, grasps[0], None)
        else:
            held = step.motion.get("held")
            ofg = held_from_grasp.get(held) if held else None
            motion = step_motion(world, step, np.eye(4), ofg)
            affordance = (obj @ np.array([*step.motion.get("point", [0, 0, 0]), 1.0]))[:3]
        front = obj
        if step.motion.get("frame") == "support":
            # "near the red mug": approached from the front of what the target stands on.
            front = world.object_pose(world.bodies[step.object].placed.spec.on)  # type: ignore[union-attr,arg-type]
        steps.append({
            "object": step.object, "part": step.part, "primitive": step.primitive,
            "approach_yaw": math.atan2(front[1, 0], front[0, 0]),
            "affordance_point": [float(v) for v in affordance],
            "grasps": [pose3_of(g) for g in grasps],
            "motion": [pose3_of(m) for m in motion],
            "free_axis_rotation": step.free_axis_rotation,
        })
    return {"task": scene.task, "trial": world.trial.index, "steps": steps}


def task_message(world: World) -> dict[str, Any]:
    scene = world.trial.scene
    return {
        "task": scene.task, "trial": world.trial.index, "seed": world.trial.seed, "instruction": scene.instruction,
        "steps": [{"object": s.object, "sub_instruction": s.sub_instruction,
                   "position": [float(v) for v in world.object_pose(s.object)[:2, 3]]} for s in scene.steps],
    }
