"""The Python encoder against the golden vectors written by operators/api/tests/golden.rs."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from sim_bridge import wire

GOLDEN = Path(__file__).resolve().parents[2] / "operators" / "api" / "tests" / "golden"


def golden(name: str) -> bytes:
    return (GOLDEN / f"{name}.bin").read_bytes()


def test_image() -> None:
    rgb = np.arange(18, dtype=np.uint8).reshape(2, 3, 3)
    assert wire.encode_image(rgb) == golden("image_rgb8_3x2")
    back, enc = wire.decode_image(golden("image_rgb8_3x2"))
    assert enc == "rgb8" and np.array_equal(back, rgb)


def test_depth_with_nan_and_zero() -> None:
    nan = np.frombuffer(np.uint32(0x7FC00000).tobytes(), np.float32)[0]  # Rust's f32::NAN bits
    depth = np.array([[1.0, nan, 0.0], [2.5, np.inf, 0.25]], np.float32)
    assert wire.encode_depth(depth) == golden("depth_3x2")
    back = wire.decode_depth(golden("depth_3x2"))
    assert np.array_equal(back.view(np.uint32), depth.view(np.uint32))


def test_depth_in_millimetres_reads_as_rust_reads_it() -> None:
    back = wire.decode_depth(golden("depth_mm_3x2"))
    expected = np.array([[1.0, 0.0, 65.535], [2.5, 0.001, 0.25]], np.float32)
    assert back.dtype == np.float32 and np.array_equal(back.view(np.uint32), expected.view(np.uint32))
    bad = bytearray(golden("depth_mm_3x2"))
    bad[8] = 7
    with pytest.raises(wire.WireError, match="unknown depth encoding 7"):
        wire.decode_depth(bytes(bad))


def test_segmentation() -> None:
    ids = np.array([[0, 1, 1], [2, 2, 0]], np.uint32)
    assert wire.encode_segmentation(ids, {"table": 1, "can": 2}) == golden("segmentation_3x2")
    back, table = wire.decode_segmentation(golden("segmentation_3x2"))
    assert np.array_equal(back, ids) and table == {"can": 2, "table": 1}


def test_occupancy_grid() -> None:
    cells = np.array([0, 0, 100, 255, 0, 100, 100, 0, 255, 0, 0, 100], np.uint8).reshape(3, 4)
    grid = wire.Grid(cells, 0.05, -5.0, -2.5)
    assert wire.encode_grid(grid) == golden("occupancy_4x3")
    back = wire.decode_grid(golden("occupancy_4x3"))
    assert np.array_equal(back.cells, cells) and back.origin_x == -5.0 and back.origin_y == -2.5
    assert abs(back.resolution - 0.05) < 1e-7 and back.heights is None


RUST_NAN = np.frombuffer(np.uint32(0x7FC00000).tobytes(), np.float32)[0]  # Rust's f32::NAN bits


def test_occupancy_grid_with_heights() -> None:
    cells = np.array([0, 0, 100, 255, 0, 100, 100, 0, 255, 0, 0, 100], np.uint8).reshape(3, 4)
    nan = RUST_NAN
    heights = np.array([0.0, 0.0, 0.75, nan, 0.0, 1.25, 0.4375, 0.0, nan, 0.0, 0.0, 2.5], np.float32).reshape(3, 4)
    grid = wire.Grid(cells, 0.05, -5.0, -2.5, heights)
    body = wire.encode_grid(grid)
    assert body == golden("occupancy_heights_4x3")
    assert body[12:16] == b"\x01\x00\x00\x00" and body[44:48] == b"\0" * 4, "layers word, padding to 48"
    back = wire.decode_grid(golden("occupancy_heights_4x3"))
    assert np.array_equal(back.cells, cells) and back.heights is not None
    assert np.array_equal(back.heights.view(np.uint32), heights.view(np.uint32))
    # Padding depends on the cell count: 3 cells -> 5 bytes, 8 cells -> 0 bytes.
    for n, pad in ((3, 5), (8, 0)):
        one_row = wire.Grid(np.zeros((1, n), np.uint8), 0.05, 0.0, 0.0, np.zeros((1, n), np.float32))
        assert len(wire.encode_grid(one_row)) == 32 + n + pad + 4 * n
        assert wire.decode_grid(wire.encode_grid(one_row)).heights.shape == (1, n)  # type: ignore[union-attr]


@pytest.mark.parametrize("mutate, needle", [
    (lambda b: b[:-1], "truncated"),
    (lambda b: b[:12] + b"\x03\x00\x00\x00" + b[16:], "layers"),
    (lambda b: b[:-4] + np.float32(np.inf).tobytes(), "infinite"),
    (lambda b: b[:8] + np.float32(np.nan).tobytes() + b[12:], "resolution"),
])
def test_hostile_grid_bodies_are_errors(mutate, needle: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(wire.WireError, match=needle):
        wire.decode_grid(mutate(golden("occupancy_heights_4x3")))


def test_grid_encoder_refuses_bad_heights() -> None:
    cells = np.zeros((2, 3), np.uint8)
    with pytest.raises(wire.WireError, match="infinite"):
        wire.encode_grid(wire.Grid(cells, 0.05, 0, 0, np.full((2, 3), np.inf, np.float32)))
    with pytest.raises(wire.WireError, match="shape"):
        wire.encode_grid(wire.Grid(cells, 0.05, 0, 0, np.zeros((3, 2), np.float32)))


POSE3 = wire.pose3([0.5, -0.25, 1.125], [0.0, 0.0, 0.6, 0.8])
IDENTITY = wire.pose3([0, 0, 0], [0, 0, 0, 1])
JSON_CASES = {
    "camera_info": {"width": 1280, "height": 720, "fx": 869.25, "fy": 869.25, "cx": 640.0, "cy": 360.0,
                    "depth_min": 0.1, "depth_max": 8.0, "base_from_camera": POSE3,
                    "world_from_base": wire.pose3([1.0, -2.0, 0.0], [0.0, 0.0, 0.28, 0.96])},
    "pose2": wire.pose2(1.5, -0.25, 3.0),
    "task": {"task": "open_cabinet", "trial": 3, "seed": 2026, "instruction": "open the cabinet",
             "steps": [{"object": "cabinet", "sub_instruction": "grasp the cabinet handle and pull the door open",
                        "position": [0.25, 1.5]}]},
    "ground_truth": {"task": "open_cabinet", "trial": 3, "steps": [
        {"object": "cabinet", "part": "handle", "primitive": "open_revolute", "approach_yaw": -1.5,
         "affordance_point": [0.5, 1.25, 0.7], "object_pose": POSE3, "grasps": [POSE3],
         "motion": [POSE3, IDENTITY], "free_axis_rotation": False, "free_yaw": False},
        {"object": "bin", "part": "opening", "primitive": "throw", "approach_yaw": 0.25,
         "affordance_point": [1.0, 1.5, 0.625], "object_pose": IDENTITY, "grasps": [], "motion": [],
         "free_axis_rotation": False, "free_yaw": True, "held": "can", "release": [POSE3, IDENTITY],
         "reference_base": wire.pose2(0.5, 1.25, -2.5)}],
        "objects": [
            {"name": "cabinet", "pose": POSE3, "movable": False,
             "parts": [{"name": "carcass", "shape": "box", "size": [0.45, 0.5, 0.875], "pose": POSE3}],
             "articulation": {"link": "door", "hinge_point": [0.25, 1.5, 0.0625], "hinge_axis": [0.0, 0.0, 1.0],
                              "limits": [0.0, 1.875], "angle": 0.0,
                              "parts": [{"name": "handle", "shape": "cylinder", "size": [0.025, 0.025, 0.25], "pose": POSE3}]}},
            {"name": "can", "pose": IDENTITY, "movable": True,
             "parts": [{"name": "body", "shape": "cylinder", "size": [0.0625, 0.0625, 0.15625], "pose": POSE3}]}],
        "judge": {"contact_tolerance_m": 0.005, "joint_step": 0.03}},
    "sim_command_reset": wire.command_json(wire.Command("reset", 1, task="throw_can", trial=7)),
    "sim_command_move_base": wire.command_json(wire.Command("move_base", 2, pose=(0.5, -1.0, 1.25))),
    "sim_command_execute": wire.command_json(wire.Command("execute", 3, step=1, trajectory=wire.Trajectory(
        ("torso_lift_joint", "arm_left_1_joint"),
        (wire.Waypoint((0.15, 0.2)), wire.Waypoint((0.25, -0.5), "close", "can"), wire.Waypoint((0.3, 0.0), "open", None, True))))),
    "sim_command_observe": wire.command_json(wire.Command("observe", 4)),
    "sim_command_shutdown": wire.command_json(wire.Command("shutdown", 5)),
    "outcome": wire.outcome(3, "execute", True, False, ("arm_collision",
                            "at waypoint 2 (step 3/10): robot link arm_left_4_link penetrates table (body) by 0.009 m"),
                            {"opening_m": 0.375, "lift_height_m": 0.0}),
}


@pytest.mark.parametrize("name", sorted(JSON_CASES))
def test_json_messages_equal_the_rust_goldens(name: str) -> None:
    ours = wire.encode_json(JSON_CASES[name])
    assert json.loads(ours) == json.loads(golden(name))


@pytest.mark.parametrize("name", [n for n in JSON_CASES if n.startswith("sim_command")])
def test_commands_parse_back(name: str) -> None:
    cmd = wire.parse_command(golden(name))
    assert wire.command_json(cmd) == json.loads(golden(name))


def test_encoders_refuse_bad_input() -> None:
    with pytest.raises(wire.WireError):
        wire.encode_image(np.zeros((2, 2, 3), np.float32))
    with pytest.raises(wire.WireError):
        wire.encode_json({"x": float("nan")})
    with pytest.raises(wire.WireError):
        wire.encode_grid(wire.Grid(np.zeros((2, 2), np.uint8), float("nan"), 0, 0))
    with pytest.raises(wire.WireError, match="truncated"):
        wire.decode_depth(b"\x05\x00\x00\x00\x05\x00\x00\x00" + b"\x00" * 8)
    with pytest.raises(wire.WireError):
        wire.decode_segmentation(golden("segmentation_3x2")[:-1])


# ---------------------------------------------------------------- real bridge messages for Rust

FROM_PYTHON = GOLDEN / "from_python"


def _close(a: object, b: object, tol: float = 1e-9) -> bool:
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_close(a[k], b[k], tol) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_close(x, y, tol) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return abs(float(a) - float(b)) <= tol * max(1.0, abs(float(a)))  # type: ignore[arg-type]
    return a == b


def test_real_bridge_messages_are_pinned_for_the_rust_decoders() -> None:
    """Real messages of the bridge (throw_can trial 0, 32x18 camera, one scripted step) are kept
    in golden/from_python/ and decoded by operators/api/tests/golden.rs with the Rust types.
    Regenerate with GOLDEN_REGENERATE=1."""
    import os

    from sim_bridge.bridge import Bridge, BridgeConfig
    from sim_bridge.demo import run_demo

    bridge = Bridge(BridgeConfig(width=32, height=18, occupancy=True))
    try:
        msgs = {name: body for name, _, body in bridge.handle(wire.encode_json(
            {"type": "reset", "request_id": 1, "task": "throw_can", "trial": 0}))}
        outcomes = run_demo(bridge, "throw_can", 0, steps=1)
        msgs["outcome_execute"] = wire.encode_json(outcomes[-1])
        msgs["sim_command_bad_reply"] = bridge.handle(b'{"type":"move_base","request_id":2,"pose":{"x":NaN}}')[-1][2]
    finally:
        bridge.close()
    binary = {"rgb", "depth", "segmentation", "occupancy"}
    if os.environ.get("GOLDEN_REGENERATE") == "1":
        FROM_PYTHON.mkdir(parents=True, exist_ok=True)
        for name, body in msgs.items():
            (FROM_PYTHON / f"{name}.bin").write_bytes(body)
    for name, body in msgs.items():
        path = FROM_PYTHON / f"{name}.bin"
        assert path.is_file(), f"{path} missing: run with GOLDEN_REGENERATE=1"
        pinned = path.read_bytes()
        if name in binary:
            assert len(pinned) == len(body), name
        else:
            assert _close(json.loads(pinned), json.loads(body), 1e-6), name
    assert np.array_equal(wire.decode_segmentation(msgs["segmentation"])[0].shape, (18, 32))
