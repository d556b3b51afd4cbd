//! `dataflow bench projection`: medians of the keypoint clusterer's k-means on the masked pixels
//! of a 1280x720 frame and of the two renderers (with and without PNG encoding).
//!
//! The frame is a capture of the pybullet sim bridge when `frame_dir` is given (see
//! `scripts/capture_pybullet_frame.py`), else the synthetic cabinet scene at 1280x720. The JSON
//! names which.

use std::path::Path;
use std::time::Instant;

use dataflow_api::geometry::Cell;
use dataflow_api::messages::sensor::{CameraInfo, DepthView, Image, Mask, MaskView, OccupancyGrid, Pose2};

use crate::affordance_rgb::{ArrowDrawing, RgbFrame};
use crate::captured::CapturedFrame;
use crate::keypoints::{ClusterConfig, FeatureExtractor, FeatureFrame, SensorFeatures, cluster_keypoints};
use crate::kmeans::spherical_kmeans;
use crate::operators::{ArrowRenderer, ArrowRendererConfig, RenderInputs};
use dataflow_synthetic::cabinet::{SceneSpec, render};

struct BenchFrame {
    source: String,
    camera: CameraInfo,
    rgb: Image,
    depth: Vec<u8>,
    depth_size: (u32, u32),
    mask: Mask,
    occupancy: OccupancyGrid,
    base: Pose2,
    footprint: Vec<Cell>,
    centroid: [f64; 2],
    points_mean: [f64; 3],
}

fn load(frame_dir: Option<&Path>) -> Result<BenchFrame, String> {
    Ok(match frame_dir {
        Some(dir) => {
            let f = CapturedFrame::load(dir)?;
            let depth = f.depth_bytes();
            BenchFrame {
                source: format!("pybullet capture {} ({}, object `{}`)", dir.display(), f.task.task, f.object),
                depth_size: (f.depth.width, f.depth.height),
                camera: f.camera,
                rgb: f.rgb,
                depth,
                mask: f.mask,
                occupancy: f.occupancy,
                base: f.base,
                footprint: f.footprint,
                centroid: f.centroid,
                points_mean: f.points_mean,
            }
        }
        None => {
            let spec = SceneSpec { width: 1280, height: 720, focal_px: 1160.0, ..SceneSpec::default() };
            let f = render(&spec);
            let depth = f.depth_bytes();
            BenchFrame {
                source: "synthetic cabinet scene 1280x720 (no capture given)".into(),
                depth_size: (f.depth.width, f.depth.height),
                camera: f.camera,
                rgb: f.rgb,
                depth,
                mask: f.mask,
                occupancy: f.occupancy,
                base: spec.base,
                footprint: f.footprint,
                centroid: f.centroid,
                points_mean: f.points_mean,
            }
        }
    })
}

/// CPU time of the calling thread, seconds: on a shared, loaded machine it varies far less
/// than wall time.
fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec; CLOCK_THREAD_CPUTIME_ID is always supported on Linux.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

/// Median wall time and median thread CPU time of `runs` calls (after one warm-up), ms.
fn median_ms(runs: usize, mut f: impl FnMut() -> Result<(), String>) -> Result<serde_json::Value, String> {
    f()?;
    let (mut wall, mut cpu) = (Vec::with_capacity(runs), Vec::with_capacity(runs));
    for _ in 0..runs {
        let (t, c) = (Instant::now(), thread_cpu_s());
        f()?;
        cpu.push((thread_cpu_s() - c) * 1e3);
        wall.push(t.elapsed().as_secs_f64() * 1e3);
    }
    wall.sort_by(f64::total_cmp);
    cpu.sort_by(f64::total_cmp);
    Ok(serde_json::json!({ "wall_p50_ms": wall[runs / 2], "cpu_p50_ms": cpu[runs / 2] }))
}

