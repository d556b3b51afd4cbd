"""Ground truth of a trial (known only to the simulator), the GroundTruth message of
``operators/api/src/messages/sim.rs``: per step the approach yaw, the affordance point, the step
object's pose, G_t grasp poses in the world and the primitive's end-effector motion (grasp
steps) or the held object and its release poses (place / throw steps), and whether the step may
turn about the vertical; the exact geometry of every object a step acts on or holds (as
pybullet builds it); and the judge's settings. Grasp frames follow StepTruth: z = approach axis
(from the hand into the part), x = ``up`` (the held bar's axis)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pybullet as pb

from .robot import matrix, quat_of
from .scene import GraspSpec, Part, StepSpec
from .world import PENETRATION_TOL_M, World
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


def about_vertical(point: np.ndarray, angle: float) -> np.ndarray:
    """The rigid turn by ``angle`` about the world vertical through ``point`` (4x4)."""
    m = np.eye(4)
    m[:3, :3] = rotation_about(np.array([0, 0, 1.0]), angle)
    m[:3, 3] = np.asarray(point, float)[:3] - m[:3, :3] @ np.asarray(point, float)[:3]
    return m


RELEASE_ABOVE_M = 0.06  # the "above" release pose: this much over the release point


def _release_point_and_front(world: World, step: StepSpec) -> tuple[np.ndarray, np.ndarray]:
    """The release point of a place / throw step (world frame) and the front it is reached
    from: ``motion.point`` in the target's frame, or (``frame: support``) an offset from the
    target's origin in the frame of what the target stands on (e.g. towards the table's front)."""
    motion = step.motion
    target = world.object_pose(step.object)
    if motion.get("frame") == "support":
        support_name = world.bodies[step.object].placed.spec.on  # type: ignore[union-attr]
        support = world.object_pose(support_name)  # type: ignore[arg-type]
        return target[:3, 3] + support[:3, :3] @ np.array(motion["point"], float), support[:3, 0]
    return (target @ np.array([*motion["point"], 1.0]))[:3], target[:3, 0]


def release_poses(world: World, step: StepSpec, object_from_grasp: np.ndarray) -> list[np.ndarray]:
    """world_from_object of the held object above the release point (+``RELEASE_ABOVE_M``) and
    at it. Nominal yaw: the object turned so that the hand, holding it by ``object_from_grasp``
    (grasp 0 of its pick), reaches in along the target's -front."""
    point, front = _release_point_and_front(world, step)
    approach = object_from_grasp[:3, 2]
    ref = approach if math.hypot(approach[0], approach[1]) > 0.5 else object_from_grasp[:3, 0]
    theta = math.atan2(-front[1], -front[0]) - math.atan2(ref[1], ref[0])
    at = np.eye(4)
    at[:3, :3] = rotation_about(np.array([0, 0, 1.0]), theta)
    at[:3, 3] = point
    above = at.copy()
    above[2, 3] += RELEASE_ABOVE_M
    return [above, at]


def step_motion(world: World, step: StepSpec, first_grasp: np.ndarray) -> list[np.ndarray]:
    """Tool poses of a grasp step's motion after ``first_grasp`` (lift, door arc), world frame."""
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
        return []  # the release poses are world_from_object, see release_poses
    raise ValueError(f"unknown motion type {kind!r}")


def pose3_of(m: np.ndarray) -> dict[str, list[float]]:
    return wire.pose3(m[:3, 3], quat_of(m))


def part_matrix(part: Part) -> np.ndarray:
    """owner_from_part, as pybullet builds it (collision frame position + quaternion of the rpy)."""
    return matrix(part.position, pb.getQuaternionFromEuler(part.rpy))


def part_geometry(part: Part, world_from_owner: np.ndarray) -> dict[str, Any]:
    """A PartGeometry: box full sides, cylinder [2r, 2r, length] along its z; world_from_part."""
    size = list(part.size) if part.shape == "box" else [2 * part.size[0], 2 * part.size[0], part.size[2]]
    return {"name": part.name, "shape": part.shape, "size": [float(v) for v in size],
            "pose": pose3_of(world_from_owner @ part_matrix(part))}


