"""pybullet peer of the `ik` benchmark: `calculateInverseKinematics` with random restarts.

Usage: bench_pybullet_ik.py TARGETS.json OUT.json
TARGETS.json: {"chain": [...], "tip_link": "...", "restarts": 10, "position_tolerance_m": ..,
"rotation_tolerance_rad": .., "seed": .., "targets": [{"translation": [..], "rotation_xyzw": [..],
"seed_q": [..]}, ...]} (tip-link poses in the base frame; base fixed at the world origin).
Each target: first attempt from `seed_q`, then restarts from seeded random joint vectors, each
attempt a `calculateInverseKinematics` call (joint limits given, 100 iterations) followed by
FK of the result and the same 5 mm / 5 deg test as ours. Times are wall time per target,
failures included. Writes {"success_rate", "p50_us", "mean_us", "n"}.
"""
import json
import math
import os
import random
import sys
import time

import pybullet as p

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "fixtures"))
import make_fk_fixture as fx  # noqa: E402  (stripped-URDF loading shared with the FK fixture)


def quat_angle(a, b):
    d = abs(sum(x * y for x, y in zip(a, b)))
    return 2.0 * math.acos(min(1.0, d))


def main():
    spec = json.load(open(sys.argv[1]))
    urdf = fx.find_urdf()
    path = fx.stripped_copy(urdf)
    try:
        p.connect(p.DIRECT)
        robot = p.loadURDF(path, useFixedBase=True, flags=0)
    finally:
        os.remove(path)
    joints, links, movable = {}, {}, []
    for i in range(p.getNumJoints(robot)):
        info = p.getJointInfo(robot, i)
        joints[info[1].decode()] = (i, info[8], info[9])
        links[info[12].decode()] = i
        if info[2] != p.JOINT_FIXED:
            movable.append(info[1].decode())
    chain = spec["chain"]
    tip = links[spec["tip_link"]]
    lower = [joints[n][1] if n in chain else -1e9 for n in movable]
    upper = [joints[n][2] if n in chain else 1e9 for n in movable]
    ranges = [u - l if n in chain else 2e9 for n, l, u in zip(movable, lower, upper)]
    rest = [0.0] * len(movable)
    rng = random.Random(spec["seed"])
    tol_p, tol_r = spec["position_tolerance_m"], spec["rotation_tolerance_rad"]
    times, ok = [], 0
    for t in spec["targets"]:
        start = time.perf_counter()
        solved = False
        for attempt in range(spec["restarts"] + 1):
            seed = t["seed_q"] if attempt == 0 else [rng.uniform(joints[n][1], joints[n][2]) for n in chain]
            for n, v in zip(chain, seed):
                p.resetJointState(robot, joints[n][0], v)
            sol = p.calculateInverseKinematics(robot, tip, t["translation"], t["rotation_xyzw"],
                                               lowerLimits=lower, upperLimits=upper, jointRanges=ranges,
                                               restPoses=rest, maxNumIterations=100, residualThreshold=1e-5)
            q = [sol[movable.index(n)] for n in chain]
            q = [min(max(v, joints[n][1]), joints[n][2]) for n, v in zip(chain, q)]
            for n, v in zip(chain, q):
                p.resetJointState(robot, joints[n][0], v)
            st = p.getLinkState(robot, tip, computeForwardKinematics=True)
            dp = math.dist(st[4], t["translation"])
            if dp <= tol_p and quat_angle(st[5], t["rotation_xyzw"]) <= tol_r:
                solved = True
                break
        times.append((time.perf_counter() - start) * 1e6)
        ok += solved
    times.sort()
    n = len(times)
    out = {"n": n, "success_rate": ok / n if n else None, "p50_us": times[n // 2] if n else None,
           "mean_us": sum(times) / n if n else None, "restarts": spec["restarts"]}
    json.dump(out, open(sys.argv[2], "w"))


if __name__ == "__main__":
    main()
