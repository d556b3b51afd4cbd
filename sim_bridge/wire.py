"""Message bodies, byte-identical to the Rust types of ``operators/api`` (``messages/sensor.rs``,
``messages/sim.rs``) and ``docs/wire-format.md``.

Binary bodies use explicit little-endian dtypes; JSON bodies are compact UTF-8 JSON with no
NaN/inf (Rust's serde_json rejects them). The 24-byte frame header is added by the transport
(``python/dataflow_node``); everything here is a *body*. Golden vectors in
``operators/api/tests/golden/`` pin both sides.
"""

from __future__ import annotations

import json
import math
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Kind ids (operators/api/src/messages/{sensor,sim}.rs).
KIND_IMAGE = 1
KIND_DEPTH = 2
KIND_SEGMENTATION = 4
KIND_OCCUPANCY_GRID = 5
KIND_CAMERA_INFO = 8
KIND_POSE2 = 9
KIND_TASK = 100
KIND_GROUND_TRUTH = 101
KIND_SIM_COMMAND = 102
KIND_OUTCOME = 103

PIXEL_ENCODINGS = {"rgb8": (1, 3), "rgba8": (2, 4), "mono8": (3, 1)}

U32 = np.dtype("<u4")
F32 = np.dtype("<f4")


class WireError(ValueError):
    """A body that cannot be encoded or decoded; the message names the cause."""


# ------------------------------------------------------------------ binary tensors

def encode_image(rgb: np.ndarray, encoding: str = "rgb8") -> bytes:
    """(H, W, C) uint8 -> Image body: ``width, height, encoding, step`` u32 then rows."""
    code, bpp = PIXEL_ENCODINGS[encoding]
    if rgb.dtype != np.uint8:
        raise WireError(f"Image wants uint8 pixels, got {rgb.dtype}")
    if bpp == 1 and rgb.ndim == 2:
        rgb = rgb[:, :, None]
    if rgb.ndim != 3 or rgb.shape[2] != bpp:
        raise WireError(f"Image {encoding} wants shape (H, W, {bpp}), got {rgb.shape}")
    height, width = rgb.shape[:2]
    header = np.array([width, height, code, width * bpp], U32).tobytes()
    return header + np.ascontiguousarray(rgb).tobytes()


def decode_image(body: bytes) -> tuple[np.ndarray, str]:
    if len(body) < 16:
        raise WireError(f"truncated Image header: needed 16 bytes, got {len(body)}")
    width, height, code, step = struct.unpack_from("<4I", body, 0)
    names = {c: (n, b) for n, (c, b) in PIXEL_ENCODINGS.items()}
    if code not in names:
        raise WireError(f"unknown pixel encoding {code}")
    name, bpp = names[code]
    if step != width * bpp:
        raise WireError(f"Image step {step} != width {width} * {bpp}")
    if len(body) - 16 != height * step:
        raise WireError(f"truncated Image pixels: needed {height * step} bytes, got {len(body) - 16}")
    return np.frombuffer(body, np.uint8, offset=16).reshape(height, width, bpp), name


def encode_depth(depth: np.ndarray) -> bytes:
    """(H, W) float metres -> DepthImage body: ``width, height, 0, 0`` u32 then f32 LE."""
    if depth.ndim != 2:
        raise WireError(f"DepthImage wants shape (H, W), got {depth.shape}")
    height, width = depth.shape
    return np.array([width, height, 0, 0], U32).tobytes() + np.ascontiguousarray(depth, F32).tobytes()


def decode_depth(body: bytes) -> np.ndarray:
    """DepthImage body -> (H, W) float32 metres. A millimetre body (encoding 1, a ROS 2 camera's
    16UC1) is converted as the Rust side reads it: ``float32(mm) * float32(0.001)``."""
    if len(body) < 16:
        raise WireError(f"truncated DepthImage header: needed 16 bytes, got {len(body)}")
    width, height, encoding = struct.unpack_from("<3I", body, 0)
    if encoding not in (0, 1):
        raise WireError(f"unknown depth encoding {encoding}, expected 0 (f32 metres) or 1 (u16 millimetres)")
    bpp = 4 if encoding == 0 else 2
    if len(body) - 16 != width * height * bpp:
        raise WireError(f"truncated DepthImage values: needed {width * height * bpp} bytes, got {len(body) - 16}")
    if encoding == 1:
        mm = np.frombuffer(body, np.dtype("<u2"), offset=16).reshape(height, width)
        return mm.astype(F32) * np.float32(0.001)
    return np.frombuffer(body, F32, offset=16).reshape(height, width)