def object_geometry(world: World, name: str) -> dict[str, Any]:
    """The ObjectGeometry of a scene object now: its body's parts and its door, world frame."""
    spec = world.bodies[name].placed.spec  # type: ignore[union-attr]
    pose = world.object_pose(name)
    value: dict[str, Any] = {"name": name, "pose": pose3_of(pose), "movable": spec.mass > 0,
                             "parts": [part_geometry(p, pose) for p in spec.parts]}
    art = spec.articulation
    if art is not None:
        link = world.world_from_link(name, art.name)
        point, axis = hinge(world, name)
        value["articulation"] = {
            "link": art.name, "hinge_point": [float(v) for v in point], "hinge_axis": [float(v) for v in axis],
            "limits": [float(v) for v in art.limits], "angle": float(world.door_angle(name)),
            "parts": [part_geometry(p, link) for p in art.parts]}
    return value


def judge_settings() -> dict[str, float]:
    """The constants the judge uses (one place: world.PENETRATION_TOL_M, actuation.MAX_STEP_RAD)."""
    from .actuation import MAX_STEP_RAD  # actuation imports this module
    return {"contact_tolerance_m": PENETRATION_TOL_M, "joint_step": MAX_STEP_RAD}


def reference_base_pose(affordance_point: np.ndarray, approach_yaw: float, reach_m: float,
                        lateral_m: float) -> tuple[float, float, float]:
    """World (x, y, yaw) of a base facing the object's front (yaw = approach_yaw + pi) with the
    affordance point at (reach_m, lateral_m) in the base frame (+lateral = the robot's left,
    the arm's side)."""
    yaw = approach_yaw + math.pi
    c, s = math.cos(yaw), math.sin(yaw)
    return (float(affordance_point[0] - c * reach_m + s * lateral_m), float(affordance_point[1] - s * reach_m - c * lateral_m),
            math.atan2(math.sin(yaw), math.cos(yaw)))


def ground_truth(world: World) -> dict[str, Any]:
    """The GroundTruth message of the world as it is now (the bridge sends it at reset)."""
    scene = world.trial.scene
    steps = []
    object_from_grasp0: dict[str, np.ndarray] = {}  # grasp 0 of each picked object, object frame
    for step in scene.steps:
        grasps = world_grasps(world, step)
        obj = world.object_pose(step.object)
        value: dict[str, Any] = {"object": step.object, "part": step.part, "primitive": step.primitive}
        if grasps:
            object_from_grasp0[step.object] = np.linalg.inv(obj) @ grasps[0]
            affordance = grasps[0][:3, 3]
            motion = step_motion(world, step, grasps[0])
            release: list[np.ndarray] = []
            held = None
        else:
            held = step.motion["held"]  # an earlier step picks it up (parse_scene checks)
            release = release_poses(world, step, object_from_grasp0[held])
            affordance = release[1][:3, 3]
            motion = []
        front = obj
        if step.motion.get("frame") == "support":
            # "near the red mug": approached from the front of what the target stands on.
            front = world.object_pose(world.bodies[step.object].placed.spec.on)  # type: ignore[union-attr,arg-type]
        value.update({
            "approach_yaw": math.atan2(front[1, 0], front[0, 0]),
            "affordance_point": [float(v) for v in affordance],
            "object_pose": pose3_of(obj),
            "grasps": [pose3_of(g) for g in grasps],
            "motion": [pose3_of(m) for m in motion],
            "free_axis_rotation": step.free_axis_rotation,
            "free_yaw": step.free_yaw,
        })
        if held is not None:
            value["held"] = held
            value["release"] = [pose3_of(m) for m in release]
        if step.reference_base is not None:
            value["reference_base"] = wire.pose2(*reference_base_pose(
                affordance, value["approach_yaw"], step.reference_base["reach_m"], step.reference_base["lateral_m"]))
        steps.append(value)
    acted_on = {s.object for s in scene.steps} | {s.motion["held"] for s in scene.steps if "held" in s.motion}
    objects = [object_geometry(world, o.name) for o in scene.objects if o.name in acted_on]
    return {"task": scene.task, "trial": world.trial.index, "steps": steps, "objects": objects,
            "judge": judge_settings()}


def task_message(world: World) -> dict[str, Any]:
    scene = world.trial.scene
    return {
        "task": scene.task, "trial": world.trial.index, "seed": world.trial.seed, "instruction": scene.instruction,
        "steps": [{"object": s.object, "sub_instruction": s.sub_instruction,
                   "position": [float(v) for v in world.object_pose(s.object)[:2, 3]]} for s in scene.steps],
    }
