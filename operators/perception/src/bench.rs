//! Benchmark programs (`dataflow bench <name>`, or `cargo run --release -p dataflow-perception
//! --example bench_<name>`). Each returns a JSON summary; the caller writes it to
//! `target/bench/<name>.json`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use dataflow_api::geometry::GridFrame;
use dataflow_api::message::Decode;
use dataflow_api::messages::sensor::{CELL_OCCUPIED, CameraInfo, DepthImage, DepthView, MaskView, OccupancyGrid};
use serde_json::json;

use crate::backproject::{Backprojector, SurfaceSettings};
use crate::local_map::obstacles;
use dataflow_synthetic::ray::{Scene, Shape};

/// Options of [`bench_backproject`].
#[derive(Debug, Clone)]
pub struct BackprojectBench {
    pub width: u32,
    pub height: u32,
    /// Timed repetitions of each implementation.
    pub repetitions: usize,
    /// The Python interpreter with numpy. `None`: `$DATAFLOW_PYTHON`, else the workspace's
    /// `.venv/bin/python`; an error if neither exists.
    pub python: Option<PathBuf>,
}

impl Default for BackprojectBench {
    fn default() -> Self {
        BackprojectBench { width: 1280, height: 720, repetitions: 200, python: None }
    }
}

/// The numpy peer script, shipped in this crate.
pub fn numpy_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/backproject_numpy.py")
}

fn find_python(explicit: &Option<PathBuf>) -> Result<PathBuf, String> {
    if let Some(p) = explicit {
        return Ok(p.clone());
    }
    if let Some(p) = std::env::var_os("DATAFLOW_PYTHON") {
        return Ok(PathBuf::from(p));
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
    if venv.exists() {
        return Ok(venv);
    }
    Err(format!("no Python for the numpy peer: set DATAFLOW_PYTHON or create {}", venv.display()))
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 }
}

/// The benchmark frame: floor, a box and a wall seen from a tilted head camera; the upper rows
/// see nothing (depth 0) and every 101st pixel is NaN, so validity checks are exercised.
pub fn benchmark_scene(width: u32, height: u32) -> (Scene, Vec<f32>) {
    let mut scene = Scene::looking_down(width, height, 0.35);
    scene.camera.world_from_base = dataflow_api::messages::sensor::Pose3::from_translation_yaw([0.4, -0.3, 0.0], 0.3);
    scene.shapes.push(Shape::Floor);
    scene.shapes.push(Shape::Box { min: [2.0, -0.5, 0.0], max: [2.6, 0.3, 0.8] });
    scene.shapes.push(Shape::Plane { normal: [-1.0, 0.0, 0.0], offset: -4.5 });
    let (mut depth, _) = scene.render();
    for (i, d) in depth.data.iter_mut().enumerate() {
        if i % 101 == 0 {
            *d = f32::NAN;
        }
        if (i / width as usize) < height as usize / 8 {
            *d = 0.0;
        }
    }
    (scene, depth.data)
}