def _compact_json(value: Any) -> bytes:
    try:
        return json.dumps(value, separators=(",", ":"), ensure_ascii=False, allow_nan=False).encode("utf-8")
    except ValueError as e:  # NaN / inf
        raise WireError(f"cannot encode JSON: {e}") from e


def encode_segmentation(ids: np.ndarray, names: dict[str, int]) -> bytes:
    """(H, W) instance ids + name -> id table -> Segmentation body (table keys sorted, as a
    Rust BTreeMap serialises them)."""
    if ids.ndim != 2:
        raise WireError(f"Segmentation wants shape (H, W), got {ids.shape}")
    height, width = ids.shape
    table = _compact_json({k: int(names[k]) for k in sorted(names)})
    return (np.array([width, height, len(table), 0], U32).tobytes()
            + np.ascontiguousarray(ids, U32).tobytes() + table)


def decode_segmentation(body: bytes) -> tuple[np.ndarray, dict[str, int]]:
    if len(body) < 16:
        raise WireError(f"truncated Segmentation header: needed 16 bytes, got {len(body)}")
    width, height, table_len = struct.unpack_from("<3I", body, 0)
    n = width * height * 4
    if len(body) != 16 + n + table_len:
        raise WireError(f"Segmentation body is {len(body)} bytes, expected {16 + n + table_len}")
    ids = np.frombuffer(body, U32, count=width * height, offset=16).reshape(height, width)
    try:
        names = json.loads(body[16 + n:].decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise WireError(f"invalid Segmentation table: {e}") from e
    return ids, names


GRID_LAYER_HEIGHTS = 1  # bit 0 of the OccupancyGrid ``layers`` word: a heights layer follows the cells


@dataclass(frozen=True)
class Grid:
    """A world-aligned occupancy grid: cell (col, row) covers ``origin + (col, row) * resolution``;
    rows in increasing y. Cells: 0 free, 100 occupied, 255 unknown. ``heights`` (optional, same
    shape, float32): the world z of the top of what stands in each cell, 0 where nothing does,
    NaN where unknown (never infinite)."""

    cells: np.ndarray  # (height, width) uint8
    resolution: float
    origin_x: float
    origin_y: float
    heights: np.ndarray | None = None  # (height, width) float32, or None: a plain 2-D grid


def _grid_cells_padding(cells: int) -> int:
    """Zero bytes after the cells so that the heights start at a multiple of 8 of the body."""
    return (8 - (32 + cells) % 8) % 8


def encode_grid(grid: Grid) -> bytes:
    """OccupancyGrid body: ``width u32, height u32, resolution f32, layers u32, origin_x f64,
    origin_y f64``, the cells, and with heights (``layers`` bit 0) zero padding to the next
    multiple of 8 and the f32 heights (``docs/wire-format.md``)."""
    if grid.cells.ndim != 2 or grid.cells.dtype != np.uint8:
        raise WireError(f"OccupancyGrid wants (H, W) uint8 cells, got {grid.cells.shape} {grid.cells.dtype}")
    if not (math.isfinite(grid.resolution) and grid.resolution > 0 and math.isfinite(grid.origin_x)
            and math.isfinite(grid.origin_y)):
        raise WireError("OccupancyGrid resolution must be finite and > 0, origin finite")
    height, width = grid.cells.shape
    tail = b""
    if grid.heights is not None:
        if grid.heights.shape != grid.cells.shape:
            raise WireError(f"OccupancyGrid heights have shape {grid.heights.shape}, the cells {grid.cells.shape}")
        heights = np.ascontiguousarray(grid.heights, F32)
        if np.isinf(heights).any():
            raise WireError("OccupancyGrid heights must not be infinite (NaN marks an unknown height)")
        tail = b"\0" * _grid_cells_padding(width * height) + heights.tobytes()
    layers = GRID_LAYER_HEIGHTS if grid.heights is not None else 0
    header = struct.pack("<IIfIdd", width, height, grid.resolution, layers, grid.origin_x, grid.origin_y)
    return header + np.ascontiguousarray(grid.cells).tobytes() + tail


def decode_grid(body: bytes) -> Grid:
    if len(body) < 32:
        raise WireError(f"truncated OccupancyGrid header: needed 32 bytes, got {len(body)}")
    width, height, resolution, layers, origin_x, origin_y = struct.unpack_from("<IIfIdd", body, 0)
    if not (math.isfinite(resolution) and resolution > 0 and math.isfinite(origin_x) and math.isfinite(origin_y)):
        raise WireError(f"OccupancyGrid resolution {resolution} / origin ({origin_x}, {origin_y}) not finite and positive")
    if layers & ~GRID_LAYER_HEIGHTS:
        raise WireError(f"OccupancyGrid layers word {layers:#x}: only bit 0 (heights) is defined")
    n = width * height
    expected = 32 + n + ((_grid_cells_padding(n) + 4 * n) if layers & GRID_LAYER_HEIGHTS else 0)
    if len(body) != expected:
        raise WireError(f"truncated OccupancyGrid: {width}x{height} cells (layers {layers}) need {expected} bytes, got {len(body)}")
    cells = np.frombuffer(body, np.uint8, count=n, offset=32).reshape(height, width)
    heights = None
    if layers & GRID_LAYER_HEIGHTS:
        heights = np.frombuffer(body, F32, count=n, offset=32 + n + _grid_cells_padding(n)).reshape(height, width)
        if np.isinf(heights).any():
            raise WireError("OccupancyGrid heights must not be infinite (NaN marks an unknown height)")
    return Grid(cells, float(resolution), origin_x, origin_y, heights)


# ------------------------------------------------------------------ JSON messages

def encode_json(value: dict[str, Any]) -> bytes:
    """Any JSON message (CameraInfo, Pose2, Task, GroundTruth, SimCommand, Outcome)."""
    return _compact_json(value)


def decode_json(body: bytes, what: str) -> dict[str, Any]:
    def no_constants(token: str) -> Any:
        raise WireError(f"{what}: {token} is not valid JSON (numbers must be finite)")

    try:
        value = json.loads(body.decode("utf-8"), parse_constant=no_constants)
    except UnicodeDecodeError as e:
        raise WireError(f"{what}: body is not UTF-8: {e}") from e
    except json.JSONDecodeError as e:
        raise WireError(f"{what}: malformed JSON: {e}") from e
    if not isinstance(value, dict):
        raise WireError(f"{what}: expected a JSON object, got {type(value).__name__}")
    return value


def pose3(translation: Any, rotation_xyzw: Any) -> dict[str, list[float]]:
    """A Pose3 (`parent_from_child`) as its JSON value."""
    return {"translation": [float(v) for v in translation], "rotation_xyzw": [float(v) for v in rotation_xyzw]}


def pose2(x: float, y: float, yaw: float) -> dict[str, float]:
    return {"x": float(x), "y": float(y), "yaw": float(yaw)}


def outcome(request_id: int, command: str, ok: bool, success: bool | None = None,
            failure: tuple[str, str] | None = None, measured: dict[str, float] | None = None) -> dict[str, Any]:
    """An Outcome value; optional fields are omitted when None, as Rust skips them."""
    value: dict[str, Any] = {"request_id": int(request_id), "command": command, "ok": bool(ok)}
    if success is not None:
        value["success"] = bool(success)
    if failure is not None:
        value["failure"] = {"kind": failure[0], "detail": failure[1]}
    value["measured"] = {k: float(v) for k, v in sorted((measured or {}).items()) if math.isfinite(v)}
    return value


# ------------------------------------------------------------------ SimCommand parsing

@dataclass(frozen=True)
class Waypoint:
    positions: tuple[float, ...]
    gripper: str | None = None  # "open" | "close"
    attach: str | None = None
    detach: bool = False


@dataclass(frozen=True)
class Trajectory:
    joint_names: tuple[str, ...]
    waypoints: tuple[Waypoint, ...]


@dataclass(frozen=True)
class Command:
    """A parsed SimCommand. ``type`` is one of reset, move_base, execute, observe, shutdown."""

    type: str
    request_id: int
    task: str | None = None
    trial: int | None = None
    pose: tuple[float, float, float] | None = None
    step: int | None = None
    trajectory: Trajectory | None = None
    extra: dict[str, Any] = field(default_factory=dict)


_FIELDS = {
    "reset": {"type", "request_id", "task", "trial"},
    "move_base": {"type", "request_id", "pose"},
    "execute": {"type", "request_id", "step", "trajectory"},
    "observe": {"type", "request_id"},
    "shutdown": {"type", "request_id"},
}


def _uint(value: Any, where: str, bits: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value < 2 ** bits:
        raise WireError(f"{where} must be an unsigned {bits}-bit integer, got {value!r}")
    return value


def _finite(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise WireError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _exact_keys(obj: Any, required: set[str], optional: set[str], where: str) -> dict[str, Any]:
    if not isinstance(obj, dict):
        raise WireError(f"{where} must be an object, got {type(obj).__name__}")
    unknown = set(obj) - required - optional
    if unknown:
        raise WireError(f"{where}: unknown field(s) {sorted(unknown)}")
    missing = required - set(obj)
    if missing:
        raise WireError(f"{where}: missing field(s) {sorted(missing)}")
    return obj


def request_id_of(body: bytes) -> int:
    """Best-effort request id of a body that failed to parse (0 if none)."""
    try:
        value = json.loads(body.decode("utf-8"))
        rid = value.get("request_id", 0) if isinstance(value, dict) else 0
        return rid if isinstance(rid, int) and not isinstance(rid, bool) and 0 <= rid < 2 ** 64 else 0
    except (UnicodeDecodeError, json.JSONDecodeError, AttributeError):
        return 0


def parse_command(body: bytes) -> Command:
    """Parses a SimCommand body as strictly as serde does on the Rust side (unknown fields,
    wrong types, missing fields and non-finite numbers are errors)."""
    value = decode_json(body, "SimCommand")
    kind = value.get("type")
    if kind not in _FIELDS:
        raise WireError(f"SimCommand: unknown type {kind!r}, expected one of {sorted(_FIELDS)}")
    _exact_keys(value, _FIELDS[kind], set(), f"SimCommand {kind}")
    request_id = _uint(value["request_id"], "request_id", 64)
    if kind == "reset":
        if not isinstance(value["task"], str):
            raise WireError(f"reset.task must be a string, got {value['task']!r}")
        return Command(kind, request_id, task=value["task"], trial=_uint(value["trial"], "reset.trial", 32))
    if kind == "move_base":
        pose = _exact_keys(value["pose"], {"x", "y", "yaw"}, set(), "move_base.pose")
        return Command(kind, request_id, pose=tuple(_finite(pose[k], f"move_base.pose.{k}") for k in ("x", "y", "yaw")))
    if kind == "execute":
        traj = _exact_keys(value["trajectory"], {"joint_names", "waypoints"}, set(), "execute.trajectory")
        names = traj["joint_names"]
        if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
            raise WireError("execute.trajectory.joint_names must be a list of strings")
        if not isinstance(traj["waypoints"], list):
            raise WireError("execute.trajectory.waypoints must be a list")
        waypoints = []
        for k, wp in enumerate(traj["waypoints"]):
            where = f"execute.trajectory.waypoints[{k}]"
            wp = _exact_keys(wp, {"positions"}, {"gripper", "attach", "detach"}, where)
            if not isinstance(wp["positions"], list):
                raise WireError(f"{where}.positions must be a list")
            positions = tuple(_finite(v, f"{where}.positions[{i}]") for i, v in enumerate(wp["positions"]))
            gripper = wp.get("gripper")
            if gripper is not None and gripper not in ("open", "close"):
                raise WireError(f"{where}.gripper must be \"open\" or \"close\", got {gripper!r}")
            attach = wp.get("attach")
            if attach is not None and not isinstance(attach, str):
                raise WireError(f"{where}.attach must be a string")
            detach = wp.get("detach", False)
            if not isinstance(detach, bool):
                raise WireError(f"{where}.detach must be a boolean")
            waypoints.append(Waypoint(positions, gripper, attach, detach))
        return Command(kind, request_id, step=_uint(value["step"], "execute.step", 32),
                       trajectory=Trajectory(tuple(names), tuple(waypoints)))
    return Command(kind, request_id)


def command_json(cmd: Command) -> dict[str, Any]:
    """The JSON value of a Command (inverse of :func:`parse_command`)."""
    value: dict[str, Any] = {"type": cmd.type, "request_id": cmd.request_id}
    if cmd.type == "reset":
        value.update(task=cmd.task, trial=cmd.trial)
    elif cmd.type == "move_base":
        assert cmd.pose is not None
        value["pose"] = pose2(*cmd.pose)
    elif cmd.type == "execute":
        assert cmd.trajectory is not None
        wps = []
        for wp in cmd.trajectory.waypoints:
            w: dict[str, Any] = {"positions": list(wp.positions)}
            if wp.gripper is not None:
                w["gripper"] = wp.gripper
            if wp.attach is not None:
                w["attach"] = wp.attach
            if wp.detach:
                w["detach"] = True
            wps.append(w)
        value.update(step=cmd.step, trajectory={"joint_names": list(cmd.trajectory.joint_names), "waypoints": wps})
    return value
