"""Scripted reference (test-only): drive the base to a hand-picked pose relative to the step's
affordance point and execute the primitive with pybullet's own IK, through the same commands
the graph sends. Proves every task is solvable; bad poses show the judge's failure reasons.

Reference base pose: facing the object's front (yaw = approach_yaw + pi) with the affordance
point at ``(reach_m, lateral_m)`` in the base frame (``reference_base`` of the scene step;
positive lateral = to the robot's left, the arm's side).
"""

from __future__ import annotations

import json
import math
from typing import Any, Callable

import numpy as np
import pybullet as pb

from . import truth, wire
from .bridge import Bridge
from .robot import ARM_JOINTS, HAND_FROM_GRASP_ROT, TOOL_OFFSET, matrix, quat_of
from .world import World

IK_POS_TOL_M = 0.01
IK_RESTARTS = 8
GRASP_CANDIDATES = 3
# Worst waypoint score (m + deg/100) that accepts a grasp candidate: about IK_POS_TOL_M and
# 2 deg. (It was 0.1, which accepted a plan 6 cm off a grasp once the can's free-yaw grasps
# put three near-equal candidates first.)
PLAN_ACCEPT = IK_POS_TOL_M + 0.02


DEFAULT_REFERENCE_BASE = {"reach_m": 0.62, "lateral_m": 0.22}  # a step whose scene file gives none


def base_for(world: World, step_index: int, kind: str = "good",
             ground_truth: dict[str, Any] | None = None) -> tuple[float, float, float]:
    """The base pose of ``kind`` for a step, from the ground truth sent at reset
    (``ground_truth``; computed from the world as it is now if not given): "good" = the step's
    ``reference_base`` (as the ground truth publishes it), "too_far" = the same line of sight
    at 1.6 m, "beside_hinge" = beside a door on its hinge side, facing the hinge."""
    step = world.trial.scene.steps[step_index]
    gt = (ground_truth or truth.ground_truth(world))["steps"][step_index]
    if kind == "beside_hinge":
        # On the hinge side of the door, level with its front, facing the hinge.
        obj = world.object_pose(step.object)
        art = world.bodies[step.object].placed.spec.articulation  # type: ignore[union-attr]
        side = 1.0 if art.origin[1] >= 0 else -1.0
        spot = obj @ np.array([art.origin[0] + 0.25, art.origin[1] + side * 0.55, 0, 1.0])
        hinge_pt = obj @ np.array([*art.origin, 1.0])
        return float(spot[0]), float(spot[1]), math.atan2(hinge_pt[1] - spot[1], hinge_pt[0] - spot[0])
    reference = step.reference_base or DEFAULT_REFERENCE_BASE
    reach = 1.6 if kind == "too_far" else reference["reach_m"]
    return truth.reference_base_pose(np.array(gt["affordance_point"]), gt["approach_yaw"], reach, reference["lateral_m"])


def hand_target(world_from_grasp: np.ndarray) -> np.ndarray:
    """world_from_hand_grasping_frame for a message-convention grasp frame."""
    local = np.eye(4)
    local[:3, :3] = HAND_FROM_GRASP_ROT
    local[:3, 3] = TOOL_OFFSET
    return world_from_grasp @ np.linalg.inv(local)


