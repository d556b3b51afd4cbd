//! `dataflow bench ros2`: a 1280x720 rgb8 + 16UC1 depth pair from CDR into our messages
//! (`Image`, `DepthImage` in metres: what `ros2-bag-sensors` sends), against `rosbags`'
//! deserialiser on the same payloads (made by `rosbags`: `bench/rosbags_peer.py`), same run.
//! Target (issue 17): ours >= 10x faster at p50.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use serde_json::json;

use crate::bag::{depth_image, rgb_image};
use crate::cdr::decode;
use crate::msg;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 { v[n / 2] } else { (v[n / 2 - 1] + v[n / 2]) / 2.0 }
}

fn python() -> Result<PathBuf, String> {
    if let Some(p) = std::env::var_os("DATAFLOW_PYTHON") {
        return Ok(PathBuf::from(p));
    }
    let venv = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../.venv/bin/python");
    if venv.exists() {
        return Ok(venv);
    }
    Err(format!("no Python for the rosbags peer: set DATAFLOW_PYTHON or create {}", venv.display()))
}

/// Runs the bench: `samples` decodes of the pair each side.
pub fn bench_ros2(samples: usize) -> Result<serde_json::Value, String> {
    let samples = samples.max(3);
    let dir = std::env::temp_dir().join(format!("dataflow-bench-ros2-{}", std::process::id()));
    std::fs::create_dir_all(&dir).map_err(|e| e.to_string())?;
    let peer = (|| {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("bench/rosbags_peer.py");
        let python = python()?;
        let out = Command::new(&python)
            .arg(&script)
            .arg(&dir)
            .arg(samples.to_string())
            .output()
            .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
        if !out.status.success() {
            return Err(format!("rosbags peer failed ({}): {}", out.status, String::from_utf8_lossy(&out.stderr)));
        }
        let peer: serde_json::Value = serde_json::from_slice(&out.stdout).map_err(|e| format!("rosbags peer: {e}"))?;
        let rgb = std::fs::read(dir.join("rgb.cdr")).map_err(|e| e.to_string())?;
        let depth = std::fs::read(dir.join("depth.cdr")).map_err(|e| e.to_string())?;
        Ok((peer, rgb, depth))
    })();
    let _ = std::fs::remove_dir_all(&dir);
    let (peer, rgb_cdr, depth_cdr) = peer?;

    let mut ours_ms = Vec::with_capacity(samples);
    let mut checksum = 0u64;
    for _ in 0..samples {
        let t = Instant::now();
        let (_, _, rgb) = rgb_image("rgb", 0, &rgb_cdr).map_err(|e| e.to_string())?;
        let img: msg::Image<'_> = decode(&depth_cdr).map_err(|e| e.to_string())?;
        let depth = depth_image("depth", &img).map_err(|e| e.to_string())?;
        ours_ms.push(t.elapsed().as_secs_f64() * 1e3);
        checksum = checksum.wrapping_add(rgb.data[12345] as u64 + depth.data[54321].to_bits() as u64);
    }
    // The same pair, decoded views only (no copy of the pixels, no metres): what CDR costs.
    let mut views_ms = Vec::with_capacity(samples);
    for _ in 0..samples {
        let t = Instant::now();
        let a: msg::Image<'_> = decode(&rgb_cdr).map_err(|e| e.to_string())?;
        let b: msg::Image<'_> = decode(&depth_cdr).map_err(|e| e.to_string())?;
        views_ms.push(t.elapsed().as_secs_f64() * 1e3);
        checksum = checksum.wrapping_add(a.data.len() as u64 + b.data.len() as u64);
    }
    let rosbags_p50 = peer["rosbags_p50_ms"].as_f64().ok_or("rosbags peer JSON lacks rosbags_p50_ms")?;
    let ours_p50 = median(ours_ms);
    let views_p50 = median(views_ms);
    let ratio = rosbags_p50 / ours_p50;
    Ok(json!({
        "setting": "1280x720 rgb8 + 16UC1 depth (6.6 MB of CDR, made by rosbags) decoded as a pair",
        "ours_p50_ms": ours_p50,
        "ours_what": "CDR -> our Image (rgb8, rows copied) + DepthImage (16UC1 mm -> f32 m): the messages ros2-bag-sensors sends",
        "ours_views_p50_ms": views_p50,
        "ours_views_what": "CDR -> borrowed ROS 2 Image views only (header fields, pixels not copied)",
        "rosbags_p50_ms": rosbags_p50,
        "rosbags_what": "rosbags Typestore.deserialize_cdr of both (numpy views of the pixels, no conversion)",
        "ratio": ratio,
        "views_ratio": rosbags_p50 / views_p50,
        "samples": samples,
        "peer": peer,
        "checksum": checksum,
        "target": { "ratio_min": 10.0 },
        "meets_target": ratio >= 10.0,
    }))
}
