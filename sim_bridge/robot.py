"""TIAGo++ from example-robot-data, prepared for pybullet.

Trap (DESIGN.md section 6): the URDF as shipped has 129 links and pybullet's ``getLinkState``
fails on it; ``URDF_MERGE_FIXED_LINKS`` would merge the grasp frames into ``arm_left_7_link``.
We instead strip the Hey5 finger links and joints (passive/mimic joints we do not simulate:
grasping is an attachment, see :mod:`sim_bridge.actuation`) and fix the wheels, casters and
suspension and drop the collision box of the virtual ``*_safety_box`` links, which leaves 57 joints with every frame (``hand_left_grasping_frame``, the
``xtion`` optical frames) available. ``package://`` mesh paths are resolved to absolute paths.
"""

from __future__ import annotations

import hashlib
import math
import re
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as pb


ARM_JOINTS: tuple[str, ...] = ("torso_lift_joint",) + tuple(f"arm_left_{i}_joint" for i in range(1, 8))
# A tucked pose for both arms (TIAGo's "home"), torso half up, head tilted down at the workspace.
HOME_ARM = (0.2, -1.17, -0.2, 1.94, -1.57, 1.37, 0.0)  # TIAGo home, arm_2 clipped to its limit
HOME_TORSO = 0.15
HEAD_TILT = -0.6
GRASP_LINK = "hand_left_grasping_frame"
CAMERA_LINK = "xtion_rgb_optical_frame"
# Hand links: the only links allowed to touch the part they grasp.
HAND_LINK_PATTERN = re.compile(r"^(arm_left_7_link|arm_left_tool_link|wrist_left_.*|hand_left_.*)$")
# Grasp frame of the messages (z = approach, x = "up" along the held bar) in the hand's
# grasping frame: approach = palm normal (+y of the palm), the fingers close around an axis
# along the palm's z; the held bar's axis sits TOOL_OFFSET in front of the palm.
HAND_FROM_GRASP_ROT = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
TOOL_OFFSET = np.array([0.0, 0.035, 0.0])
_FINGER = re.compile(r"hand_(left|right)_(thumb|index|mrl|middle|ring|little)")


def tiago_urdf_source() -> Path:
    import site
    candidates = []
    for sp in site.getsitepackages():
        candidates.append(Path(sp) / "cmeel.prefix/share/example-robot-data/robots/tiago_description/robots/tiago_dual.urdf")
    for c in candidates:
        if c.is_file():
            return c
    raise FileNotFoundError(f"tiago_dual.urdf not found (example-robot-data 6.0.0); looked in {candidates}")


def prepare_urdf() -> Path:
    """Writes (once, content-addressed) the prepared URDF and returns its path."""
    src = tiago_urdf_source()
    share = src.parents[4]
    root = ET.parse(src).getroot()
    for tag in ("joint", "link"):
        for el in list(root.findall(tag)):
            if _FINGER.match(el.get("name", "")):
                root.remove(el)
    for link in root.findall("link"):
        if link.get("name", "").endswith("_safety_box"):
            # A virtual planning volume around the (unsimulated) fingers, not a physical body.
            for col in link.findall("collision"):
                link.remove(col)
    for j in root.findall("joint"):
        name = j.get("name", "")
        if j.get("type") in ("continuous", "prismatic", "revolute") and not name.startswith(("arm_", "torso_lift", "head_")):
            j.set("type", "fixed")
    for m in root.iter("mesh"):
        m.set("filename", m.get("filename", "").replace("package://", str(share) + "/"))
    text = ET.tostring(root, encoding="unicode")
    out = Path(tempfile.gettempdir()) / f"sim_bridge_tiago_{hashlib.sha256(text.encode()).hexdigest()[:16]}.urdf"
    if not out.is_file():
        tmp = out.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.replace(out)
    return out