def solve_ik(world: World, world_from_grasp: np.ndarray, rng: np.random.Generator,
             collides: Callable[[], bool] | None = None) -> tuple[np.ndarray, float]:
    """Torso + left arm joints reaching the grasp pose (best of a few restarts) and its score
    (position error in m + angle error in deg / 100, + 1 if ``collides()`` at the solution)."""
    robot = world.robot
    target = hand_target(world_from_grasp)
    pos, orn = target[:3, 3].tolist(), list(quat_of(target))
    movable = [n for n in robot.lower]
    lo = [robot.lower[n] for n in movable]
    hi = [robot.upper[n] for n in movable]
    seed = robot.joints()
    best = (math.inf, seed)
    for attempt in range(IK_RESTARTS):
        # Restarts stay near the seed first (short, smooth paths), then anywhere in the limits.
        lo_arm = np.array([robot.lower[n] for n in ARM_JOINTS])
        hi_arm = np.array([robot.upper[n] for n in ARM_JOINTS])
        if attempt == 0:
            start = seed
        elif attempt < IK_RESTARTS - 2:
            start = np.clip(seed + rng.normal(0.0, 0.25 * attempt, len(ARM_JOINTS)), lo_arm, hi_arm)
        else:
            start = rng.uniform(lo_arm, hi_arm)
        robot.set_joints(ARM_JOINTS, start)
        for _ in range(8):
            sol = pb.calculateInverseKinematics(robot.body, robot.grasp_link, pos, orn, lowerLimits=lo, upperLimits=hi,
                                                jointRanges=[h - l for l, h in zip(lo, hi)],
                                                restPoses=[float(v) for v in robot.joints(tuple(movable))],
                                                maxNumIterations=200, residualThreshold=1e-5,
                                                physicsClientId=world.client)
            q = np.array([sol[movable.index(n)] for n in ARM_JOINTS])
            q = np.clip(q, [robot.lower[n] for n in ARM_JOINTS], [robot.upper[n] for n in ARM_JOINTS])
            robot.set_joints(ARM_JOINTS, q)
            now = robot.world_from_grasp()
            err = float(np.linalg.norm(now[:3, 3] - world_from_grasp[:3, 3]))
            ang = math.degrees(math.acos(np.clip(now[:3, 2] @ world_from_grasp[:3, 2], -1, 1)))
            score = err + ang / 100.0
            if err < 0.005 and ang < 3:
                if collides is not None and collides():
                    score += 1.0
                if score < best[0]:
                    best = (score, q.copy())
                break
            if score < best[0]:
                best = (score + (1.0 if collides is not None and collides() else 0.0), q.copy())
        if best[0] < 0.02 or (attempt == 0 and best[0] > 0.5):
            break  # solved, or so far out of reach that restarts cannot help
    robot.set_joints(ARM_JOINTS, seed)
    return best[1], best[0]


def _command(bridge: Bridge, value: dict[str, Any]) -> dict[str, Any]:
    out = bridge.handle(wire.encode_json(value))
    return json.loads(out[-1][2])


def _shift(m: np.ndarray, along: np.ndarray) -> np.ndarray:
    out = m.copy()
    out[:3, 3] += along
    return out


FREE_YAW_STEP_DEG = 15.0  # a free-yaw grasp is tried turned about the vertical in these steps


def _targets_for_grasp(world: World, step: Any, g: np.ndarray) -> list[tuple[np.ndarray, dict[str, Any]]]:
    pre = _shift(g, -0.12 * g[:3, 2])
    targets = [(_shift(pre, np.array([0, 0, 0.15])), {}), (pre, {}), (g, {"gripper": "close", "attach": step.object})]
    return targets + [(m, {}) for m in truth.step_motion(world, step, g)]


def _grasp_candidates(world: World, step: Any) -> list[np.ndarray]:
    """G_t in the world; a free-yaw step's grasps also turned about the vertical through the
    object's origin in ``FREE_YAW_STEP_DEG`` steps (as the IK validator turns them)."""
    grasps = truth.world_grasps(world, step)
    if not step.free_yaw:
        return grasps
    origin = world.object_pose(step.object)[:3, 3]
    turns = [truth.about_vertical(origin, math.radians(a)) for a in np.arange(0.0, 360.0, FREE_YAW_STEP_DEG)]
    return [t @ g for g in grasps for t in turns]


def _release_grasps(step_truth: dict[str, Any], object_from_grasp: np.ndarray) -> list[np.ndarray]:
    """world_from_grasp at the step's release poses (above, at) for the hand holding the object
    by ``object_from_grasp``. A free-yaw release is turned about the vertical through the
    release point so that the hand reaches in along the target's -front (approach_yaw + pi),
    as it does for grasp 0 at the nominal yaw."""
    release = [matrix(p["translation"], p["rotation_xyzw"]) for p in step_truth["release"]]
    hands = [r @ object_from_grasp for r in release]
    if not step_truth["free_yaw"]:
        return hands
    approach = hands[1][:3, 2]
    ref = approach if math.hypot(approach[0], approach[1]) > 0.5 else hands[1][:3, 0]
    turn = truth.about_vertical(release[1][:3, 3], step_truth["approach_yaw"] + math.pi - math.atan2(ref[1], ref[0]))
    return [turn @ h for h in hands]


