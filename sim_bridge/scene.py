"""Scene files (data, one JSON file per task) and deterministic trial generation.

A scene file describes the room, the objects (boxes and cylinders, optionally one articulated
link per object), the task steps with their grasp regions G_t, motions and success tests, and
the randomisation. :func:`generate_trial` turns ``(seed, scene, trial)`` into concrete poses
with a NumPy generator seeded from ``(seed, crc32(task), trial)``: trial i of a task is the same
scene on every run and every machine. A new task is a new scene file, not new code.

Frames: every object has a frame at the centre of its bottom face, +x = its *front* (the side
a robot should face: the door, the shelf opening, the handle of a pot or mug), z up.
"""

from __future__ import annotations

import json
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

SCENES_DIR = Path(__file__).parent / "scenes"
DEFAULT_SEED = 2026
TRIALS_PER_TASK = 20


class SceneError(ValueError):
    """A scene file that is malformed; the message names the file and the field."""


@dataclass(frozen=True)
class Part:
    """A primitive shape in its owner's frame (object frame, or link frame for articulated links)."""

    name: str
    shape: str  # "box" | "cylinder"
    size: tuple[float, float, float]  # box: full extents; cylinder: (radius, radius, length)
    position: tuple[float, float, float]
    rpy: tuple[float, float, float]
    color: tuple[float, float, float, float]


@dataclass(frozen=True)
class Articulation:
    """One revolute link of an object: hinge at ``origin`` (object frame) about ``axis``."""

    name: str
    origin: tuple[float, float, float]
    axis: tuple[float, float, float]
    limits: tuple[float, float]
    parts: tuple[Part, ...]


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    parts: tuple[Part, ...]
    articulation: Articulation | None
    mass: float  # 0 = static
    pose: dict[str, Any]  # randomisation ranges: x, y, yaw_deg (lists [lo, hi] or numbers)
    on: str | None  # parent object it stands on (pose relative to the parent's top centre)


@dataclass(frozen=True)
class GraspSpec:
    """A grasp pose of G_t in an object/link frame: grasp z = ``approach`` (from hand into the part)."""

    link: str | None
    position: tuple[float, float, float]
    approach: tuple[float, float, float]
    up: tuple[float, float, float]


@dataclass(frozen=True)
class StepSpec:
    object: str
    part: str
    sub_instruction: str
    primitive: str  # pick | place | throw | open_revolute | open_drop_down
    grasps: tuple[GraspSpec, ...]
    free_axis_rotation: bool
    free_yaw: bool  # may turn about the world vertical (a round object's grasp, a release)
    motion: dict[str, Any]
    success: dict[str, Any]
    # Where the scene's author expects the step to be doable: the affordance point at
    # (reach_m, lateral_m) in the base frame, facing the object's front. None if not given.
    reference_base: dict[str, float] | None


@dataclass(frozen=True)
class Scene:
    task: str
    instruction: str
    room_half_size: tuple[float, float]
    wall_height: float
    objects: tuple[ObjectSpec, ...]
    steps: tuple[StepSpec, ...]
    initial_base: dict[str, Any]
    thresholds: dict[str, float]
    source: str

    def object(self, name: str) -> ObjectSpec:
        for o in self.objects:
            if o.name == name:
                return o
        raise SceneError(f"{self.source}: no object named {name!r}")


# ------------------------------------------------------------------ loading

def _vec(value: Any, n: int, where: str) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != n or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value):
        raise SceneError(f"{where}: expected a list of {n} finite numbers, got {value!r}")
    return tuple(float(v) for v in value)


def _keys(obj: Any, required: set[str], optional: set[str], where: str) -> dict[str, Any]:
    if not isinstance(obj, dict):
        raise SceneError(f"{where}: expected an object")
    unknown = set(obj) - required - optional
    if unknown:
        raise SceneError(f"{where}: unknown field(s) {sorted(unknown)}")
    missing = required - set(obj)
    if missing:
        raise SceneError(f"{where}: missing field(s) {sorted(missing)}")
    return obj


def _part(raw: Any, where: str, default_color: tuple[float, ...]) -> Part:
    raw = _keys(raw, {"name", "shape"}, {"size", "radius", "length", "pos", "rpy", "color"}, where)
    if raw["shape"] == "box":
        size = _vec(raw.get("size"), 3, f"{where}.size")
    elif raw["shape"] == "cylinder":
        r = float(raw.get("radius", 0.0))
        size = (r, r, float(raw.get("length", 0.0)))
    else:
        raise SceneError(f"{where}.shape: expected \"box\" or \"cylinder\", got {raw['shape']!r}")
    if min(size) <= 0:
        raise SceneError(f"{where}: sizes must be > 0, got {size}")
    color = _vec(raw["color"], 4, f"{where}.color") if "color" in raw else default_color
    return Part(raw["name"], raw["shape"], size, _vec(raw.get("pos", [0, 0, 0]), 3, f"{where}.pos"),
                _vec(raw.get("rpy", [0, 0, 0]), 3, f"{where}.rpy"), color)  # type: ignore[arg-type]


