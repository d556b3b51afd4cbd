"""A trial built in pybullet: one multibody per scene object (compound boxes/cylinders, at most
one revolute link), walls, floor, the robot; plus the collision queries the judge uses."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from .robot import Robot, matrix, quat_of
from .scene import Part, PlacedObject, Trial

# Penetration deeper than this counts as a collision (resting contact is ~0).
PENETRATION_TOL_M = 0.005


@dataclass
class SceneBody:
    name: str
    body: int
    placed: PlacedObject | None
    instance_id: int
    door_joint: int | None = None  # joint index of the articulated link, if any


@dataclass
class World:
    client: int
    robot: Robot
    trial: Trial
    bodies: dict[str, SceneBody]
    names_by_body: dict[int, str] = field(default_factory=dict)

    def segmentation_table(self) -> dict[str, int]:
        table = {name: sb.instance_id for name, sb in self.bodies.items()}
        table["robot"] = len(table) + 1
        return table

    def door_angle(self, name: str) -> float:
        sb = self.bodies[name]
        assert sb.door_joint is not None
        return pb.getJointState(sb.body, sb.door_joint, physicsClientId=self.client)[0]

    def set_door_angle(self, name: str, angle: float) -> None:
        sb = self.bodies[name]
        assert sb.door_joint is not None
        pb.resetJointState(sb.body, sb.door_joint, angle, physicsClientId=self.client)

    def world_from_link(self, name: str, link: str | None) -> np.ndarray:
        """world_from_object (link None) or world_from_<articulated link>."""
        sb = self.bodies[name]
        if link is None:
            pos, quat = pb.getBasePositionAndOrientation(sb.body, physicsClientId=self.client)
            return matrix(pos, quat)
        assert sb.door_joint is not None and sb.placed is not None and sb.placed.spec.articulation is not None
        if link != sb.placed.spec.articulation.name:
            raise KeyError(f"{name} has no link {link!r}")
        st = pb.getLinkState(sb.body, sb.door_joint, computeForwardKinematics=True, physicsClientId=self.client)
        return matrix(st[4], st[5])

    def object_pose(self, name: str) -> np.ndarray:
        return self.world_from_link(name, None)

    def set_object_pose(self, name: str, world_from_object: np.ndarray) -> None:
        pb.resetBasePositionAndOrientation(self.bodies[name].body, world_from_object[:3, 3].tolist(),
                                           quat_of(world_from_object), physicsClientId=self.client)

    def remove(self) -> None:
        for sb in self.bodies.values():
            pb.removeBody(sb.body, physicsClientId=self.client)
        self.bodies.clear()


def _shape_arrays(client: int, parts: tuple[Part, ...], visual: bool) -> int:
    kw: dict = dict(
        shapeTypes=[pb.GEOM_BOX if p.shape == "box" else pb.GEOM_CYLINDER for p in parts],
        halfExtents=[[s / 2 for s in p.size] if p.shape == "box" else [0, 0, 0] for p in parts],
        radii=[p.size[0] if p.shape == "cylinder" else 0.0 for p in parts],
        lengths=[p.size[2] if p.shape == "cylinder" else 0.0 for p in parts],
        physicsClientId=client,
    )
    if visual:
        return pb.createVisualShapeArray(visualFramePositions=[list(p.position) for p in parts],
                                         visualFrameOrientations=[pb.getQuaternionFromEuler(p.rpy) for p in parts], **kw)
    return pb.createCollisionShapeArray(collisionFramePositions=[list(p.position) for p in parts],
                                        collisionFrameOrientations=[pb.getQuaternionFromEuler(p.rpy) for p in parts], **kw)


def _color(client: int, body: int, link: int, parts: tuple[Part, ...]) -> None:
    for i, p in enumerate(parts):
        pb.changeVisualShape(body, link, shapeIndex=i, rgbaColor=list(p.color), physicsClientId=client)


def _build_object(client: int, placed: PlacedObject) -> tuple[int, int | None]:
    spec = placed.spec
    pos = [placed.x, placed.y, placed.z]
    orn = pb.getQuaternionFromEuler([0, 0, placed.yaw])
    col = _shape_arrays(client, spec.parts, visual=False)
    vis = _shape_arrays(client, spec.parts, visual=True)
    art = spec.articulation
    if art is None:
        body = pb.createMultiBody(spec.mass, col, vis, pos, orn, physicsClientId=client)
        _color(client, body, -1, spec.parts)
        return body, None
    lcol = _shape_arrays(client, art.parts, visual=False)
    lvis = _shape_arrays(client, art.parts, visual=True)
    axis = np.array(art.axis) / np.linalg.norm(art.axis)
    body = pb.createMultiBody(
        0.0, col, vis, pos, orn,
        linkMasses=[1.0], linkCollisionShapeIndices=[lcol], linkVisualShapeIndices=[lvis],
        linkPositions=[list(art.origin)], linkOrientations=[[0, 0, 0, 1]],
        linkInertialFramePositions=[[0, 0, 0]], linkInertialFrameOrientations=[[0, 0, 0, 1]],
        linkParentIndices=[0], linkJointTypes=[pb.JOINT_REVOLUTE], linkJointAxis=[axis.tolist()],
        physicsClientId=client)
    _color(client, body, -1, spec.parts)
    _color(client, body, 0, art.parts)
    pb.changeDynamics(body, 0, jointLowerLimit=art.limits[0], jointUpperLimit=art.limits[1], physicsClientId=client)
    # Hold the door still unless the hand moves it (no motor fighting resetJointState).
    pb.setJointMotorControl2(body, 0, pb.VELOCITY_CONTROL, targetVelocity=0, force=5.0, physicsClientId=client)
    return body, 0


def _room(client: int, half: tuple[float, float], height: float) -> tuple[int, int]:
    t = 0.1
    walls = (
        Part("north", "box", (2 * half[0] + 2 * t, t, height), (0, half[1] + t / 2, height / 2), (0, 0, 0), (0.9, 0.88, 0.82, 1)),
        Part("south", "box", (2 * half[0] + 2 * t, t, height), (0, -half[1] - t / 2, height / 2), (0, 0, 0), (0.9, 0.88, 0.82, 1)),
        Part("east", "box", (t, 2 * half[1], height), (half[0] + t / 2, 0, height / 2), (0, 0, 0), (0.86, 0.86, 0.8, 1)),
        Part("west", "box", (t, 2 * half[1], height), (-half[0] - t / 2, 0, height / 2), (0, 0, 0), (0.86, 0.86, 0.8, 1)),
    )
    wb = pb.createMultiBody(0, _shape_arrays(client, walls, False), _shape_arrays(client, walls, True), physicsClientId=client)
    _color(client, wb, -1, walls)
    floor = (Part("floor", "box", (2 * half[0] + 0.4, 2 * half[1] + 0.4, 0.02), (0, 0, -0.01), (0, 0, 0), (0.72, 0.7, 0.66, 1)),)
    fb = pb.createMultiBody(0, _shape_arrays(client, floor, False), _shape_arrays(client, floor, True), physicsClientId=client)
    _color(client, fb, -1, floor)
    return wb, fb


def build_world(client: int, robot: Robot, trial: Trial) -> World:
    """Creates the trial's bodies, homes the robot and puts it at the trial's initial base pose."""
    bodies: dict[str, SceneBody] = {}
    for i, placed in enumerate(trial.objects):
        body, door = _build_object(client, placed)
        bodies[placed.spec.name] = SceneBody(placed.spec.name, body, placed, i + 1, door)
    wb, fb = _room(client, trial.scene.room_half_size, trial.scene.wall_height)
    n = len(bodies)
    bodies["walls"] = SceneBody("walls", wb, None, n + 1)
    bodies["floor"] = SceneBody("floor", fb, None, n + 2)
    robot.home()
    robot.set_base(*trial.base)
    world = World(client, robot, trial, bodies)
    world.names_by_body = {sb.body: name for name, sb in bodies.items()}
    return world


@dataclass(frozen=True)
class Contact:
    body_a: str
    link_a: int
    body_b: str
    link_b: int
    depth: float  # penetration depth, metres (> 0)


def penetrations(client: int, body_a: int, body_b: int, tol: float = PENETRATION_TOL_M) -> list[tuple[int, int, float]]:
    """(link_a, link_b, depth) of every pair penetrating deeper than ``tol``."""
    pts = pb.getClosestPoints(body_a, body_b, distance=0.0, physicsClientId=client)
    return [(p[3], p[4], -p[8]) for p in pts if p[8] < -tol]


def robot_contacts(world: World, skip: set[tuple[str, int | None]] | None = None,
                   ignore_bodies: set[str] | None = None, tol: float = PENETRATION_TOL_M) -> list[Contact]:
    """Robot links penetrating scene bodies. ``skip`` holds (body name, robot link or None=all)
    pairs to ignore, e.g. the hand against the part it grasps."""
    skip = skip or set()
    out = []
    for name, sb in world.bodies.items():
        if name == "floor" or (ignore_bodies and name in ignore_bodies):
            continue
        for link_a, link_b, depth in penetrations(world.client, world.robot.body, sb.body, tol):
            if (name, None) in skip or (name, link_a) in skip:
                continue
            out.append(Contact("robot", link_a, name, link_b, depth))
    return out


def link_name(world: World, body_name: str, link: int) -> str:
    if body_name == "robot":
        for n, i in world.robot.link_index.items():
            if i == link:
                return n
        return "base_footprint"
    sb = world.bodies.get(body_name)
    if sb is not None and link == 0 and sb.placed is not None and sb.placed.spec.articulation is not None:
        return sb.placed.spec.articulation.name
    return "body"


def scene_interpenetrations(world: World, tol: float = 0.001) -> list[Contact]:
    """Pairs of scene bodies that interpenetrate deeper than ``tol`` (validation)."""
    names = [n for n in world.bodies if n != "floor"]
    out = []
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            for la, lb, d in penetrations(world.client, world.bodies[a].body, world.bodies[b].body, tol):
                out.append(Contact(a, la, b, lb, d))
    return out


def yaw_of(m: np.ndarray) -> float:
    return math.atan2(m[1, 0], m[0, 0])
