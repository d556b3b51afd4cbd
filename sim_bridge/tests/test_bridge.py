from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sim_bridge import wire
from sim_bridge.bridge import Bridge
from sim_bridge.robot import ARM_JOINTS


def send(bridge: Bridge, value: dict | bytes) -> list[tuple[str, int, bytes]]:
    body = value if isinstance(value, bytes) else wire.encode_json(value)
    return bridge.handle(body)


def outcome_of(msgs: list[tuple[str, int, bytes]]) -> dict:
    assert msgs[-1][0] == "outcome" and msgs[-1][1] == wire.KIND_OUTCOME
    return json.loads(msgs[-1][2])


def reset(bridge: Bridge, task: str = "open_cabinet", trial: int = 0) -> list[tuple[str, int, bytes]]:
    msgs = send(bridge, {"type": "reset", "request_id": 1, "task": task, "trial": trial})
    assert outcome_of(msgs)["ok"]
    return msgs


def test_reset_publishes_every_output(bridge: Bridge) -> None:
    msgs = reset(bridge)
    names = [m[0] for m in msgs]
    assert names == ["task", "ground_truth", "camera_info", "rgb", "depth", "segmentation", "base_pose", "outcome"]
    task = json.loads(msgs[0][2])
    assert task["instruction"] == "open the cabinet" and task["steps"][0]["object"] == "cabinet"
    gt = json.loads(msgs[1][2])
    step = gt["steps"][0]
    assert step["primitive"] == "open_revolute" and len(step["grasps"]) == 1 and len(step["motion"]) == 12
    rgb, enc = wire.decode_image(msgs[3][2])
    assert rgb.shape == (90, 160, 3) and enc == "rgb8"
    ids, table = wire.decode_segmentation(msgs[5][2])
    assert table["cabinet"] in set(np.unique(ids).tolist())


def trajectory(q: list[list[float]], names: list[str] | None = None) -> dict:
    return {"joint_names": names or list(ARM_JOINTS), "waypoints": [{"positions": p} for p in q]}


HOME = [0.15, 0.2, -1.17, -0.2, 1.94, -1.57, 1.37, 0.0]

BAD = [
    (b"{not json", "malformed JSON"),
    (b"\xff\xfe", "UTF-8"),
    (b'{"type": "move_base", "request_id": 3, "pose": {"x": NaN, "y": 0, "yaw": 0}}', "NaN"),
    ({"type": "move_base", "request_id": 3, "pose": {"x": None, "y": 0, "yaw": 0}}, "finite"),
    ({"type": "move_base", "request_id": 3, "pose": {"x": 1, "y": 0}}, "missing"),
    ({"type": "reset", "request_id": 3, "task": "open_cabinet", "trial": 0, "speed": 2}, "unknown field"),
    ({"type": "fly", "request_id": 3}, "unknown type"),
    ({"type": "reset", "request_id": -1, "task": "x", "trial": 0}, "unsigned"),
    ({"type": "execute", "request_id": 3, "step": 0, "trajectory": trajectory([HOME[:7]], list(ARM_JOINTS[:7]))}, "expected the 8"),
    ({"type": "execute", "request_id": 3, "step": 0, "trajectory": trajectory([HOME[:7]])}, "7 positions"),
    ({"type": "execute", "request_id": 3, "step": 0, "trajectory": trajectory([[0.9] + HOME[1:]])}, "torso_lift_joint = 0.9000 beyond"),
    ({"type": "execute", "request_id": 3, "step": 0, "trajectory": trajectory([HOME[:4] + [9.0] + HOME[5:]])}, "arm_left_4_joint"),
    ({"type": "execute", "request_id": 3, "step": 5, "trajectory": trajectory([HOME])}, "step 5 out of range"),
    ({"type": "execute", "request_id": 3, "step": 0, "trajectory": trajectory([])}, "no waypoints"),
    ({"type": "execute", "request_id": 3, "step": 0,
      "trajectory": {"joint_names": list(ARM_JOINTS), "waypoints": [{"positions": HOME, "attach": "unicorn"}]}}, "unknown object"),
]


