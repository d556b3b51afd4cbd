"""The bridge as a pure object: ``Bridge.handle(body) -> [(output, kind, body), ...]``.

The node loop (:mod:`sim_bridge.node`) only moves frames in and out of this object, so pytest
covers all the logic without Zenoh. Every command is answered by exactly one ``outcome``
(last in the list); a command that cannot be parsed or carried out is answered with
``ok = false`` and a failure naming the cause, and the bridge keeps running.
"""

from __future__ import annotations

import json

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pybullet as pb

from . import occupancy, sensors, truth, wire
from .actuation import Actuator, CommandError
from .robot import Robot, load_robot
from .scene import DEFAULT_SEED, SCENES_DIR, SceneError, generate_trial, load_task
from .world import World, build_world

Message = tuple[str, int, bytes]


@dataclass
class BridgeConfig:
    seed: int = DEFAULT_SEED
    width: int = 1280
    height: int = 720
    fov_y_deg: float = 45.0
    scenes_dir: Path = SCENES_DIR
    occupancy: bool = True

    @staticmethod
    def from_dict(raw: dict[str, Any]) -> "BridgeConfig":
        schema = config_schema()
        allowed = set(schema["properties"])
        unknown = set(raw) - allowed
        if unknown:
            raise ValueError(f"sim bridge config: unknown key(s) {sorted(unknown)}, allowed {sorted(allowed)}")
        check_bounds(raw, schema)
        cfg = BridgeConfig()
        for k in ("seed", "width", "height"):
            if k in raw:
                setattr(cfg, k, int(raw[k]))
        if "fov_y_deg" in raw:
            cfg.fov_y_deg = float(raw["fov_y_deg"])
        if "scenes_dir" in raw:
            cfg.scenes_dir = Path(raw["scenes_dir"])
        if "occupancy" in raw:
            cfg.occupancy = bool(raw["occupancy"])
        return cfg


CONFIG_SCHEMA = Path(__file__).with_name("config.schema.json")


def config_schema() -> dict[str, Any]:
    """The bridge's config schema, the one `dataflow check` validates the node's config with."""
    return json.loads(CONFIG_SCHEMA.read_text())


def check_bounds(raw: dict[str, Any], schema: dict[str, Any]) -> None:
    """The schema's types and bounds of the top-level numbers and flags (`dataflow check` has
    refused a graph that breaks them; this is for a bridge started some other way)."""
    for key, value in raw.items():
        rule = schema["properties"][key]
        kind = rule.get("type")
        if kind == "integer" and (isinstance(value, bool) or not isinstance(value, int)):
            raise ValueError(f"sim bridge config: `{key}` must be an integer, got {value!r}")
        if kind == "number" and (isinstance(value, bool) or not isinstance(value, (int, float))):
            raise ValueError(f"sim bridge config: `{key}` must be a number, got {value!r}")
        if kind == "boolean" and not isinstance(value, bool):
            raise ValueError(f"sim bridge config: `{key}` must be true or false, got {value!r}")
        if kind in ("integer", "number"):
            lo, hi = rule.get("minimum"), rule.get("maximum")
            xlo, xhi = rule.get("exclusiveMinimum"), rule.get("exclusiveMaximum")
            if (lo is not None and value < lo) or (hi is not None and value > hi) or \
                    (xlo is not None and value <= xlo) or (xhi is not None and value >= xhi):
                bounds = f"[{lo if lo is not None else xlo}, {hi if hi is not None else xhi}]"
                raise ValueError(f"sim bridge config: `{key}` = {value!r} is outside {bounds}")


