"""Renders one frame of a recording's 3-D scene to a PNG, offline, from its Foxglove view
channels only (what a viewer's 3-D panel draws), so that the README can show what a run looks
like:

    .venv/bin/python scripts/render_scene.py REC.mcap OUT.png [--width W --height H]

The frame is the scene at the first validated robot (`/<ik>/robot/foxglove`): the obstacle
map (`foxglove.Grid`: occupied cells dark), the target's back-projected points
(`foxglove.PointCloud`, coloured by height), the 12 direction arrows and the last round's
candidates and placement (`foxglove.SceneUpdate`: arrows, spheres, cylinders), and the robot
posed by the IK validator (its triangle lists, flat-shaded). Texts are left out (no font here).

A small z-buffered rasteriser in numpy (the venv's pinned packages only; PNG by
`sim_bridge/png.py`): a perspective camera behind and above the chosen base, looking at the
target.
"""

from __future__ import annotations

import argparse
import base64
import json
import math
import struct
import sys
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from sim_bridge.png import write_png  # noqa: E402

BACKGROUND = np.array([34, 36, 42], np.float64)


def quat_to_matrix(q: dict) -> np.ndarray:
    x, y, z, w = q["x"], q["y"], q["z"], q["w"]
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def pose_apply(pose: dict, points: np.ndarray) -> np.ndarray:
    p = pose["position"]
    return points @ quat_to_matrix(pose["orientation"]).T + np.array([p["x"], p["y"], p["z"]])


class Camera:
    """A pinhole camera at `eye` looking at `target`, z up."""

    def __init__(self, eye, target, width, height, fov_deg=50.0):
        self.eye = np.asarray(eye, float)
        forward = np.asarray(target, float) - self.eye
        forward /= np.linalg.norm(forward)
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        self.rot = np.stack([right, -up, forward])  # camera x right, y down, z forward
        self.f = 0.5 * width / math.tan(math.radians(fov_deg) / 2)
        self.width, self.height = width, height

    def project(self, world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) world points -> (N, 2) pixels and (N,) depths (<= 0: behind)."""
        c = (world - self.eye) @ self.rot.T
        z = c[:, 2]
        safe = np.where(z > 1e-6, z, 1e-6)
        px = np.stack([self.f * c[:, 0] / safe + self.width / 2, self.f * c[:, 1] / safe + self.height / 2], axis=1)
        return px, z


class Canvas:
    def __init__(self, camera: Camera):
        self.cam = camera
        self.rgb = np.tile(BACKGROUND, (camera.height, camera.width, 1))
        self.depth = np.full((camera.height, camera.width), np.inf)

    def triangles(self, world: np.ndarray, tris: np.ndarray, colour, alpha=1.0, shade=True):
        """Fills triangles (indices into `world`) with z-buffering; flat Lambert shading."""
        px, z = self.cam.project(world)
        light = np.array([0.4, -0.3, 0.85])
        light /= np.linalg.norm(light)
        colour = np.asarray(colour, float)
        h, w = self.depth.shape
        for a, b, c in tris:
            if min(z[a], z[b], z[c]) <= 0.05:
                continue
            p0, p1, p2 = px[a], px[b], px[c]
            x0, x1 = int(max(0, math.floor(min(p0[0], p1[0], p2[0])))), int(min(w - 1, math.ceil(max(p0[0], p1[0], p2[0]))))
            y0, y1 = int(max(0, math.floor(min(p0[1], p1[1], p2[1])))), int(min(h - 1, math.ceil(max(p0[1], p1[1], p2[1]))))
            if x0 > x1 or y0 > y1:
                continue
            area = (p1[0] - p0[0]) * (p2[1] - p0[1]) - (p2[0] - p0[0]) * (p1[1] - p0[1])
            if abs(area) < 1e-9:
                continue
            ys, xs = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
            xs = xs + 0.5
            ys = ys + 0.5
            w0 = ((p1[0] - xs) * (p2[1] - ys) - (p2[0] - xs) * (p1[1] - ys)) / area
            w1 = ((p2[0] - xs) * (p0[1] - ys) - (p0[0] - xs) * (p2[1] - ys)) / area
            w2 = 1.0 - w0 - w1
            inside = (w0 >= 0) & (w1 >= 0) & (w2 >= 0)
            if not inside.any():
                continue
            depth = w0 * z[a] + w1 * z[b] + w2 * z[c]
            region = self.depth[y0 : y1 + 1, x0 : x1 + 1]
            visible = inside & (depth < region)
            if not visible.any():
                continue
            tint = colour
            if shade:
                n = np.cross(world[b] - world[a], world[c] - world[a])
                norm = np.linalg.norm(n)
                lambert = abs(n @ light) / norm if norm > 0 else 1.0
                tint = colour * (0.45 + 0.55 * lambert)
            target = self.rgb[y0 : y1 + 1, x0 : x1 + 1]
            target[visible] = alpha * tint + (1 - alpha) * target[visible]
            if alpha >= 0.99:
                region[visible] = depth[visible]

    def points(self, world: np.ndarray, colours: np.ndarray, radius=1):
        px, z = self.cam.project(world)
        h, w = self.depth.shape
        for (x, y), d, col in zip(px, z, colours):
            if d <= 0.05:
                continue
            xi, yi = int(x), int(y)
            ys, xs = slice(max(0, yi - radius), min(h, yi + radius + 1)), slice(max(0, xi - radius), min(w, xi + radius + 1))
            region = self.depth[ys, xs]
            if region.size == 0:
                continue
            nearer = d < region
            self.rgb[ys, xs][nearer] = col
            region[nearer] = d


def box(centre, half, yaw=0.0):
    """Vertices and triangles of a box (half sizes), turned by `yaw` about z."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    v = signs * np.asarray(half, float)
    c, s = math.cos(yaw), math.sin(yaw)
    v = v @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]).T + np.asarray(centre, float)
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [t for a, b, c_, d in faces for t in ((a, b, c_), (a, c_, d))]
    return v, np.array(tris)