/// Runs the benchmark; `runs` timed repetitions per figure (after one warm-up).
pub fn bench_projection(frame_dir: Option<&Path>, runs: usize) -> Result<serde_json::Value, String> {
    let runs = runs.max(1);
    let b = load(frame_dir)?;
    let depth = DepthView::metres(b.depth_size.0, b.depth_size.1, &b.depth);
    let mask = MaskView {
        width: b.mask.width,
        height: b.mask.height,
        pixel_count: b.mask.pixel_count(),
        bbox: b.mask.bbox(),
        data: &b.mask.data,
    };
    let ff = FeatureFrame { rgb: b.rgb.as_view(), depth, camera: &b.camera };
    let features = SensorFeatures::default();

    // k-means alone on every masked pixel with valid depth (features computed once).
    let pixels: Vec<[u32; 2]> = (0..b.mask.data.len())
        .filter(|&i| b.mask.data[i] != 0 && b.camera.depth_is_valid(depth.at(i)))
        .map(|i| [(i % b.mask.width as usize) as u32, (i / b.mask.width as usize) as u32])
        .collect();
    let mut feats = Vec::new();
    features.extract(&ff, &pixels, &mut feats).map_err(|e| e.to_string())?;
    let dim = features.dim();
    for row in feats.chunks_exact_mut(dim) {
        let n = row.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
        row.iter_mut().for_each(|x| *x /= n);
    }
    let mut iterations = 0;
    let kmeans_all_ms = median_ms(runs, || {
        iterations = spherical_kmeans(&feats, dim, 20, 50, 7).iterations;
        Ok(())
    })?;

    let peer = sklearn_peer(&feats, dim, iterations, runs.min(7));

    // The whole clusterer (features, k-means, representatives, pruning, annotation) with the
    // default config (at most 20 000 pixels), and without subsampling.
    let default_cfg = ClusterConfig::default();
    let all_cfg = ClusterConfig { max_pixels: 0, ..ClusterConfig::default() };
    let mut kept = 0;
    let clusterer_ms = median_ms(runs, || {
        kept = cluster_keypoints(&ff, &mask, &features, &default_cfg, 7)
            .map_err(|e| e.to_string())?
            .keypoints
            .keypoints
            .len();
        Ok(())
    })?;
    let clusterer_all_ms = median_ms(runs.min(5), || {
        cluster_keypoints(&ff, &mask, &features, &all_cfg, 7).map(|_| ()).map_err(|e| e.to_string())
    })?;

    let inputs = RenderInputs {
        frame: RgbFrame { rgb: b.rgb.as_view(), depth, camera: &b.camera },
        occupancy: &b.occupancy,
        base: &b.base,
        footprint_cells: &b.footprint,
        centroid: b.centroid,
        target_point_in_world: b.points_mean,
    };
    let core = ArrowRenderer { config: ArrowRendererConfig::default() };
    let arrows = core.arrows(&inputs).map_err(|e| e.to_string())?;
    let candidates: Vec<(u32, [f64; 2])> =
        (1..=20).map(|i| (i, [b.centroid[0] - 0.05 * i as f64, b.centroid[1]])).collect();
    let layout_ms = median_ms(runs, || core.arrows(&inputs).map(|_| ()).map_err(|e| e.to_string()))?;
    let rgb_ms = median_ms(runs, || {
        core.rgb(&inputs, &arrows, ArrowDrawing { numbered: true, selected: Some(6) })
            .map(|_| ())
            .map_err(|e| e.to_string())
    })?;
    let rgb_png_ms = median_ms(runs, || {
        let r = core
            .rgb(&inputs, &arrows, ArrowDrawing { numbered: true, selected: Some(6) })
            .map_err(|e| e.to_string())?;
        r.canvas.encode_png().map(|_| ()).map_err(|e| e.to_string())
    })?;
    let map_ms = median_ms(runs, || {
        core.obstacle_map(&inputs, &arrows, Some(6), &candidates).map(|_| ()).map_err(|e| e.to_string())
    })?;
    let map_png_ms = median_ms(runs, || {
        let m = core.obstacle_map(&inputs, &arrows, Some(6), &candidates).map_err(|e| e.to_string())?;
        m.canvas.encode_png().map(|_| ()).map_err(|e| e.to_string())
    })?;

    Ok(serde_json::json!({
        "benchmark": "projection",
        "note": "medians of wall time and of the thread's CPU time (the machine is shared); release build",
        "frame": b.source,
        "image": [b.camera.width, b.camera.height],
        "runs": runs,
        "masked_pixels": b.mask.pixel_count(),
        "masked_pixels_valid_depth": pixels.len(),
        "kmeans_all_masked_pixels": kmeans_all_ms,
        "kmeans_iterations": iterations,
        "kmeans_k": 20,
        "kmeans_peer": peer,
        "feature_backend": SensorFeatures::NAME,
        "clusterer": clusterer_ms,
        "clusterer_max_pixels": default_cfg.max_pixels,
        "clusterer_all_pixels": clusterer_all_ms,
        "keypoints_kept": kept,
        "arrow_layout": layout_ms,
        "affordance_rgb": rgb_ms,
        "affordance_rgb_with_png": rgb_png_ms,
        "obstacle_map_plus": map_ms,
        "obstacle_map_plus_with_png": map_png_ms,
        "obstacle_map_px": core.config.map.image_px,
    }))
}

