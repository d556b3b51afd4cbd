"""The ground truth against what the simulator built and the Rust contract
(``operators/api/src/messages/sim.rs``): the objects' geometry is pybullet's own shapes, the
place steps' release poses, the judge settings, free yaw (scene field, defaults, the judge)."""

from __future__ import annotations

import dataclasses
import json
import math
import re

import numpy as np
import pybullet as pb
import pytest

from sim_bridge import actuation, truth, wire, world as world_module
from sim_bridge.bridge import Bridge
from sim_bridge.demo import _targets_for_grasp, base_for, solve_ik
from sim_bridge.robot import ARM_JOINTS, matrix
from sim_bridge.scene import FREE_YAW_DEFAULT, Scene, SceneError, load_task, parse_scene

FIVE = ["move_pot", "mug_on_shelf", "open_cabinet", "open_dishwasher", "throw_can"]
# The objects each task's steps act on or hold, in scene-file order.
STEP_OBJECTS = {"move_pot": ["pot", "red_mug"], "mug_on_shelf": ["mug", "shelf"], "open_cabinet": ["cabinet"],
                "open_dishwasher": ["dishwasher"], "throw_can": ["can", "trash_bin"]}

# The fields of the Rust types (deny_unknown_fields there: no other key may appear).
STEP_KEYS = {"object", "part", "primitive", "approach_yaw", "affordance_point", "object_pose", "grasps", "motion",
             "free_axis_rotation", "free_yaw"}
OBJECT_KEYS = {"name", "pose", "movable", "parts"}
PART_KEYS = {"name", "shape", "size", "pose"}
ARTICULATION_KEYS = {"link", "hinge_point", "hinge_axis", "limits", "angle", "parts"}


def m_of(pose: dict) -> np.ndarray:
    return matrix(pose["translation"], pose["rotation_xyzw"])


def box_aabb(world_from_box: np.ndarray, size: np.ndarray) -> np.ndarray:
    """(2, 3) world AABB of an oriented box of full sides ``size``."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    corners = (world_from_box[:3, :3] @ (signs * np.asarray(size) / 2).T).T + world_from_box[:3, 3]
    return np.stack([corners.min(0), corners.max(0)])


def link_frame(client: int, body: int, link: int) -> np.ndarray:
    """pybullet's frame of a link's collision shapes (its inertial frame)."""
    if link < 0:
        return matrix(*pb.getBasePositionAndOrientation(body, physicsClientId=client))
    state = pb.getLinkState(body, link, computeForwardKinematics=True, physicsClientId=client)
    return matrix(state[0], state[1])


def check_link(client: int, body: int, link: int, parts: list[dict]) -> None:
    """Every PartGeometry is pybullet's collision shape of the same index: type, extents, pose
    and AABB; and the link's AABB in pybullet is the one of these parts."""
    shapes = pb.getCollisionShapeData(body, link, physicsClientId=client)
    assert len(shapes) == len(parts)
    frame = link_frame(client, body, link)
    for shape, part in zip(shapes, parts):
        geom, dims, pos, orn = shape[2], shape[3], shape[5], shape[6]
        size = np.array(part["size"])
        if part["shape"] == "box":
            assert geom == pb.GEOM_BOX and np.allclose(dims, size, atol=1e-9), (part, shape)
        else:
            assert geom == pb.GEOM_CYLINDER, (part, shape)
            assert np.allclose([2 * dims[1], 2 * dims[1], dims[0]], size, atol=1e-9), (part, shape)
        world_from_shape = frame @ matrix(pos, orn)
        assert np.allclose(world_from_shape, m_of(part["pose"]), atol=1e-6), part["name"]
        assert np.allclose(box_aabb(world_from_shape, size), box_aabb(m_of(part["pose"]), size), atol=1e-6)
    # pybullet's AABB of the link: its parts' local AABBs joined, turned into the world.
    local = np.array([box_aabb(np.linalg.inv(frame) @ m_of(p["pose"]), np.array(p["size"])) for p in parts])
    joined = np.stack([local[:, 0].min(0), local[:, 1].max(0)])
    expected = box_aabb(frame @ matrix((joined[0] + joined[1]) / 2, (0, 0, 0, 1)), joined[1] - joined[0])
    assert np.allclose(np.array(pb.getAABB(body, link, physicsClientId=client)), expected, atol=1e-5)