def disc(centre, radius, z, n=32):
    angles = np.linspace(0, 2 * math.pi, n, endpoint=False)
    rim = np.stack([centre[0] + radius * np.cos(angles), centre[1] + radius * np.sin(angles), np.full(n, z)], axis=1)
    v = np.vstack([[centre[0], centre[1], z], rim])
    tris = np.array([(0, 1 + i, 1 + (i + 1) % n) for i in range(n)])
    return v, tris


def colour_of(c: dict) -> np.ndarray:
    return 255.0 * np.array([c["r"], c["g"], c["b"]])


def read_frame(path: Path) -> dict:
    """The latest view message of each kind up to the first validated robot."""
    latest: dict[str, dict] = {}
    with open(path, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=True):
            topic = channel.topic
            if not topic.endswith("/foxglove") or topic.endswith("/camera_info/foxglove"):
                continue
            body = json.loads(message.data)
            if topic.endswith("/robot/foxglove"):
                latest["robot"] = body
                break
            for key, suffix in [
                ("grid", "/sim/occupancy/foxglove"),
                ("cloud", "/backproject/points/foxglove"),
                ("arrows", "/arrows/foxglove"),
                ("candidates", "/candidates/foxglove"),
                ("placement", "/placement/foxglove"),
            ]:
                if topic.endswith(suffix):
                    latest[key] = body
    missing = {"robot", "grid", "cloud", "arrows", "candidates", "placement"} - latest.keys()
    if missing:
        raise SystemExit(f"{path}: no {', '.join(sorted(missing))} view before the first validated robot")
    return latest


