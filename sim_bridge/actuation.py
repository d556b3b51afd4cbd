"""Commands that change the world and the judge of each step.

* ``move_base``: teleports the base; refused (state restored) when any robot link, or the
  object in the hand, would penetrate a scene body.
* ``execute``: joint waypoints for torso + left arm, interpolated in steps of at most
  ``MAX_STEP_RAD``; at every interpolated step every robot link is checked against every scene
  body (the hand may touch only the part it holds or is about to grasp), the held object moves
  with the hand and a grasped articulated part follows the hand about its hinge.
* Grasping is an attachment, as the Hey5 fingers are not simulated: ``attach`` succeeds only if
  the hand's grasp frame is within ``GRASP_POS_TOL_M`` / ``GRASP_ANGLE_TOL_DEG`` of a pose of
  G_t (for a ``free_yaw`` step: of a G_t pose turned about the vertical through the object's
  origin by the best yaw), else the step fails as ``unreachable``.
* After the trajectory the step's success test (scene file) runs: ``lifted`` (lift height),
  ``opened`` (handle displacement), ``placed`` (after release, physics settles for
  ``SETTLE_S`` and the object's rest pose is measured against the target).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
import numpy as np
import pybullet as pb

from . import truth
from .robot import ARM_JOINTS
from .scene import StepSpec
from .wire import Trajectory
from .world import World, link_name, penetrations, robot_contacts

MAX_STEP_RAD = 0.03
GRASP_POS_TOL_M = 0.04
GRASP_ANGLE_TOL_DEG = 30.0
FREE_YAW_SEARCH_DEG = 1.0  # the yaw search of a free-yaw grasp (its error <= 0.5 deg, << the 30 deg tolerance)
SLIP_TOL_M = 0.08
SETTLE_S = 1.0
TIME_STEP = 1.0 / 240.0


@dataclass
class Result:
    ok: bool
    success: bool | None = None
    failure: tuple[str, str] | None = None
    measured: dict[str, float] = field(default_factory=dict)


class CommandError(ValueError):
    """A command that is well-formed JSON but cannot be carried out as asked (bad_command)."""


@dataclass
class Held:
    name: str
    link: str | None  # articulated link name, None for a free object
    hand_from_object: np.ndarray | None = None  # free objects
    grasp_in_link: np.ndarray | None = None  # articulated: grasped point in the link frame


def _grasp_error(hand: np.ndarray, grasp: np.ndarray, free_axis_rotation: bool) -> tuple[float, float]:
    """(distance m, angle deg) of the hand's grasp frame from a grasp pose: the approach axes'
    angle and, unless the rotation about the approach is free, the up axes' too (the larger)."""
    d = float(np.linalg.norm(hand[:3, 3] - grasp[:3, 3]))
    ang = math.degrees(math.acos(np.clip(hand[:3, 2] @ grasp[:3, 2], -1, 1)))
    if not free_axis_rotation:
        ang = max(ang, math.degrees(math.acos(np.clip(hand[:3, 0] @ grasp[:3, 0], -1, 1))))
    return d, ang


