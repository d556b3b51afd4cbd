"""The head RGB-D camera (TinyRenderer), ground-truth instance segmentation and camera info.

The camera frame is the URDF's ``xtion_rgb_optical_frame`` (x right, y down, z forward), the
optical frame of ``CameraInfo``. pybullet's OpenGL projection has its principal point at the
image centre, so with pixel centres at +0.5 (``operators/api`` convention) ``cx = width / 2``,
``cy = height / 2``, and ``fx = P[0][0] * width / 2``, ``fy = P[1][1] * height / 2``.
Depth: the z-buffer value b in [0, 1] is linearised to metric z,
``z = far * near / (far - (far - near) * b)``; pixels at the far plane (nothing hit) are NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pybullet as pb

from .robot import quat_of
from .world import World
from . import wire


@dataclass(frozen=True)
class CameraSpec:
    width: int = 1280
    height: int = 720
    fov_y_deg: float = 45.0
    near: float = 0.1
    far: float = 8.0


@dataclass
class Frame:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, NaN = no return
    ids: np.ndarray  # (H, W) uint32 instance ids, 0 = background
    table: dict[str, int]
    camera_info: dict[str, Any]
    world_from_camera: np.ndarray


def projection(spec: CameraSpec) -> list[float]:
    return pb.computeProjectionMatrixFOV(spec.fov_y_deg, spec.width / spec.height, spec.near, spec.far)


def intrinsics(spec: CameraSpec) -> tuple[float, float, float, float]:
    p = np.array(projection(spec)).reshape(4, 4).T  # pybullet returns column-major
    return p[0, 0] * spec.width / 2, p[1, 1] * spec.height / 2, spec.width / 2, spec.height / 2


def linearise_depth(zbuffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """OpenGL z-buffer in [0, 1] -> metric z along the optical axis; far plane -> NaN."""
    b = zbuffer.astype(np.float64)
    z = far * near / (far - (far - near) * b)
    z[b >= 1.0 - 1e-7] = np.nan
    return z.astype(np.float32)


def render(world: World, spec: CameraSpec) -> Frame:
    robot = world.robot
    world_from_camera = robot.link_pose(robot.camera_link)
    eye = world_from_camera[:3, 3]
    forward, down = world_from_camera[:3, 2], world_from_camera[:3, 1]
    view = pb.computeViewMatrix(eye.tolist(), (eye + forward).tolist(), (-down).tolist())
    _, _, rgba, zbuf, seg = pb.getCameraImage(
        spec.width, spec.height, view, projection(spec), renderer=pb.ER_TINY_RENDERER,
        physicsClientId=world.client)
    rgb = np.asarray(rgba, np.uint8).reshape(spec.height, spec.width, 4)[:, :, :3].copy()
    depth = linearise_depth(np.asarray(zbuf, np.float32).reshape(spec.height, spec.width), spec.near, spec.far)
    seg = np.asarray(seg, np.int64).reshape(spec.height, spec.width)
    table = world.segmentation_table()
    lut = {sb.body: sb.instance_id for sb in world.bodies.values()}
    lut[robot.body] = table["robot"]
    ids = np.zeros(seg.shape, np.uint32)
    body_of_pixel = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
    for body, iid in lut.items():
        ids[body_of_pixel == body] = iid
    return Frame(rgb, depth, ids, table, camera_info(world, spec, world_from_camera), world_from_camera)


def camera_info(world: World, spec: CameraSpec, world_from_camera: np.ndarray) -> dict[str, Any]:
    fx, fy, cx, cy = intrinsics(spec)
    x, y, yaw = world.robot.base_pose()
    world_from_base = np.array([[math.cos(yaw), -math.sin(yaw), 0, x], [math.sin(yaw), math.cos(yaw), 0, y],
                                [0, 0, 1, 0], [0, 0, 0, 1]])
    base_from_camera = np.linalg.inv(world_from_base) @ world_from_camera
    return {
        "width": spec.width, "height": spec.height, "fx": fx, "fy": fy, "cx": cx, "cy": cy,
        "depth_min": spec.near, "depth_max": spec.far,
        "base_from_camera": wire.pose3(base_from_camera[:3, 3], quat_of(base_from_camera)),
        "world_from_base": wire.pose3(world_from_base[:3, 3], quat_of(world_from_base)),
    }


def backproject(depth: np.ndarray, info: dict[str, Any], world_from_camera: np.ndarray,
                mask: np.ndarray) -> np.ndarray:
    """World points of the masked pixels with valid depth (pixel centres at +0.5)."""
    v, u = np.nonzero(mask & np.isfinite(depth) & (depth > 0))
    d = depth[v, u].astype(np.float64)
    pts = np.stack([(u + 0.5 - info["cx"]) * d / info["fx"], (v + 0.5 - info["cy"]) * d / info["fy"], d, np.ones_like(d)])
    return (world_from_camera @ pts)[:3].T


def render_observer(world: World, spec: CameraSpec, distance: float = 2.2, height: float = 1.8) -> np.ndarray:
    """RGB from an observer camera beside (arm side) and above the robot, looking at the first step's
    object (for example images only; not a robot sensor)."""
    x, y, yaw = world.robot.base_pose()
    target = world.object_pose(world.trial.scene.steps[0].object)[:3, 3] + np.array([0, 0, 0.5])
    back, left = -0.6, distance  # beside the robot, on its arm's side
    eye = np.array([x + back * math.cos(yaw) - left * math.sin(yaw), y + back * math.sin(yaw) + left * math.cos(yaw), height])
    view = pb.computeViewMatrix(eye.tolist(), target.tolist(), [0, 0, 1])
    _, _, rgba, _, _ = pb.getCameraImage(spec.width, spec.height, view, projection(spec), renderer=pb.ER_TINY_RENDERER,
                                         flags=pb.ER_NO_SEGMENTATION_MASK, physicsClientId=world.client)
    return np.asarray(rgba, np.uint8).reshape(spec.height, spec.width, 4)[:, :, :3].copy()