@dataclass
class Robot:
    client: int
    body: int
    joint_index: dict[str, int]  # joint name -> index (= child link index)
    link_index: dict[str, int]  # link name -> index
    lower: dict[str, float]
    upper: dict[str, float]
    hand_links: frozenset[int]

    @property
    def grasp_link(self) -> int:
        return self.link_index[GRASP_LINK]

    @property
    def camera_link(self) -> int:
        return self.link_index[CAMERA_LINK]

    def set_base(self, x: float, y: float, yaw: float) -> None:
        pb.resetBasePositionAndOrientation(self.body, [x, y, 0.0], pb.getQuaternionFromEuler([0, 0, yaw]),
                                           physicsClientId=self.client)

    def base_pose(self) -> tuple[float, float, float]:
        pos, quat = pb.getBasePositionAndOrientation(self.body, physicsClientId=self.client)
        return pos[0], pos[1], pb.getEulerFromQuaternion(quat)[2]

    def set_joints(self, names: tuple[str, ...], values: tuple[float, ...] | np.ndarray) -> None:
        for n, v in zip(names, values):
            pb.resetJointState(self.body, self.joint_index[n], float(v), physicsClientId=self.client)

    def joints(self, names: tuple[str, ...] = ARM_JOINTS) -> np.ndarray:
        return np.array([pb.getJointState(self.body, self.joint_index[n], physicsClientId=self.client)[0] for n in names])

    def home(self) -> None:
        for side in ("left", "right"):
            self.set_joints(tuple(f"arm_{side}_{i}_joint" for i in range(1, 8)), HOME_ARM)
        self.set_joints(("torso_lift_joint", "head_1_joint", "head_2_joint"), (HOME_TORSO, 0.0, HEAD_TILT))

    def link_pose(self, link: int) -> np.ndarray:
        """world_from_link as a 4x4 matrix (link frame, not the inertial frame)."""
        state = pb.getLinkState(self.body, link, computeForwardKinematics=True, physicsClientId=self.client)
        return matrix(state[4], state[5])

    def world_from_grasp(self) -> np.ndarray:
        """The hand's grasp frame in the message convention (z = approach)."""
        hand = self.link_pose(self.grasp_link)
        local = np.eye(4)
        local[:3, :3] = HAND_FROM_GRASP_ROT
        local[:3, 3] = TOOL_OFFSET
        return hand @ local


def matrix(position: tuple[float, ...] | np.ndarray, quat_xyzw: tuple[float, ...] | np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = np.array(pb.getMatrixFromQuaternion(list(quat_xyzw))).reshape(3, 3)
    m[:3, 3] = position
    return m


def quat_of(m: np.ndarray) -> tuple[float, float, float, float]:
    """Rotation matrix -> quaternion xyzw (Shepperd's method, w >= 0)."""
    r = m[:3, :3]
    t = np.trace(r)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = ((r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, 0.25 * s)
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2]) * 2
        q = (0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s)
    elif r[1, 1] > r[2, 2]:
        s = math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2]) * 2
        q = ((r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s)
    else:
        s = math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1]) * 2
        q = ((r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s, (r[1, 0] - r[0, 1]) / s)
    n = math.sqrt(sum(c * c for c in q))
    q = tuple(c / n for c in q)
    return q if q[3] >= 0 else tuple(-c for c in q)  # type: ignore[return-value]


def load_robot(client: int) -> Robot:
    body = pb.loadURDF(str(prepare_urdf()), useFixedBase=True, physicsClientId=client)
    joint_index: dict[str, int] = {}
    link_index: dict[str, int] = {}
    lower: dict[str, float] = {}
    upper: dict[str, float] = {}
    for i in range(pb.getNumJoints(body, physicsClientId=client)):
        info = pb.getJointInfo(body, i, physicsClientId=client)
        name, link = info[1].decode(), info[12].decode()
        joint_index[name] = i
        link_index[link] = i
        if info[2] in (pb.JOINT_REVOLUTE, pb.JOINT_PRISMATIC):
            lower[name], upper[name] = info[8], info[9]
    hand = frozenset(i for n, i in link_index.items() if HAND_LINK_PATTERN.match(n))
    robot = Robot(client, body, joint_index, link_index, lower, upper, hand)
    robot.home()
    return robot