def plan_step(bridge: Bridge, step_index: int, rng: np.random.Generator, request_id: int) -> dict[str, Any]:
    """The execute command for a step from the current base pose (IK on a scratch copy of the
    arm state). For a grasp step, up to ``GRASP_CANDIDATES`` grasps of G_t are tried, best
    aligned with the heading first, until every waypoint has an accurate collision-free solution
    (else the best plan found)."""
    world = bridge.world
    assert world is not None and bridge.actuator is not None
    step = world.trial.scene.steps[step_index]
    x, y, yaw = world.robot.base_pose()
    forward = np.array([math.cos(yaw), math.sin(yaw), 0.0])
    plans: list[list[tuple[np.ndarray, dict[str, Any]]]] = []
    if step.grasps:
        grasps = _grasp_candidates(world, step)
        # Approach (or, for top grasps, up axis) along the heading first.
        grasps.sort(key=lambda m: -((m[:3, 2] @ forward) if abs(m[2, 2]) < 0.7 else (m[:3, 0] @ forward)))
        plans = [_targets_for_grasp(world, step, g) for g in grasps[:GRASP_CANDIDATES]]
    else:
        held = bridge.actuator.held
        if held is None or held.hand_from_object is None:
            raise ValueError(f"step {step_index} places an object but the hand holds nothing")
        assert bridge.truth is not None
        motion = _release_grasps(bridge.truth["steps"][step_index], np.linalg.inv(held.hand_from_object))
        plans = [[(_shift(motion[1], np.array([0, 0, 0.2])), {}), (motion[0], {}),
                  (motion[1], {"gripper": "open", "detach": True}),
                  (_shift(motion[1], -0.12 * motion[1][:3, 2] + np.array([0, 0, 0.05])), {})]]
    start = world.robot.joints()
    actuator = bridge.actuator

    def collides() -> bool:
        actuator._carry()  # the held object follows the scratch arm state
        return actuator._contacts(step.object) is not None

    best: tuple[float, list[dict[str, Any]]] = (math.inf, [])
    for targets in plans:
        waypoints, worst = [], 0.0
        world.robot.set_joints(ARM_JOINTS, start)
        for k, (pose, extra) in enumerate(targets):
            q, score = solve_ik(world, pose, rng, collides)
            if k > 0 or score >= 1.0:  # the first target is a via point: only its collisions count
                worst = max(worst, score)
            world.robot.set_joints(ARM_JOINTS, q)  # seed the next solve from this one
            waypoints.append({"positions": [float(v) for v in q], **extra})
        if worst < best[0]:
            best = (worst, waypoints)
        if worst < PLAN_ACCEPT:
            break  # accurate and collision-free at every waypoint: the best-aligned grasp that works
    world.robot.set_joints(ARM_JOINTS, start)  # the bridge executes from its own state
    actuator._carry()
    return {"type": "execute", "request_id": request_id, "step": step_index,
            "trajectory": {"joint_names": list(ARM_JOINTS), "waypoints": best[1]}}


def run_step(bridge: Bridge, step_index: int, kind: str, rng: np.random.Generator, request_id: int) -> list[dict[str, Any]]:
    """move_base to the reference pose of ``kind``, then execute the planned primitive."""
    assert bridge.world is not None
    x, y, yaw = base_for(bridge.world, step_index, kind, bridge.truth)
    outcomes = [_command(bridge, {"type": "move_base", "request_id": request_id, "pose": wire.pose2(x, y, yaw)})]
    if not outcomes[-1]["ok"]:
        return outcomes
    outcomes.append(_command(bridge, plan_step(bridge, step_index, rng, request_id + 1)))
    return outcomes


def run_demo(bridge: Bridge, task: str, trial: int, kind: str = "good", steps: int | None = None) -> list[dict[str, Any]]:
    """Resets to (task, trial) and runs each step from a reference base pose of ``kind``
    ("good", "too_far", "beside_hinge"). Stops at the first failed step."""
    outcomes = [_command(bridge, {"type": "reset", "request_id": 1, "task": task, "trial": trial})]
    if not outcomes[-1]["ok"]:
        return outcomes
    assert bridge.world is not None
    rng = np.random.default_rng(trial)
    n = len(bridge.world.trial.scene.steps) if steps is None else steps
    for i in range(n):
        result = run_step(bridge, i, kind, rng, 10 * (i + 1))
        outcomes += result
        if not result[-1].get("ok") or result[-1].get("success") is False:
            break
    return outcomes