@pytest.mark.parametrize("task", FIVE)
def test_objects_are_the_shapes_pybullet_built(bridge: Bridge, task: str) -> None:
    bridge.reset_scene(load_task(task), 0)
    world, gt = bridge.world, bridge.truth
    assert world is not None and gt is not None
    assert [o["name"] for o in gt["objects"]] == STEP_OBJECTS[task]
    for obj in gt["objects"]:
        sb = world.bodies[obj["name"]]
        assert set(obj) == OBJECT_KEYS | ({"articulation"} if sb.door_joint is not None else set())
        assert all(set(p) == PART_KEYS for p in obj["parts"])
        assert obj["movable"] == (sb.placed.spec.mass > 0)  # type: ignore[union-attr]
        assert np.allclose(m_of(obj["pose"]), world.object_pose(obj["name"]), atol=1e-9)
        check_link(world.client, sb.body, -1, obj["parts"])
        if sb.door_joint is not None:
            art = obj["articulation"]
            assert set(art) == ARTICULATION_KEYS and art["angle"] == 0.0 and math.isclose(np.linalg.norm(art["hinge_axis"]), 1.0)
            check_link(world.client, sb.body, sb.door_joint, art["parts"])
            # At another angle the link's parts are reported where pybullet has them.
            world.set_door_angle(obj["name"], 0.3)
            opened = truth.object_geometry(world, obj["name"])["articulation"]
            assert opened["angle"] == pytest.approx(0.3) and opened["hinge_point"] == pytest.approx(art["hinge_point"])
            check_link(world.client, sb.body, sb.door_joint, opened["parts"])
            # The door turns about the published hinge: every part keeps its distance to the axis.
            c, a = np.array(art["hinge_point"]), np.array(art["hinge_axis"])
            for before, after in zip(art["parts"], opened["parts"]):
                def off(p: dict) -> float:
                    v = np.array(p["pose"]["translation"]) - c
                    return float(np.linalg.norm(v - a * (a @ v)))
                assert off(before) == pytest.approx(off(after), abs=1e-6)
            world.set_door_angle(obj["name"], 0.0)


@pytest.mark.parametrize("task", FIVE)
def test_steps_have_exactly_the_rust_fields_and_the_judge_constants(bridge: Bridge, task: str) -> None:
    bridge.reset_scene(load_task(task), 1)
    gt = bridge.truth
    assert gt is not None and set(gt) == {"task", "trial", "steps", "objects", "judge"}
    assert gt["judge"] == {"contact_tolerance_m": world_module.PENETRATION_TOL_M, "joint_step": actuation.MAX_STEP_RAD}
    assert gt["judge"] == {"contact_tolerance_m": 0.005, "joint_step": 0.03}
    scene = bridge.world.trial.scene  # type: ignore[union-attr]
    for spec, step in zip(scene.steps, gt["steps"]):
        place = spec.primitive in ("place", "throw")
        assert set(step) == STEP_KEYS | ({"held", "release"} if place else set()) | {"reference_base"}, step.keys()
        assert step["free_yaw"] == spec.free_yaw
        # The scene's reference base as a world pose: the scripted demo's "good" pose.
        assert spec.reference_base is not None
        reference = step["reference_base"]
        assert (reference["x"], reference["y"], reference["yaw"]) == base_for(bridge.world, spec_index(scene, spec), "good", gt)  # type: ignore[arg-type]
        assert math.isclose(math.remainder(reference["yaw"] - step["approach_yaw"] - math.pi, 2 * math.pi), 0.0, abs_tol=1e-12)
        assert np.allclose(m_of(step["object_pose"]), bridge.world.object_pose(spec.object))  # type: ignore[union-attr]
    json.dumps(gt, allow_nan=False)


def spec_index(scene: Scene, spec: object) -> int:
    return list(scene.steps).index(spec)  # type: ignore[arg-type]


def test_a_step_without_reference_base_has_none_and_a_bad_one_is_an_error() -> None:
    step = {"object": "b", "part": "p", "sub_instruction": "s", "primitive": "place",
            "motion": {"type": "place", "held": "a", "point": [0, 0, 0.2]}, "success": {"type": "placed", "target": "b"}}
    assert parse_scene(_scene_with_step(step), "t.json").steps[1].reference_base is None
    for bad, needle in (({"reach_m": 0.6}, "missing"), ({"reach_m": 0.6, "lateral_m": "left"}, "finite"),
                        ({"reach_m": 0.6, "lateral_m": 0.1, "yaw": 0}, "unknown")):
        with pytest.raises(SceneError, match=rf"t\.json: steps\[1\]\.reference_base.*{needle}"):
            parse_scene(_scene_with_step({**step, "reference_base": bad}), "t.json")