/// The same k-means (k = 20, k-means++, one init, Lloyd, the same number of iterations, no
/// tolerance) in scikit-learn on the same unit feature vectors (Euclidean k-means on unit
/// vectors, the usual stand-in for cosine k-means), timed in the same run. `None` fields and a
/// reason when the project's `.venv` or scikit-learn is missing.
fn sklearn_peer(feats: &[f32], dim: usize, iterations: usize, runs: usize) -> serde_json::Value {
    let python = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
    if !python.exists() {
        return serde_json::json!({ "peer": "scikit-learn KMeans", "p50_ms": null, "reason": format!("{} not found", python.display()) });
    }
    let data = std::env::temp_dir().join(format!("bench_projection_features_{}.f32", std::process::id()));
    let bytes: Vec<u8> = feats.iter().flat_map(|v| v.to_le_bytes()).collect();
    if let Err(e) = std::fs::write(&data, bytes) {
        return serde_json::json!({ "peer": "scikit-learn KMeans", "p50_ms": null, "reason": e.to_string() });
    }
    let script = format!(
        "import numpy as np, time, json\n\
         from sklearn.cluster import KMeans\n\
         x = np.fromfile({path:?}, dtype='<f4').reshape(-1, {dim})\n\
         times = []\n\
         for i in range({runs} + 1):\n\
         \x20   t = time.perf_counter()\n\
         \x20   KMeans(n_clusters=20, init='k-means++', n_init=1, max_iter={iterations}, tol=0.0, algorithm='lloyd', random_state=7).fit(x)\n\
         \x20   times.append((time.perf_counter() - t) * 1e3)\n\
         times = sorted(times[1:])\n\
         print(json.dumps({{'p50_ms': times[len(times) // 2]}}))\n",
        path = data.display().to_string(),
    );
    let out = std::process::Command::new(&python).arg("-c").arg(script).env("OMP_NUM_THREADS", "1").output();
    let _ = std::fs::remove_file(&data);
    match out {
        Ok(o) if o.status.success() => {
            let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap_or(serde_json::Value::Null);
            serde_json::json!({ "peer": "scikit-learn KMeans (lloyd, 1 thread)", "p50_ms": v["p50_ms"], "iterations": iterations })
        }
        Ok(o) => {
            serde_json::json!({ "peer": "scikit-learn KMeans", "p50_ms": null, "reason": String::from_utf8_lossy(&o.stderr).lines().last().unwrap_or("").to_string() })
        }
        Err(e) => serde_json::json!({ "peer": "scikit-learn KMeans", "p50_ms": null, "reason": e.to_string() }),
    }
}
