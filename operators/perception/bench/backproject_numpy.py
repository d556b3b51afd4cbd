"""Peer for `bench_backproject`: the same back-projection maths, vectorised with numpy.

Reads a depth frame (raw little-endian f32, row-major) and a JSON file with the camera
(intrinsics, the valid depth bounds as f32, world_from_camera as a row-major rotation matrix
and a translation), back-projects every valid pixel to the world frame `repetitions` times and
prints one JSON object: the median and the sample count. Writes the points of the last run
(raw f32, N x 3) so the caller can check both implementations agree.

Maths (pixel centres at +0.5, optical frame x right, y down, z forward):
    ray_x(u) = (u + 0.5 - cx) / fx,  ray_y(v) = (v + 0.5 - cy) / fy      (precomputed once, like ours)
    valid    = lo <= d <= hi                                               (NaN fails both)
    p_cam    = d * [ray_x, ray_y, 1]  for valid pixels, row-major order
    p_world  = R p_cam + t

Usage: python backproject_numpy.py CAMERA.json DEPTH.f32 POINTS_OUT.f32 REPETITIONS
"""

import json
import sys
import time

import numpy as np


def backproject(depth, ray_x, ray_y, lo, hi, rotation, translation):
    valid = (depth >= lo) & (depth <= hi)
    d = depth[valid]
    rays_x = np.broadcast_to(ray_x[None, :], depth.shape)[valid]
    rays_y = np.broadcast_to(ray_y[:, None], depth.shape)[valid]
    p_cam = np.stack((rays_x * d, rays_y * d, d), axis=1)
    return p_cam @ rotation.T + translation, int(depth.size - d.size)


def main() -> None:
    camera_path, depth_path, out_path, repetitions = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
    with open(camera_path) as f:
        cam = json.load(f)
    w, h = cam["width"], cam["height"]
    depth = np.fromfile(depth_path, dtype="<f4").reshape(h, w)
    ray_x = ((np.arange(w, dtype=np.float64) + 0.5 - cam["cx"]) / cam["fx"]).astype(np.float32)
    ray_y = ((np.arange(h, dtype=np.float64) + 0.5 - cam["cy"]) / cam["fy"]).astype(np.float32)
    lo, hi = np.float32(cam["depth_lo_f32"]), np.float32(cam["depth_hi_f32"])
    rotation = np.asarray(cam["rotation"], dtype=np.float32)
    translation = np.asarray(cam["translation"], dtype=np.float32)

    backproject(depth, ray_x, ray_y, lo, hi, rotation, translation)  # warm-up
    times_ms = []
    for _ in range(repetitions):
        t0 = time.perf_counter()
        points, invalid = backproject(depth, ray_x, ray_y, lo, hi, rotation, translation)
        times_ms.append((time.perf_counter() - t0) * 1e3)
    np.ascontiguousarray(points, dtype="<f4").tofile(out_path)
    print(json.dumps({
        "numpy_p50_ms": float(np.median(times_ms)),
        "numpy_min_ms": float(np.min(times_ms)),
        "numpy_samples": len(times_ms),
        "numpy_points": int(points.shape[0]),
        "numpy_invalid": invalid,
        "numpy_version": np.__version__,
    }))


if __name__ == "__main__":
    main()