PLACE_TASKS = ["move_pot", "mug_on_shelf", "throw_can"]


@pytest.mark.parametrize("task", PLACE_TASKS)
@pytest.mark.parametrize("trial", [0, 7])
def test_place_steps_release_the_held_object_at_the_point(bridge: Bridge, task: str, trial: int) -> None:
    bridge.reset_scene(load_task(task), trial)
    world, gt = bridge.world, bridge.truth
    assert world is not None and gt is not None
    pick, place = gt["steps"]
    spec = world.trial.scene.steps[1]
    assert place["grasps"] == [] and place["motion"] == [] and place["held"] == spec.motion["held"] == pick["object"]
    assert place["free_yaw"] is True  # the default of a place / throw step
    above, at = (m_of(p) for p in place["release"])
    assert np.allclose(above[:3, :3], at[:3, :3]) and np.allclose(above[:3, 3] - at[:3, 3], [0, 0, 0.06])
    assert np.allclose(at[:3, 2], [0, 0, 1]), "the held object stays upright"
    assert place["affordance_point"] == pytest.approx(at[:3, 3].tolist())
    target = world.object_pose(spec.object)
    if spec.motion.get("frame") == "support":
        support = world.object_pose(world.bodies[spec.object].placed.spec.on)  # type: ignore[union-attr,arg-type]
        point = target[:3, 3] + support[:3, :3] @ np.array(spec.motion["point"])
    else:
        point = (target @ np.array([*spec.motion["point"], 1.0]))[:3]
    assert np.allclose(at[:3, 3], point)
    # Nominal yaw: holding the object by its grasp 0, the hand reaches in along the -front.
    object_from_grasp = np.linalg.inv(m_of(pick["object_pose"])) @ m_of(pick["grasps"][0])
    hand = at @ object_from_grasp
    ref = hand[:3, 2] if math.hypot(hand[0, 2], hand[1, 2]) > 0.5 else hand[:3, 0]
    toward = math.atan2(ref[1], ref[0]) - (place["approach_yaw"] + math.pi)
    assert abs(math.remainder(toward, 2 * math.pi)) < 1e-9


def test_support_frame_affordance_point_is_the_release_point_not_the_target_frame(bridge: Bridge) -> None:
    """move_pot's release point is an offset in the table's frame: the old affordance point put
    that offset in the mug's frame (a different point where the mug's yaw differs from the table's)."""
    bridge.reset_scene(load_task("move_pot"), 0)
    world, gt = bridge.world, bridge.truth
    assert world is not None and gt is not None
    spec = world.trial.scene.steps[1]
    in_target_frame = (world.object_pose(spec.object) @ np.array([*spec.motion["point"], 1.0]))[:3]
    assert np.linalg.norm(np.array(gt["steps"][1]["affordance_point"]) - in_target_frame) > 0.01


# ---------------------------------------------------------------- free yaw

def _scene_with_step(step: dict) -> dict:
    return {"task": "t", "instruction": "i", "initial_base": {},
            "objects": [{"name": "a", "pose": {}, "mass": 0.2, "parts": [{"name": "p", "shape": "box", "size": [0.1, 0.1, 0.1]}]},
                        {"name": "b", "pose": {}, "parts": [{"name": "p", "shape": "box", "size": [0.3, 0.3, 0.1]}]}],
            "steps": [{"object": "a", "part": "p", "sub_instruction": "s", "primitive": "pick", "motion": {"type": "lift", "height_m": 0.1},
                       "success": {"type": "lifted"}, "grasps": [{"position": [0, 0, 0.05], "approach": [-1, 0, 0], "up": [0, 0, 1]}]},
                      step]}