class Bridge:
    def __init__(self, config: BridgeConfig | None = None, client: int | None = None) -> None:
        self.config = config or BridgeConfig()
        self.client = client if client is not None else pb.connect(pb.DIRECT)
        pb.setGravity(0, 0, -9.81, physicsClientId=self.client)
        self.robot: Robot = load_robot(self.client)
        self.camera = sensors.CameraSpec(self.config.width, self.config.height, self.config.fov_y_deg)
        self.world: World | None = None
        self.actuator: Actuator | None = None
        # The GroundTruth value sent at the last reset (the trial's start), for the scripted demo.
        self.truth: dict[str, Any] | None = None
        self.stopped = False
        # The grid depends only on scene bodies: recast after reset and execute, not after
        # move_base or observe (neither the robot nor the free object in its hand is in the grid).
        self._grid: wire.Grid | None = None

    def close(self) -> None:
        if pb.isConnected(self.client):
            pb.disconnect(self.client)

    # ---------------------------------------------------------------- commands

    def handle(self, body: bytes) -> list[Message]:
        """Answers one SimCommand body. Never raises for bad input."""
        try:
            cmd = wire.parse_command(body)
        except wire.WireError as e:
            return [self._outcome(wire.request_id_of(body), "unknown", False, failure=("bad_command", str(e)))]
        try:
            return self._dispatch(cmd)
        except CommandError as e:
            return [self._outcome(cmd.request_id, cmd.type, False, failure=("bad_command", str(e)))]

    def _dispatch(self, cmd: wire.Command) -> list[Message]:
        if cmd.type == "reset":
            assert cmd.task is not None and cmd.trial is not None
            try:
                scene = load_task(cmd.task, self.config.scenes_dir)
            except SceneError as e:
                return [self._outcome(cmd.request_id, "reset", False, failure=("unknown_task", str(e)))]
            return self.reset_scene(scene, cmd.trial, cmd.request_id)
        if cmd.type == "shutdown":
            self.stopped = True
            return [self._outcome(cmd.request_id, "shutdown", True)]
        if self.world is None or self.actuator is None:
            return [self._outcome(cmd.request_id, cmd.type, False, failure=("no_trial", "no trial loaded: send reset first"))]
        if cmd.type == "observe":
            return self.observe() + [self._outcome(cmd.request_id, "observe", True)]
        if cmd.type == "move_base":
            assert cmd.pose is not None
            r = self.actuator.move_base(*cmd.pose)
            return self.observe() + [self._outcome(cmd.request_id, "move_base", r.ok, None, r.failure, r.measured)]
        if cmd.type == "execute":
            assert cmd.step is not None and cmd.trajectory is not None
            r = self.actuator.execute(cmd.step, cmd.trajectory)
            self._grid = None
            return self.observe() + [self._outcome(cmd.request_id, "execute", r.ok, r.success, r.failure, r.measured)]
        raise CommandError(f"unhandled command {cmd.type}")

    def reset_scene(self, scene: Any, trial: int, request_id: int = 0) -> list[Message]:
        if self.world is not None:
            self.world.remove()
        self.world = build_world(self.client, self.robot, generate_trial(scene, trial, self.config.seed))
        self.actuator = Actuator(self.world)
        self._grid = None
        self.truth = truth.ground_truth(self.world)
        return ([("task", wire.KIND_TASK, wire.encode_json(truth.task_message(self.world))),
                 ("ground_truth", wire.KIND_GROUND_TRUTH, wire.encode_json(self.truth))]
                + self.observe() + [self._outcome(request_id, "reset", True)])

    def observe(self) -> list[Message]:
        assert self.world is not None
        frame = sensors.render(self.world, self.camera)
        x, y, yaw = self.robot.base_pose()
        out = [
            ("camera_info", wire.KIND_CAMERA_INFO, wire.encode_json(frame.camera_info)),
            ("rgb", wire.KIND_IMAGE, wire.encode_image(frame.rgb)),
            ("depth", wire.KIND_DEPTH, wire.encode_depth(frame.depth)),
            ("segmentation", wire.KIND_SEGMENTATION, wire.encode_segmentation(frame.ids, frame.table)),
            ("base_pose", wire.KIND_POSE2, wire.encode_json(wire.pose2(x, y, math.atan2(math.sin(yaw), math.cos(yaw))))),
        ]
        if self.config.occupancy:
            if self._grid is None:
                self._grid = occupancy.occupancy_grid(self.world, hidden=self._held_free_objects())
            out.append(("occupancy", wire.KIND_OCCUPANCY_GRID, wire.encode_grid(self._grid)))
        return out

    def _held_free_objects(self) -> list[str]:
        """The free object in the hand (moves with the robot, so it is no obstacle of the grid)."""
        held = self.actuator.held if self.actuator is not None else None
        return [held.name] if held is not None and held.link is None else []

    def _outcome(self, request_id: int, command: str, ok: bool, success: bool | None = None,
                 failure: tuple[str, str] | None = None, measured: dict[str, float] | None = None) -> Message:
        return ("outcome", wire.KIND_OUTCOME, wire.encode_json(wire.outcome(request_id, command, ok, success, failure, measured)))