# The default of a step's ``free_yaw``: a release into a bin, onto a shelf or a counter may turn
# about the vertical; a grasp keeps the scene's yaw unless the scene file says otherwise.
FREE_YAW_DEFAULT = {"pick": False, "place": True, "throw": True, "open_revolute": False, "open_drop_down": False}


def parse_scene(raw: Any, source: str = "<scene>") -> Scene:
    """Validates a scene file's JSON value; errors name ``source`` and the field."""
    raw = _keys(raw, {"task", "instruction", "objects", "steps", "initial_base"},
                {"room", "thresholds", "description"}, source)
    room = _keys(raw.get("room", {}), set(), {"half_size", "wall_height"}, f"{source}: room")
    objects = []
    for i, o in enumerate(raw["objects"]):
        where = f"{source}: objects[{i}]"
        o = _keys(o, {"name", "parts", "pose"}, {"articulation", "mass", "color", "on"}, where)
        color = _vec(o["color"], 4, f"{where}.color") if "color" in o else (0.6, 0.6, 0.6, 1.0)
        parts = tuple(_part(p, f"{where}.parts[{j}]", color) for j, p in enumerate(o["parts"]))
        art = None
        if "articulation" in o:
            a = _keys(o["articulation"], {"name", "origin", "axis", "limits", "parts"}, set(), f"{where}.articulation")
            art = Articulation(a["name"], _vec(a["origin"], 3, f"{where}.articulation.origin"),
                               _vec(a["axis"], 3, f"{where}.articulation.axis"),
                               _vec(a["limits"], 2, f"{where}.articulation.limits"),  # type: ignore[arg-type]
                               tuple(_part(p, f"{where}.articulation.parts[{j}]", color) for j, p in enumerate(a["parts"])))
        _keys(o["pose"], set(), {"x", "y", "yaw_deg"}, f"{where}.pose")
        objects.append(ObjectSpec(o["name"], parts, art, float(o.get("mass", 0.0)), o["pose"], o.get("on")))  # type: ignore[arg-type]
    names = {o.name for o in objects}
    if len(names) != len(objects):
        raise SceneError(f"{source}: object names must be unique")
    for o in objects:
        if o.on is not None and o.on not in names:
            raise SceneError(f"{source}: object {o.name!r} stands on unknown object {o.on!r}")
    steps = []
    for i, s in enumerate(raw["steps"]):
        where = f"{source}: steps[{i}]"
        s = _keys(s, {"object", "part", "sub_instruction", "primitive", "motion", "success"},
                  {"grasps", "free_axis_rotation", "free_yaw", "reference_base"}, where)
        if s["object"] not in names:
            raise SceneError(f"{where}.object: unknown object {s['object']!r}")
        if s["primitive"] not in ("pick", "place", "throw", "open_revolute", "open_drop_down"):
            raise SceneError(f"{where}.primitive: unknown primitive {s['primitive']!r}")
        grasps = []
        for j, g in enumerate(s.get("grasps", [])):
            g = _keys(g, {"position", "approach", "up"}, {"link"}, f"{where}.grasps[{j}]")
            grasps.append(GraspSpec(g.get("link"), _vec(g["position"], 3, f"{where}.grasps[{j}].position"),  # type: ignore[arg-type]
                                    _vec(g["approach"], 3, f"{where}.grasps[{j}].approach"),  # type: ignore[arg-type]
                                    _vec(g["up"], 3, f"{where}.grasps[{j}].up")))  # type: ignore[arg-type]
        if s["primitive"] in ("pick", "open_revolute", "open_drop_down") and not grasps:
            raise SceneError(f"{where}: primitive {s['primitive']} needs grasps")
        if s["primitive"] in ("place", "throw"):
            held = s["motion"].get("held") if isinstance(s["motion"], dict) else None
            picked = {st.object for st in steps if st.primitive == "pick"}
            if held not in picked:
                raise SceneError(f"{where}.motion.held: a {s['primitive']} step releases the object an earlier "
                                 f"pick step holds, one of {sorted(picked)}; got {held!r}")
        reference_base = None
        if "reference_base" in s:
            rb = _keys(s["reference_base"], {"reach_m", "lateral_m"}, set(), f"{where}.reference_base")
            reach, lateral = _vec([rb["reach_m"], rb["lateral_m"]], 2, f"{where}.reference_base")
            reference_base = {"reach_m": reach, "lateral_m": lateral}
        free_yaw = s.get("free_yaw", FREE_YAW_DEFAULT[s["primitive"]])
        if not isinstance(free_yaw, bool):
            raise SceneError(f"{where}.free_yaw: expected true or false, got {free_yaw!r}")
        steps.append(StepSpec(s["object"], s["part"], s["sub_instruction"], s["primitive"], tuple(grasps),
                              bool(s.get("free_axis_rotation", False)), free_yaw, s["motion"], s["success"],
                              reference_base))
    thresholds = {"lifted_m": 0.08, "opened_m": 0.2, "placed_within_m": 0.3}
    thresholds.update({k: float(v) for k, v in raw.get("thresholds", {}).items()})
    half = room.get("half_size", [3.0, 3.0])
    return Scene(raw["task"], raw["instruction"], (float(half[0]), float(half[1])),
                 float(room.get("wall_height", 1.0)), tuple(objects), tuple(steps), raw["initial_base"],
                 thresholds, source)