@pytest.mark.parametrize("primitive", ["place", "throw"])
def test_free_yaw_defaults_from_the_primitive(primitive: str) -> None:
    step = {"object": "b", "part": "p", "sub_instruction": "s", "primitive": primitive,
            "motion": {"type": "place", "held": "a", "point": [0, 0, 0.2]}, "success": {"type": "placed", "target": "b"}}
    scene = parse_scene(_scene_with_step(step), "t.json")
    assert [s.free_yaw for s in scene.steps] == [False, True] == [FREE_YAW_DEFAULT["pick"], FREE_YAW_DEFAULT[primitive]]
    scene = parse_scene(_scene_with_step({**step, "free_yaw": False}), "t.json")
    assert scene.steps[1].free_yaw is False
    assert FREE_YAW_DEFAULT == {"pick": False, "place": True, "throw": True, "open_revolute": False, "open_drop_down": False}
    assert load_task("throw_can").steps[0].free_yaw is True and len(load_task("throw_can").steps[0].grasps) == 1
    assert [s.free_yaw for s in load_task("open_cabinet").steps] == [False]


@pytest.mark.parametrize("value", ["yes", 1, None, [True]])
def test_a_non_bool_free_yaw_names_the_file_and_field(value: object) -> None:
    step = {"object": "b", "part": "p", "sub_instruction": "s", "primitive": "place", "free_yaw": value,
            "motion": {"type": "place", "held": "a", "point": [0, 0, 0.2]}, "success": {"type": "placed", "target": "b"}}
    with pytest.raises(SceneError, match=r"t\.json: steps\[1\]\.free_yaw"):
        parse_scene(_scene_with_step(step), "t.json")


def test_a_place_step_must_release_what_an_earlier_step_picks() -> None:
    step = {"object": "b", "part": "p", "sub_instruction": "s", "primitive": "place",
            "motion": {"type": "place", "held": "b", "point": [0, 0, 0.2]}, "success": {"type": "placed", "target": "b"}}
    with pytest.raises(SceneError, match=r"t\.json: steps\[1\]\.motion\.held"):
        parse_scene(_scene_with_step(step), "t.json")


def _pick_turned_by_50_deg(bridge: Bridge, scene: Scene) -> dict:
    """Resets throw_can trial 0 of ``scene``, stands at the reference base and executes a pick
    (pre-grasp, grasp with attach, lift) planned for grasp 0 turned by 50 deg about the can's
    axis; returns the outcome."""
    bridge.reset_scene(scene, 0)
    world, ex = bridge.world, bridge.actuator
    assert world is not None and ex is not None
    assert ex.move_base(*base_for(world, 0, "good", bridge.truth)).ok
    g0 = truth.world_grasps(world, scene.steps[0])[0]
    turned = truth.about_vertical(world.object_pose("can")[:3, 3], math.radians(50.0)) @ g0
    rng, start, waypoints = np.random.default_rng(0), world.robot.joints(), []
    for pose, extra in _targets_for_grasp(world, scene.steps[0], turned):
        q, score = solve_ik(world, pose, rng)
        assert score < 0.02, "the scripted IK reaches every pose of the turned pick"
        world.robot.set_joints(ARM_JOINTS, q)
        waypoints.append({"positions": [float(v) for v in q], **extra})
        if "attach" in extra:
            hand = world.robot.world_from_grasp()
            assert np.linalg.norm(hand[:3, 3] - turned[:3, 3]) < 0.005 and hand[:3, 2] @ turned[:3, 2] > math.cos(math.radians(2))
    world.robot.set_joints(ARM_JOINTS, start)
    return json.loads(bridge.handle(wire.encode_json({"type": "execute", "request_id": 3, "step": 0, "trajectory": {
        "joint_names": list(ARM_JOINTS), "waypoints": waypoints}}))[-1][2])


def test_a_grasp_turned_50_deg_about_the_can_attaches_only_when_the_yaw_is_free(bridge: Bridge) -> None:
    scene = load_task("throw_can")
    free = _pick_turned_by_50_deg(bridge, scene)
    assert free["success"] is True and free["measured"]["lift_height_m"] >= 0.08, free
    # The same step with a fixed yaw (the same trial: steps do not change the sampling): the
    # hand is 43 deg off grasp 0 (50 deg about the vertical of an approach tilted 30 deg down).
    fixed_scene = dataclasses.replace(scene, steps=(dataclasses.replace(scene.steps[0], free_yaw=False),) + scene.steps[1:])
    fixed = _pick_turned_by_50_deg(bridge, fixed_scene)
    assert fixed["success"] is False and fixed["failure"]["kind"] == "unreachable", fixed
    found = re.search(r"([0-9.]+) deg from the nearest grasp pose of the can body \(tolerance", fixed["failure"]["detail"])
    assert found is not None and 41.0 < float(found.group(1)) < 45.0, fixed["failure"]["detail"]