class Actuator:
    """Carries out the commands that change the world (move_base, execute) and judges them."""

    def __init__(self, world: World) -> None:
        self.world = world
        self.held: Held | None = None
        self.released: set[str] = set()  # let go of during this trajectory: the hand may back out of it
        self.initial_pose = {n: world.object_pose(n) for n, sb in world.bodies.items() if sb.placed is not None}
        self.initial_handle: dict[str, np.ndarray] = {}
        for step in world.trial.scene.steps:
            if step.grasps and step.grasps[0].link is not None:
                self.initial_handle[step.object] = truth.world_grasps(world, step)[0][:3, 3]

    # ---------------------------------------------------------------- base

    def move_base(self, x: float, y: float, yaw: float) -> Result:
        robot = self.world.robot
        old = robot.base_pose()
        robot.set_base(x, y, yaw)
        self._carry()
        bad = self._contacts(allow=None)
        if bad:
            robot.set_base(*old)
            self._carry()
            return Result(False, failure=("base_collision", f"base at ({x:.3f}, {y:.3f}, {yaw:.3f}) would collide: {bad}"))
        return Result(True, measured={"base_x": x, "base_y": y, "base_yaw": yaw})

    # ---------------------------------------------------------------- arm

    def validate(self, step: int, traj: Trajectory) -> np.ndarray:
        """Reorders the waypoints into ARM_JOINTS order; raises CommandError naming the problem."""
        steps = self.world.trial.scene.steps
        if step >= len(steps):
            raise CommandError(f"step {step} out of range: task {self.world.trial.scene.task} has {len(steps)} steps")
        names = traj.joint_names
        if len(names) != len(ARM_JOINTS) or set(names) != set(ARM_JOINTS):
            raise CommandError(f"trajectory has {len(names)} joints {list(names)}, expected the {len(ARM_JOINTS)} "
                               f"joints of torso + left arm {list(ARM_JOINTS)}")
        if not traj.waypoints:
            raise CommandError("trajectory has no waypoints")
        order = [names.index(n) for n in ARM_JOINTS]
        robot = self.world.robot
        rows = []
        for k, wp in enumerate(traj.waypoints):
            if len(wp.positions) != len(names):
                raise CommandError(f"waypoint {k} has {len(wp.positions)} positions, expected {len(names)}")
            q = np.array([wp.positions[i] for i in order])
            for n, v in zip(ARM_JOINTS, q):
                lo, hi = robot.lower[n], robot.upper[n]
                if not lo - 1e-6 <= v <= hi + 1e-6:
                    raise CommandError(f"waypoint {k}: {n} = {v:.4f} beyond its limits [{lo:.4f}, {hi:.4f}]")
            if wp.attach is not None and wp.attach not in self.world.bodies:
                raise CommandError(f"waypoint {k}: attach names unknown object {wp.attach!r}")
            rows.append(q)
        return np.array(rows)

    def execute(self, step_index: int, traj: Trajectory) -> Result:
        qs = self.validate(step_index, traj)
        step = self.world.trial.scene.steps[step_index]
        robot = self.world.robot
        q = robot.joints()
        self.released = set()
        for k, (target, wp) in enumerate(zip(qs, traj.waypoints)):
            n = max(1, int(math.ceil(np.abs(target - q).max() / MAX_STEP_RAD)))
            allow = wp.attach  # the hand may touch what it is about to grasp on this segment
            for i in range(1, n + 1):
                robot.set_joints(ARM_JOINTS, q + (target - q) * i / n)
                last_free = q + (target - q) * (i - 1) / n
                slip = self._carry()
                if slip is not None:
                    return Result(True, success=False, failure=("grasp_slipped", f"at waypoint {k} (step {i}/{n}): {slip}"),
                                  measured=self.measure(step))
                bad = self._contacts(allow)
                if bad:
                    # The arm stops at the last collision-free step, so the next command starts clear.
                    robot.set_joints(ARM_JOINTS, last_free)
                    self._carry()
                    return Result(True, success=False, failure=("arm_collision", f"at waypoint {k} (step {i}/{n}): {bad}"),
                                  measured=self.measure(step))
            q = target
            if (wp.detach or wp.gripper == "open") and self.held is not None:
                self.released.add(self.held.name)
                self.held = None
            if wp.attach is not None:
                miss = self._attach(wp.attach)
                if miss is not None:
                    return Result(True, success=False, failure=("unreachable", f"at waypoint {k}: {miss}"),
                                  measured=self.measure(step))
        return self.judge(step)

    def _attach(self, name: str) -> str | None:
        """Attaches ``name`` if the hand is at one of its grasp poses; else says how far it is.
        A free-yaw step (a round object) compares the hand with each G_t pose turned about the
        world vertical through the object's frame origin by the best yaw (searched in
        ``FREE_YAW_SEARCH_DEG`` steps); the tolerances are the same."""
        steps = [s for s in self.world.trial.scene.steps if s.object == name and s.grasps]
        if not steps:
            return f"{name} has no grasp region in this task"
        step = steps[0]
        hand = self.world.robot.world_from_grasp()
        origin = self.world.object_pose(name)[:3, 3]
        yaws = np.arange(0.0, 360.0, FREE_YAW_SEARCH_DEG) if step.free_yaw else np.zeros(1)
        turns = [truth.about_vertical(origin, math.radians(y)) for y in yaws]
        best: tuple[float, float] = (math.inf, math.inf)
        for g, spec in zip(truth.world_grasps(self.world, step), step.grasps):
            # This grasp's candidate: itself, or (free yaw) its turn nearest to the hand in the
            # larger of the two errors relative to its tolerance, so that it fits if any turn fits.
            candidates = [turn @ g for turn in turns]
            errors = [_grasp_error(hand, c, step.free_axis_rotation) for c in candidates]
            k = min(range(len(candidates)), key=lambda i: max(errors[i][0] / GRASP_POS_TOL_M, errors[i][1] / GRASP_ANGLE_TOL_DEG))
            g, (d, ang) = candidates[k], errors[k]
            best = min(best, (d, ang))
            if d <= GRASP_POS_TOL_M and ang <= GRASP_ANGLE_TOL_DEG:
                if spec.link is None:
                    self.held = Held(name, None, hand_from_object=np.linalg.inv(hand) @ self.world.object_pose(name))
                else:
                    link = self.world.world_from_link(name, spec.link)
                    self.held = Held(name, spec.link, grasp_in_link=np.linalg.inv(link) @ np.append(g[:3, 3], 1.0))
                return None
        turned = " turned about the vertical by its best yaw" if step.free_yaw else ""
        return (f"the hand is {best[0]:.3f} m and {best[1]:.1f} deg from the nearest grasp pose of the "
                f"{name} {step.part}{turned} (tolerance {GRASP_POS_TOL_M} m, {GRASP_ANGLE_TOL_DEG} deg)")

    def _carry(self) -> str | None:
        """Moves the held object with the hand; a held door follows the hand about its hinge.
        Returns a slip description if the hand left the handle."""
        held = self.held
        if held is None:
            return None
        hand = self.world.robot.world_from_grasp()
        if held.link is None:
            assert held.hand_from_object is not None
            self.world.set_object_pose(held.name, hand @ held.hand_from_object)
            return None
        assert held.grasp_in_link is not None
        c, a = truth.hinge(self.world, held.name)
        link = self.world.world_from_link(held.name, held.link)
        g = (link @ held.grasp_in_link)[:3]
        u, v = g - c, hand[:3, 3] - c
        u, v = u - a * (a @ u), v - a * (a @ v)
        delta = math.atan2(a @ np.cross(u, v), u @ v)
        lo, hi = self.world.bodies[held.name].placed.spec.articulation.limits  # type: ignore[union-attr]
        self.world.set_door_angle(held.name, float(np.clip(self.world.door_angle(held.name) + delta, lo, hi)))
        link = self.world.world_from_link(held.name, held.link)
        slip = float(np.linalg.norm((link @ held.grasp_in_link)[:3] - hand[:3, 3]))
        if slip > SLIP_TOL_M:
            self.held = None
            return f"the hand left the {held.name} handle by {slip:.3f} m (tolerance {SLIP_TOL_M} m)"
        return None

    def _contacts(self, allow: str | None) -> str | None:
        """Describes the deepest penetration of the robot (or held object) into a scene body."""
        world = self.world
        hand_ok = {n for n in (allow, self.held.name if self.held else None) if n} | self.released
        skip = {(n, link) for n in hand_ok for link in world.robot.hand_links}
        if self.held is not None and self.held.link is None:
            skip.add((self.held.name, None))  # the free object in the hand touches the hand by design
        contacts = robot_contacts(world, skip)
        found = [(c.depth, f"robot link {link_name(world, 'robot', c.link_a)} penetrates {c.body_b} "
                           f"({link_name(world, c.body_b, c.link_b)}) by {c.depth:.3f} m") for c in contacts]
        if self.held is not None and self.held.link is None:
            hb = world.bodies[self.held.name].body
            for name, sb in world.bodies.items():
                if name in (self.held.name, "floor"):
                    continue
                for _, lb, d in penetrations(world.client, hb, sb.body):
                    found.append((d, f"held {self.held.name} penetrates {name} ({link_name(world, name, lb)}) by {d:.3f} m"))
        if not found:
            return None
        return max(found)[1]

    # ---------------------------------------------------------------- judge

    def measure(self, step: StepSpec) -> dict[str, float]:
        spec = step.success
        obj = spec.get("object", step.object)
        m: dict[str, float] = {}
        pose = self.world.object_pose(obj)
        m["object_final_x"], m["object_final_y"], m["object_final_z"] = (float(v) for v in pose[:3, 3])
        m["lift_height_m"] = float(pose[2, 3] - self.initial_pose[obj][2, 3])
        if obj in self.initial_handle:
            now = truth.world_grasps(self.world, [s for s in self.world.trial.scene.steps if s.object == obj][0])[0][:3, 3]
            m["opening_m"] = float(np.linalg.norm(now - self.initial_handle[obj]))
            m["opening_rad"] = float(self.world.door_angle(obj))
        if "target" in spec:
            target = self.world.object_pose(spec["target"])
            m["distance_to_target_m"] = float(math.hypot(*(pose[:2, 3] - target[:2, 3])))
        m["holding"] = 1.0 if self.held is not None else 0.0
        return m

    def judge(self, step: StepSpec) -> Result:
        spec = step.success
        th = self.world.trial.scene.thresholds
        kind = spec["type"]
        obj = spec.get("object", step.object)
        if kind == "lifted":
            m = self.measure(step)
            if self.held is None or self.held.name != obj:
                return Result(True, False, ("not_lifted", f"the {obj} is not in the hand"), m)
            if m["lift_height_m"] < th["lifted_m"]:
                return Result(True, False, ("not_lifted", f"{obj} lifted {m['lift_height_m']:.3f} m < {th['lifted_m']} m"), m)
            return Result(True, True, None, m)
        if kind == "opened":
            self.held = None  # the primitive ends by letting go of the handle
            m = self.measure(step)
            if m["opening_m"] < th["opened_m"]:
                return Result(True, False, ("not_opened", f"{obj} handle moved {m['opening_m']:.3f} m < {th['opened_m']} m"), m)
            return Result(True, True, None, m)
        if kind == "placed":
            if self.held is not None and self.held.name == obj:
                return Result(True, False, ("not_placed", f"the {obj} is still in the hand"), self.measure(step))
            self.settle()
            m = self.measure(step)
            reason = self._placement_failure(step, m)
            if reason:
                return Result(True, False, ("not_placed", reason), m)
            return Result(True, True, None, m)
        raise CommandError(f"unknown success test {kind!r}")

    def _placement_failure(self, step: StepSpec, m: dict[str, float]) -> str | None:
        spec = step.success
        obj, target = spec.get("object", step.object), spec["target"]
        within = self.world.trial.scene.thresholds["placed_within_m"]
        if m["distance_to_target_m"] > within:
            return f"{obj} rests {m['distance_to_target_m']:.3f} m from the {target} (> {within} m)"
        t = self.world.object_pose(target)
        local = np.linalg.inv(t) @ np.array([m["object_final_x"], m["object_final_y"], m["object_final_z"], 1.0])
        region = spec.get("region", "near")
        tspec = self.world.bodies[target].placed.spec  # type: ignore[union-attr]
        if region == "inside":
            from .scene import footprint_corners, point_in_polygon, object_height
            inside = point_in_polygon(np.array([m["object_final_x"], m["object_final_y"]]),
                                      footprint_corners(self.world.bodies[target].placed, -0.01))  # type: ignore[arg-type]
            if not inside or local[2] > object_height(tspec):
                return f"{obj} is not inside the {target} (rests at {local[:3].round(3).tolist()} in its frame)"
        elif region == "on":
            if local[2] < float(spec.get("support_z", 0.0)) - 0.02:
                return f"{obj} rests at height {local[2]:.3f} m in the {target}, below its support at {spec.get('support_z')} m"
        else:  # near: on the same support as the target, not on the floor
            if m["object_final_z"] < t[2, 3] - 0.03:
                return f"{obj} fell to z = {m['object_final_z']:.3f} m, below the {target}'s support"
        return None

    def settle(self) -> None:
        """Lets released objects come to rest under gravity; robot and doors are held still."""
        world = self.world
        client = world.client
        robot = world.robot
        pb.setGravity(0, 0, -9.81, physicsClientId=client)
        pb.setTimeStep(TIME_STEP, physicsClientId=client)
        idx = list(robot.lower)
        joints = [robot.joint_index[n] for n in idx]
        pos = [pb.getJointState(robot.body, j, physicsClientId=client)[0] for j in joints]
        pb.setJointMotorControlArray(robot.body, joints, pb.POSITION_CONTROL, targetPositions=pos,
                                     forces=[1e4] * len(joints), physicsClientId=client)
        for _ in range(int(SETTLE_S / TIME_STEP)):
            pb.stepSimulation(physicsClientId=client)
        robot.set_joints(tuple(idx), pos)