def load_scene(path: Path) -> Scene:
    try:
        raw = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise SceneError(f"{path}: {e}") from e
    return parse_scene(raw, str(path))


def available_tasks(scenes_dir: Path = SCENES_DIR) -> list[str]:
    return sorted(p.stem for p in scenes_dir.glob("*.json"))


def load_task(task: str, scenes_dir: Path = SCENES_DIR) -> Scene:
    path = scenes_dir / f"{task}.json"
    if not path.is_file():
        raise SceneError(f"unknown task {task!r}; known: {available_tasks(scenes_dir)}")
    return load_scene(path)


# ------------------------------------------------------------------ trials

@dataclass(frozen=True)
class PlacedObject:
    spec: ObjectSpec
    x: float
    y: float
    z: float
    yaw: float

    def world_from_object(self) -> np.ndarray:
        return planar_matrix(self.x, self.y, self.yaw, self.z)


@dataclass(frozen=True)
class Trial:
    scene: Scene
    seed: int
    index: int
    objects: tuple[PlacedObject, ...]
    base: tuple[float, float, float]  # initial (x, y, yaw) after coarse navigation
    attempts: int = 0
    notes: dict[str, Any] = field(default_factory=dict)

    def placed(self, name: str) -> PlacedObject:
        for o in self.objects:
            if o.spec.name == name:
                return o
        raise SceneError(f"trial has no object {name!r}")


def planar_matrix(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, z], [0, 0, 0, 1]], float)


def _sample(rng: np.random.Generator, value: Any, default: float) -> float:
    if value is None:
        return default
    if isinstance(value, list):
        return float(rng.uniform(value[0], value[1]))
    return float(value)


def part_top(parts: tuple[Part, ...]) -> float:
    return max(p.position[2] + (p.size[2] / 2) for p in parts)


def object_height(spec: ObjectSpec) -> float:
    top = part_top(spec.parts)
    if spec.articulation is not None:
        top = max(top, spec.articulation.origin[2] + part_top(spec.articulation.parts))
    return top


def footprint_corners(placed: PlacedObject, margin: float = 0.0) -> np.ndarray:
    """The 4 corners (world xy) of the object's bounding box in its own frame (articulated
    parts at their closed pose), grown by ``margin``."""
    spec = placed.spec
    groups = [(spec.parts, (0.0, 0.0))]
    if spec.articulation is not None:
        groups.append((spec.articulation.parts, spec.articulation.origin[:2]))
    pts = []
    for parts, (ox, oy) in groups:
        for p in parts:
            hx, hy = (p.size[0] / 2, p.size[1] / 2) if p.shape == "box" else (p.size[0], p.size[0])
            if p.shape == "box" and abs(p.rpy[2]) > 1e-9:
                hx = hy = math.hypot(hx, hy)  # a yawed box: its circumscribed square
            cx, cy = p.position[0] + ox, p.position[1] + oy
            pts += [(cx - hx, cy - hy), (cx + hx, cy + hy)]
    a = np.array(pts)
    lo, hi = a.min(0) - margin, a.max(0) + margin
    local = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    c, s = math.cos(placed.yaw), math.sin(placed.yaw)
    return local @ np.array([[c, s], [-s, c]]) + np.array([placed.x, placed.y])