@pytest.mark.parametrize("command, needle", BAD)
def test_bad_commands_get_an_error_outcome_and_the_bridge_keeps_running(bridge: Bridge, command: dict | bytes, needle: str) -> None:
    reset(bridge)
    out = outcome_of(send(bridge, command))
    assert out["ok"] is False and out["failure"]["kind"] == "bad_command", out
    assert needle in out["failure"]["detail"], out
    assert outcome_of(send(bridge, {"type": "observe", "request_id": 9}))["ok"]


def test_unknown_task_and_no_trial(bridge: Bridge) -> None:
    out = outcome_of(send(bridge, {"type": "reset", "request_id": 4, "task": "juggle", "trial": 0}))
    assert out == {"request_id": 4, "command": "reset", "ok": False,
                   "failure": {"kind": "unknown_task", "detail": out["failure"]["detail"]}, "measured": {}}
    assert "juggle" in out["failure"]["detail"]
    fresh = Bridge.__new__(Bridge)  # a bridge that never saw a reset, without loading a robot
    fresh.world, fresh.actuator, fresh.stopped = None, None, False
    out = outcome_of(fresh.handle(wire.encode_json({"type": "observe", "request_id": 2})))
    assert out["failure"]["kind"] == "no_trial"


def test_move_base_refused_on_collision_with_a_reason(bridge: Bridge) -> None:
    reset(bridge)
    cabinet = bridge.world.object_pose("cabinet")  # type: ignore[union-attr]
    before = bridge.robot.base_pose()
    out = outcome_of(send(bridge, {"type": "move_base", "request_id": 5,
                                   "pose": {"x": cabinet[0, 3], "y": cabinet[1, 3], "yaw": 0.0}}))
    assert out["ok"] is False and out["failure"]["kind"] == "base_collision"
    assert "cabinet" in out["failure"]["detail"]
    assert np.allclose(bridge.robot.base_pose(), before), "a refused move leaves the base where it was"
    free = outcome_of(send(bridge, {"type": "move_base", "request_id": 6, "pose": {"x": 0.0, "y": -1.0, "yaw": 1.0}}))
    assert free["ok"], free
    x, y, yaw = bridge.robot.base_pose()
    assert math.isclose(x, 0.0, abs_tol=1e-6) and math.isclose(y, -1.0, abs_tol=1e-6) and math.isclose(yaw, 1.0, abs_tol=1e-6)


def test_arm_collision_names_waypoint_and_body(bridge: Bridge) -> None:
    reset(bridge)
    cabinet = bridge.world.object_pose("cabinet")  # type: ignore[union-attr]
    # Stand right in front of the door, then swing the arm straight forward into it.
    front = cabinet @ np.array([0.62, 0.0, 0.0, 1.0])
    yaw = math.atan2(cabinet[1, 0], cabinet[0, 0]) + math.pi
    assert outcome_of(send(bridge, {"type": "move_base", "request_id": 7, "pose": {"x": front[0], "y": front[1], "yaw": yaw}}))["ok"]
    reach = [0.15, 1.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    out = outcome_of(send(bridge, {"type": "execute", "request_id": 8, "step": 0, "trajectory": trajectory([HOME, reach])}))
    assert out["ok"] and out["success"] is False and out["failure"]["kind"] == "arm_collision", out
    assert "waypoint 1" in out["failure"]["detail"] and "cabinet" in out["failure"]["detail"]
    from sim_bridge.world import robot_contacts
    assert robot_contacts(bridge.world) == [], "the arm stopped at the last collision-free step"  # type: ignore[arg-type]


def test_shutdown_stops(bridge: Bridge) -> None:
    out = outcome_of(send(bridge, {"type": "shutdown", "request_id": 11}))
    assert out["ok"] and bridge.stopped
    bridge.stopped = False
