"""Checks every trial of every task: it generates, loads without interpenetration (scene bodies
against each other deeper than 1 mm, the robot against any body deeper than 5 mm), and the
first step's target is visible from the initial view after coarse navigation.

Visibility rule: in a render of the head camera at the initial base pose (same field of view
as the 1280x720 camera, rendered at ``width x height``), the target object's segmentation mask
covers at least ``VISIBLE_FRACTION`` of the image (0.2 %: about 1800 pixels at 1280x720)."""

from __future__ import annotations

from dataclasses import dataclass

from . import sensors
from .robot import Robot
from .scene import DEFAULT_SEED, TRIALS_PER_TASK, Scene, generate_trial
from .world import build_world, robot_contacts, scene_interpenetrations

VISIBLE_FRACTION = 0.002


@dataclass
class TrialCheck:
    trial: int
    problems: list[str]

    @property
    def ok(self) -> bool:
        return not self.problems


def check_trial(client: int, robot: Robot, scene: Scene, trial: int, seed: int = DEFAULT_SEED,
                camera: sensors.CameraSpec = sensors.CameraSpec(320, 180)) -> TrialCheck:
    problems: list[str] = []
    t = generate_trial(scene, trial, seed)
    world = build_world(client, robot, t)
    try:
        for c in scene_interpenetrations(world):
            problems.append(f"{c.body_a} penetrates {c.body_b} by {c.depth:.4f} m")
        for c in robot_contacts(world):
            problems.append(f"robot penetrates {c.body_b} by {c.depth:.4f} m at the initial pose")
        frame = sensors.render(world, camera)
        target = scene.initial_base.get("object", scene.steps[0].object)
        fraction = float((frame.ids == frame.table[target]).mean())
        if fraction < VISIBLE_FRACTION:
            problems.append(f"target {target} covers {fraction:.4%} of the initial view (< {VISIBLE_FRACTION:.1%})")
    finally:
        world.remove()
    return TrialCheck(trial, problems)


def check_task(client: int, robot: Robot, scene: Scene, trials: int = TRIALS_PER_TASK,
               seed: int = DEFAULT_SEED) -> list[TrialCheck]:
    return [check_trial(client, robot, scene, i, seed) for i in range(trials)]