def _convex_overlap(a: np.ndarray, b: np.ndarray) -> bool:
    """Separating-axis test of two convex polygons (counter-clockwise or clockwise corners)."""
    for poly in (a, b):
        for i in range(len(poly)):
            edge = poly[(i + 1) % len(poly)] - poly[i]
            axis = np.array([-edge[1], edge[0]])
            pa, pb = a @ axis, b @ axis
            if pa.max() <= pb.min() or pb.max() <= pa.min():
                return False
    return True


def point_in_polygon(pt: np.ndarray, poly: np.ndarray) -> bool:
    return _convex_overlap(poly, np.array([pt + [-1e-6, -1e-6], pt + [1e-6, -1e-6], pt + [1e-6, 1e-6], pt + [-1e-6, 1e-6]]))


ROBOT_RADIUS_M = 0.36  # base footprint radius incl. the tucked arms, for initial-pose sampling


def _circle_clear(x: float, y: float, radius: float, polys: list[np.ndarray]) -> bool:
    circle = np.array([[x + radius * math.cos(t), y + radius * math.sin(t)] for t in np.linspace(0, 2 * math.pi, 16, endpoint=False)])
    return not any(_convex_overlap(circle, p) for p in polys)


def trial_rng(seed: int, task: str, trial: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), zlib.crc32(task.encode()), int(trial)]))


MAX_ATTEMPTS = 200


def generate_trial(scene: Scene, trial: int, seed: int = DEFAULT_SEED) -> Trial:
    """Samples object poses (rejecting footprint overlaps between floor-standing objects) and the
    initial base pose (clear of every footprint by ``ROBOT_RADIUS_M``, inside the room, facing the
    first step's object with the scene's yaw noise). Deterministic in ``(seed, task, trial)``."""
    rng = trial_rng(seed, scene.task, trial)
    half = scene.room_half_size
    for attempt in range(MAX_ATTEMPTS):
        placed: dict[str, PlacedObject] = {}
        ok = True
        for spec in scene.objects:
            x = _sample(rng, spec.pose.get("x"), 0.0)
            y = _sample(rng, spec.pose.get("y"), 0.0)
            yaw = math.radians(_sample(rng, spec.pose.get("yaw_deg"), 0.0))
            z = 0.0
            if spec.on is not None:
                parent = placed[spec.on]
                c, s = math.cos(parent.yaw), math.sin(parent.yaw)
                x, y = parent.x + c * x - s * y, parent.y + s * x + c * y
                yaw += parent.yaw
                z = parent.z + object_height(parent.spec)
            placed[spec.name] = PlacedObject(spec, x, y, z, yaw)
        objs = list(placed.values())
        for i, a in enumerate(objs):
            ca = footprint_corners(a)
            if np.abs(ca).max(0)[0] > half[0] - 0.05 or np.abs(ca).max(0)[1] > half[1] - 0.05:
                ok = False
            for b in objs[:i]:
                related = a.spec.on is not None or b.spec.on is not None
                if related:
                    if a.spec.on is not None and b.spec.on is not None and a.spec.on == b.spec.on and _convex_overlap(ca, footprint_corners(b, 0.02)):
                        ok = False  # two objects on the same support must not touch
                    continue
                if _convex_overlap(ca, footprint_corners(b, 0.01)):
                    ok = False
        if not ok:
            continue
        base = _sample_base(rng, scene, placed, half)
        if base is None:
            continue
        return Trial(scene, seed, trial, tuple(objs), base, attempt)
    raise SceneError(f"{scene.source}: trial {trial} found no valid layout in {MAX_ATTEMPTS} attempts")


def _sample_base(rng: np.random.Generator, scene: Scene, placed: dict[str, PlacedObject],
                 half: tuple[float, float]) -> tuple[float, float, float] | None:
    spec = scene.initial_base
    target = placed[spec.get("object", scene.steps[0].object)]
    polys = [footprint_corners(o) for o in placed.values() if o.spec.on is None]
    for _ in range(50):
        dist = _sample(rng, spec.get("distance_m"), 1.4)
        bearing = math.radians(_sample(rng, spec.get("bearing_deg"), 0.0)) + target.yaw
        x, y = target.x + dist * math.cos(bearing), target.y + dist * math.sin(bearing)
        if abs(x) > half[0] - ROBOT_RADIUS_M - 0.05 or abs(y) > half[1] - ROBOT_RADIUS_M - 0.05:
            continue
        if not _circle_clear(x, y, ROBOT_RADIUS_M, polys):
            continue
        yaw = math.atan2(target.y - y, target.x - x) + math.radians(_sample(rng, spec.get("yaw_noise_deg"), 0.0) * rng.choice([-1.0, 1.0]))
        return x, y, math.atan2(math.sin(yaw), math.cos(yaw))
    return None