/// Times back-projection of a full frame (every valid pixel to the world frame) by our
/// [`Backprojector::full_frame`] and by a vectorised numpy implementation of the same maths
/// (`bench/backproject_numpy.py`), in the same run on the same depth and camera, and checks
/// that both give the same points within 1e-4 m.
///
/// JSON: `ours_p50_ms`, `numpy_p50_ms`, `ratio` (numpy / ours), sample counts, the frame size,
/// valid / invalid counts, the largest difference between the two point sets, and the targets;
/// also `masked_p50_ms`: our masked path (the box's pixels -> points, footprint R_t, c_t), and
/// `surface_p50_ms`: the perceived surface (the full frame back-projected and binned onto the
/// 200 x 200 map at 0.05 m in one pass, highest point per cell, then each occupied cell's
/// column checked; `surface_over_full_frame_p50_ms` is that minus the full-frame median), with
/// the surface's cell counts.
pub fn bench_backproject(opts: &BackprojectBench) -> Result<serde_json::Value, String> {
    let python = find_python(&opts.python)?;
    let (scene, depth) = benchmark_scene(opts.width, opts.height);
    let cam = &scene.camera;
    let bytes: Vec<u8> = depth.iter().flat_map(|d| d.to_le_bytes()).collect();
    let view = DepthView::metres(opts.width, opts.height, &bytes);

    // Ours.
    let mut bp = Backprojector::new();
    bp.full_frame(&view, cam).map_err(|e| e.to_string())?; // warm-up: ray table, buffers
    let mut ours_ms = Vec::with_capacity(opts.repetitions);
    for _ in 0..opts.repetitions {
        let t0 = Instant::now();
        let frame = bp.full_frame(&view, cam).map_err(|e| e.to_string())?;
        std::hint::black_box(frame.points.len());
        ours_ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let frame = bp.full_frame(&view, cam).map_err(|e| e.to_string())?;
    let (ours_points, ours_invalid) = (frame.points.to_vec(), frame.invalid_count);

    // Ours, masked path (the box's pixels, with the footprint on a 200 x 200 map at 0.05 m).
    let (_, hits) = scene.render();
    let mask: Vec<u8> =
        hits.iter().zip(&depth).map(|(h, d)| (matches!(h, Some(h) if h.shape == 1) && d.is_finite()) as u8).collect();
    let mask_view = MaskView { width: opts.width, height: opts.height, pixel_count: 0, bbox: None, data: &mask };
    let grid = GridFrame { width: 200, height: 200, resolution: 0.05, origin_x: -5.0, origin_y: -5.0 };
    let mut masked_ms = Vec::with_capacity(opts.repetitions);
    let mut footprint_cells = 0;
    let mut masked_points = 0;
    for _ in 0..opts.repetitions {
        let t0 = Instant::now();
        let out = bp.object("box", &view, &mask_view, cam, &grid).map_err(|e| e.to_string())?;
        masked_ms.push(t0.elapsed().as_secs_f64() * 1e3);
        (footprint_cells, masked_points) = (out.footprint.cells.len(), out.points.len());
    }

    // Ours, the perceived surface on the same map (one pass: back-projection and binning; then the column checks).
    let settings = SurfaceSettings::default();
    bp.surface(&view, cam, &grid, &settings).map_err(|e| e.to_string())?; // warm-up: buffers
    let mut surface_ms = Vec::with_capacity(opts.repetitions);
    for _ in 0..opts.repetitions {
        let t0 = Instant::now();
        let s = bp.surface(&view, cam, &grid, &settings).map_err(|e| e.to_string())?;
        std::hint::black_box(s.point_count);
        surface_ms.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    let s = bp.surface(&view, cam, &grid, &settings).map_err(|e| e.to_string())?;
    let count = |v: u8| s.grid.cells.iter().filter(|&&c| c == v).count();
    let surface_summary = json!({
        "cells_occupied": count(dataflow_api::messages::sensor::CELL_OCCUPIED),
        "cells_floor": count(dataflow_api::messages::sensor::CELL_FREE),
        "cells_unknown": count(dataflow_api::messages::sensor::CELL_UNKNOWN),
        "cells_top_unmeasured": s.unmeasured_top_count,
        "cells_top_raised": s.raised_count,
        "points_binned": s.point_count,
        "points_outside_map": s.outside_map_count,
        "points_below_floor": s.below_floor_count,
    });

    // numpy, in a child process, on the same frame.
    let dir = std::env::temp_dir().join(format!(
        "bench_backproject_{}_{}",
        std::process::id(),
        Instant::now().elapsed().as_nanos()
    ));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let result = (|| {
        let world_from_camera = cam.world_from_camera();
        let (lo, hi) = cam.depth_bounds_f32();
        let cam_json = json!({
            "width": cam.width, "height": cam.height, "fx": cam.fx, "fy": cam.fy, "cx": cam.cx, "cy": cam.cy,
            "depth_lo_f32": lo, "depth_hi_f32": hi,
            "rotation": world_from_camera.rotation_matrix(), "translation": world_from_camera.translation,
        });
        let (cam_path, depth_path, out_path) = (dir.join("camera.json"), dir.join("depth.f32"), dir.join("points.f32"));
        std::fs::write(&cam_path, cam_json.to_string()).map_err(|e| e.to_string())?;
        std::fs::write(&depth_path, &bytes).map_err(|e| e.to_string())?;
        let out = Command::new(&python)
            .arg(numpy_script())
            .args([&cam_path, &depth_path, &out_path])
            .arg(opts.repetitions.to_string())
            .output()
            .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
        if !out.status.success() {
            return Err(format!("numpy peer failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr)));
        }
        let peer: serde_json::Value = serde_json::from_slice(&out.stdout)
            .map_err(|e| format!("numpy peer printed no JSON ({e}): {}", String::from_utf8_lossy(&out.stdout)))?;
        let numpy_points: Vec<f32> = std::fs::read(&out_path)
            .map_err(|e| e.to_string())?
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect();
        Ok((peer, numpy_points))
    })();
    let _ = std::fs::remove_dir_all(&dir);
    let (peer, numpy_points) = result?;

    if numpy_points.len() != ours_points.len() * 3 {
        return Err(format!("numpy gave {} points, ours {}", numpy_points.len() / 3, ours_points.len()));
    }
    let max_abs_diff =
        ours_points.iter().flatten().zip(&numpy_points).map(|(a, b)| (a - b).abs() as f64).fold(0.0, f64::max);
    if max_abs_diff.is_nan() || max_abs_diff > 1e-4 {
        return Err(format!("ours and numpy disagree: largest coordinate difference {max_abs_diff} m > 1e-4 m"));
    }
    let numpy_p50 = peer["numpy_p50_ms"].as_f64().ok_or("numpy peer JSON lacks numpy_p50_ms")?;
    let ours_p50 = median(ours_ms.clone());
    let ours_min = ours_ms.iter().copied().fold(f64::INFINITY, f64::min);
    let ratio = numpy_p50 / ours_p50;
    Ok(json!({
        "benchmark": "backproject",
        "what": "full-frame depth back-projection to world points (validity check, rays, rotation, translation, compaction)",
        "width": opts.width,
        "height": opts.height,
        "ours_p50_ms": ours_p50,
        "ours_min_ms": ours_min,
        "ours_samples": ours_ms.len(),
        "ours_threads": 1,
        "numpy_p50_ms": numpy_p50,
        "numpy_min_ms": peer["numpy_min_ms"],
        "numpy_samples": peer["numpy_samples"],
        "numpy_version": peer["numpy_version"],
        "ratio": ratio,
        // Less sensitive to other load on a shared machine than the medians' ratio.
        "ratio_of_minima": peer["numpy_min_ms"].as_f64().map(|m| m / ours_min),
        "load_average_1m": std::fs::read_to_string("/proc/loadavg").ok().and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok()),
        "valid_points": ours_points.len(),
        "masked_p50_ms": median(masked_ms),
        "masked_points": masked_points,
        "masked_footprint_cells": footprint_cells,
        "surface_p50_ms": median(surface_ms.clone()),
        "surface_min_ms": surface_ms.iter().copied().fold(f64::INFINITY, f64::min),
        "surface_over_full_frame_p50_ms": median(surface_ms) - ours_p50,
        "surface": surface_summary,
        "invalid_pixels": ours_invalid,
        "max_abs_diff_m": max_abs_diff,
        "target": { "ours_p50_ms_max": 2.0, "ratio_min": 3.0 },
        "meets_target": ours_p50 <= 2.0 && ratio >= 3.0,
        "profile": if cfg!(debug_assertions) { "debug" } else { "release" },
    }))
}

// ---------------------------------------------------------------- surface

/// Perceived obstacle heights against the ground truth, on one grid.
#[derive(Debug, Clone, PartialEq)]
pub struct HeightComparison {
    /// Cells the map has occupied.
    pub occupied: usize,
    /// Of those, the cells the surface saw above the floor.
    pub seen_above_floor: usize,
    /// Of those, the cells whose perceived height is measured (finite).
    pub measured: usize,
    /// Perceived minus true height (metres) of each occupied cell where both are finite.
    pub errors_m: Vec<f64>,
}

/// Compares the `obstacles` built from `surface` on `map` with `map`'s own heights layer (the
/// simulator's ground truth). An error if the map has no heights or the grids differ.
pub fn compare_heights(map: &OccupancyGrid, surface: &OccupancyGrid) -> Result<HeightComparison, String> {
    let truth = map.heights.as_ref().ok_or("the map has no heights layer (no ground truth to compare with)")?;
    let obstacles = obstacles(map, surface).map_err(|e| e.to_string())?;
    let perceived = obstacles.heights.as_ref().expect("obstacles carry heights");
    let occupied: Vec<usize> = (0..map.cells.len()).filter(|&i| map.cells[i] == CELL_OCCUPIED).collect();
    Ok(HeightComparison {
        occupied: occupied.len(),
        seen_above_floor: occupied.iter().filter(|&&i| surface.cells[i] == CELL_OCCUPIED).count(),
        measured: occupied.iter().filter(|&&i| perceived[i].is_finite()).count(),
        errors_m: occupied
            .iter()
            .filter(|&&i| perceived[i].is_finite() && truth[i].is_finite())
            .map(|&i| (perceived[i] - truth[i]) as f64)
            .collect(),
    })
}

/// Options of [`bench_surface`].
#[derive(Debug, Clone)]
pub struct SurfaceBench {
    pub width: u32,
    pub height: u32,
    /// Trials per task (their first observations are the frames).
    pub trials: u32,
    /// Timed repetitions of the surface per frame.
    pub repetitions: usize,
    /// As in [`BackprojectBench::python`].
    pub python: Option<PathBuf>,
}

impl Default for SurfaceBench {
    fn default() -> Self {
        SurfaceBench { width: 1280, height: 720, trials: 3, repetitions: 5, python: None }
    }
}

/// The frame script, shipped in this crate.
pub fn surface_frames_script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/surface_frames.py")
}

fn decode_file<M: Decode>(path: &Path) -> Result<M, String> {
    let body = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    M::decode_body(&body).map_err(|e| format!("{}: {e}", path.display()))
}

fn error_summary(errors: &[f64], comparisons: &[&HeightComparison]) -> serde_json::Value {
    let abs: Vec<f64> = errors.iter().map(|e| e.abs()).collect();
    let p95 = {
        let mut a = abs.clone();
        a.sort_by(f64::total_cmp);
        a.get(((a.len() as f64 * 0.95).ceil() as usize).saturating_sub(1)).copied()
    };
    json!({
        "occupied": comparisons.iter().map(|c| c.occupied).sum::<usize>(),
        "seen_above_floor": comparisons.iter().map(|c| c.seen_above_floor).sum::<usize>(),
        "measured": comparisons.iter().map(|c| c.measured).sum::<usize>(),
        "compared": errors.len(),
        "median_abs_error_m": (!abs.is_empty()).then(|| median(abs.clone())),
        "p95_abs_error_m": p95,
        "lower_by_more_than_5cm": errors.iter().filter(|&&e| e < -0.05).count(),
        "higher_by_more_than_5cm": errors.iter().filter(|&&e| e > 0.05).count(),
        "worst_lower_m": errors.iter().copied().fold(0.0, f64::min),
    })
}

/// Perceived obstacle heights on the simulator's own frames: for the first observation of
/// each trial of every task (`bench/surface_frames.py` runs the bridge), the surface of the
/// depth frame on the bridge's occupancy grid, turned into `obstacles` and compared, cell by
/// cell, with the bridge's ground-truth heights (its vertical ray casts). Both with the
/// checked tops (the default) and with the raw highest point, to show what the check removes.
///
/// JSON: per task and in total, the occupied cells, those seen above the floor, those with a
/// measured height, the error figures (median and 95th percentile of |perceived - true|, the
/// cells more than 5 cm under or over the truth, the worst under), `surface_p50_ms` and
/// `surface_raw_p50_ms` (without the column checks).
pub fn bench_surface(opts: &SurfaceBench) -> Result<serde_json::Value, String> {
    let python = find_python(&opts.python)?;
    let dir = std::env::temp_dir().join(format!(
        "bench_surface_{}_{}",
        std::process::id(),
        Instant::now().elapsed().as_nanos()
    ));
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    let result = (|| {
        let out = Command::new(&python)
            .arg(surface_frames_script())
            .arg(&dir)
            .args([opts.width.to_string(), opts.height.to_string(), opts.trials.to_string()])
            .output()
            .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
        if !out.status.success() {
            return Err(format!("surface_frames.py failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr)));
        }
        let listing: serde_json::Value = serde_json::from_slice(&out.stdout).map_err(|e| {
            format!("surface_frames.py printed no JSON ({e}): {}", String::from_utf8_lossy(&out.stdout))
        })?;
        let frames = listing["frames"].as_array().ok_or("surface_frames.py JSON lacks frames")?.clone();
        let mut bp = Backprojector::new();
        let checked = SurfaceSettings::default();
        let raw = SurfaceSettings { check_tops: false, ..checked };
        let (mut timings, mut raw_timings) = (Vec::new(), Vec::new());
        let mut rows = Vec::new();
        for f in &frames {
            let (task, trial) =
                (f["task"].as_str().ok_or("frame without task")?.to_string(), f["trial"].as_u64().unwrap_or(0));
            let frame_dir = PathBuf::from(f["dir"].as_str().ok_or("frame without dir")?);
            let depth: DepthImage = decode_file(&frame_dir.join("depth.bin"))?;
            let camera: CameraInfo = decode_file(&frame_dir.join("camera_info.bin"))?;
            let map: OccupancyGrid = decode_file(&frame_dir.join("occupancy.bin"))?;
            let bytes: Vec<u8> = depth.data.iter().flat_map(|d| d.to_le_bytes()).collect();
            let view = DepthView::metres(depth.width, depth.height, &bytes);
            let grid = GridFrame::of(&map);
            let err = |e: crate::backproject::BackprojectError| format!("{task} trial {trial}: {e}");
            for _ in 0..opts.repetitions {
                let t0 = Instant::now();
                std::hint::black_box(bp.surface(&view, &camera, &grid, &checked).map_err(err)?.point_count);
                timings.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            for _ in 0..opts.repetitions {
                let t0 = Instant::now();
                std::hint::black_box(bp.surface(&view, &camera, &grid, &raw).map_err(err)?.point_count);
                raw_timings.push(t0.elapsed().as_secs_f64() * 1e3);
            }
            let surface = bp.surface(&view, &camera, &grid, &checked).map_err(err)?.grid.clone();
            let raw_surface = bp.surface(&view, &camera, &grid, &raw).map_err(err)?.grid.clone();
            rows.push((task, compare_heights(&map, &surface)?, compare_heights(&map, &raw_surface)?));
        }
        Ok((listing, timings, raw_timings, rows))
    })();
    let _ = std::fs::remove_dir_all(&dir);
    let (listing, timings, raw_timings, rows) = result?;

    let mut per_task = serde_json::Map::new();
    let tasks: Vec<String> =
        listing["tasks"].as_array().into_iter().flatten().filter_map(|t| t.as_str().map(String::from)).collect();
    let summarise = |filter: &dyn Fn(&str) -> bool| {
        let chosen: Vec<&(String, HeightComparison, HeightComparison)> =
            rows.iter().filter(|(t, _, _)| filter(t)).collect();
        let checked: Vec<&HeightComparison> = chosen.iter().map(|(_, c, _)| c).collect();
        let raw: Vec<&HeightComparison> = chosen.iter().map(|(_, _, r)| r).collect();
        let errors: Vec<f64> = checked.iter().flat_map(|c| c.errors_m.iter().copied()).collect();
        let raw_errors: Vec<f64> = raw.iter().flat_map(|c| c.errors_m.iter().copied()).collect();
        json!({ "frames": chosen.len(), "checked_tops": error_summary(&errors, &checked), "raw_highest_point": error_summary(&raw_errors, &raw) })
    };
    for t in &tasks {
        per_task.insert(t.clone(), summarise(&|x: &str| x == t));
    }
    Ok(json!({
        "benchmark": "surface",
        "what": "perceived obstacle heights (backproject surface -> local-map obstacles) on the simulator's reset frames, against the bridge's ground-truth heights layer",
        "width": opts.width,
        "height": opts.height,
        "trials_per_task": opts.trials,
        "seed": listing["seed"],
        "total": summarise(&|_: &str| true),
        "per_task": per_task,
        "surface_p50_ms": (!timings.is_empty()).then(|| median(timings.clone())),
        "surface_samples": timings.len(),
        // Without the column checks: one pass of back-projection and binning.
        "surface_raw_p50_ms": (!raw_timings.is_empty()).then(|| median(raw_timings.clone())),
        "load_average_1m": std::fs::read_to_string("/proc/loadavg").ok().and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok()),
        "profile": if cfg!(debug_assertions) { "debug" } else { "release" },
    }))
}