def render(frame: dict, width: int, height: int) -> np.ndarray:
    placement = frame["placement"]["entities"][0]
    base = next(c for c in placement.get("cylinders", []))["pose"]["position"]
    cloud = frame["cloud"]
    data = base64.b64decode(cloud["data"])
    points = np.array(struct.unpack(f"<{len(data) // 4}f", data), float).reshape(-1, 3)
    points = pose_apply(cloud["pose"], points)
    target = points.mean(axis=0) if len(points) else np.array([base["x"], base["y"], 0.5])
    # Beside, a little behind and above the base, looking between it and the target.
    to_target = np.array([target[0] - base["x"], target[1] - base["y"]])
    to_target /= max(np.linalg.norm(to_target), 1e-6)
    side = np.array([-to_target[1], to_target[0]])
    eye_xy = np.array([base["x"], base["y"]]) - 1.2 * to_target + 2.8 * side
    look = 0.5 * (target + np.array([base["x"], base["y"], 0.4]))
    canvas = Canvas(Camera([eye_xy[0], eye_xy[1], 2.9], look, width, height))

    # The floor around the scene, then the occupied cells of the obstacle map as low blocks.
    grid = frame["grid"]
    cols = grid["column_count"]
    cells = np.frombuffer(base64.b64decode(grid["data"]), np.uint8)
    rows = len(cells) // cols
    size = grid["cell_size"]["x"]
    origin = grid["pose"]["position"]
    floor, tris = box([look[0], look[1], -0.01], [4.0, 4.0, 0.01])
    canvas.triangles(floor, tris, [70, 74, 82], shade=False)
    for r in range(rows):
        for c in range(cols):
            if cells[r * cols + c] >= 50:
                x, y = origin["x"] + (c + 0.5) * size, origin["y"] + (r + 0.5) * size
                if abs(x - look[0]) < 4 and abs(y - look[1]) < 4:
                    v, t = box([x, y, 0.02], [size / 2, size / 2, 0.02])
                    canvas.triangles(v, t, [120, 60, 60])

    # The arrows on the floor: each shaft a thin box along its pose's x axis.
    for a in frame["arrows"]["entities"][0].get("arrows", []):
        length = a["shaft_length"]
        if length <= 0:
            continue
        q = a["pose"]["orientation"]
        yaw = 2 * math.atan2(q["z"], q["w"])
        p = a["pose"]["position"]
        centre = [p["x"] + 0.5 * length * math.cos(yaw), p["y"] + 0.5 * length * math.sin(yaw), 0.03]
        v, t = box(centre, [0.5 * length, max(a["shaft_diameter"], 0.02) / 2, 0.005], yaw)
        canvas.triangles(v, t, colour_of(a["color"]), shade=False)

    # The chosen base (its disc) and the candidates of the last round (small boxes for spheres).
    for cyl in placement.get("cylinders", []):
        p = cyl["pose"]["position"]
        v, t = disc([p["x"], p["y"]], cyl["size"]["x"] / 2, 0.05)
        canvas.triangles(v, t, colour_of(cyl["color"]), alpha=0.6, shade=False)
    for s in frame["candidates"]["entities"][0].get("spheres", []):
        p = s["pose"]["position"]
        v, t = box([p["x"], p["y"], p["z"]], [s["size"]["x"] / 2] * 3)
        canvas.triangles(v, t, colour_of(s["color"]))

    # The robot as the validator posed it.
    for tri in frame["robot"]["entities"][0]["triangles"]:
        v = pose_apply(tri["pose"], np.array([[p["x"], p["y"], p["z"]] for p in tri["points"]], float))
        idx = np.array(tri["indices"], int).reshape(-1, 3)
        canvas.triangles(v, idx, colour_of(tri["color"]))

    # The target's points, coloured by height.
    heights = points[:, 2]
    span = max(float(np.ptp(heights)) if len(heights) else 1.0, 1e-6)
    u = ((heights - heights.min()) / span)[:, None] if len(heights) else np.zeros((0, 1))
    colours = (1 - u) * np.array([40, 200, 255]) + u * np.array([255, 240, 60])
    canvas.points(points, colours, radius=1)
    return np.clip(canvas.rgb, 0, 255).astype(np.uint8)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("recording", type=Path)
    ap.add_argument("out", type=Path)
    ap.add_argument("--width", type=int, default=960)
    ap.add_argument("--height", type=int, default=540)
    args = ap.parse_args()
    if not (16 <= args.width <= 4096 and 16 <= args.height <= 4096):
        raise SystemExit("--width and --height: 16 to 4096 pixels")
    image = render(read_frame(args.recording), args.width, args.height)
    write_png(args.out, image)
    print(f"{args.out}: {args.width}x{args.height}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
