//! `dataflow bench ros2`: a 1280x720 rgb8 + 16UC1 depth pair from CDR into our messages
//! (`Image` and `DepthImage` as `ros2-bag-sensors` and `ros2-bridge` send them: views of the
//! payload, the depth in its millimetres), against `rosbags`' deserialiser on the same payloads
//! (made by `rosbags`: `bench/rosbags_peer.py`), same run. Target (issue 17): ours >= 10x
//! faster at p50.
//!
//! Also measured, so that nothing is hidden by the comparison: writing the pair's bodies into a
//! frame buffer (the one copy a send makes, into the shared-memory sample), and the conversion
//! this crate made before the views (pixels copied, millimetres to f32 metres).

use std::borrow::Cow;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use dataflow_api::EncodeAs;
use dataflow_api::messages::sensor::{DepthImage, Image};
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

    let decode_pair = || -> Result<_, String> {
        let (_, _, rgb) = rgb_image("rgb", 0, &rgb_cdr).map_err(|e| e.to_string())?;
        let img: msg::Image<'_> = decode(&depth_cdr).map_err(|e| e.to_string())?;
        let depth = depth_image("depth", &img).map_err(|e| e.to_string())?;
        Ok((rgb, depth))
    };
    let (rgb, depth) = decode_pair()?;
    if !(matches!(rgb.pixels, Cow::Borrowed(_)) && matches!(depth.pixels, Cow::Borrowed(_))) {
        return Err("the bench pair was converted, not read in place".into());
    }
    let frame_len = EncodeAs::<Image>::encode_as(&rgb.view()).map_err(|e| e.to_string())?.len()
        + EncodeAs::<DepthImage>::encode_as(&depth.view()).map_err(|e| e.to_string())?.len();

    let mut ours_ms = Vec::with_capacity(samples);
    let mut frame_ms = Vec::with_capacity(samples);
    let mut converted_ms = Vec::with_capacity(samples);
    let mut frame = vec![0u8; frame_len];
    let mut checksum = 0u64;
    for _ in 0..samples {
        // CDR -> our messages (what is sent).
        let t = Instant::now();
        let (rgb, depth) = decode_pair()?;
        let (rgb, depth) = (rgb.view(), depth.view());
        let decode_ms = t.elapsed().as_secs_f64() * 1e3;
        ours_ms.push(decode_ms);
        checksum = checksum.wrapping_add(rgb.data[12345] as u64 + depth.at(54321).to_bits() as u64);

        // The send's one copy: both bodies into one frame buffer (as into the loaned sample).
        let t = Instant::now();
        let rgb_body = EncodeAs::<Image>::encode_as(&rgb).map_err(|e| e.to_string())?;
        let depth_body = EncodeAs::<DepthImage>::encode_as(&depth).map_err(|e| e.to_string())?;
        let (a, b) = frame.split_at_mut(rgb_body.len());
        rgb_body.write_into(a);
        depth_body.write_into(b);
        frame_ms.push(t.elapsed().as_secs_f64() * 1e3);
        checksum = checksum.wrapping_add(frame[frame_len / 2] as u64);

        // Before the views: owned copies, millimetres converted to f32 metres.
        let t = Instant::now();
        let owned_rgb = rgb.to_owned();
        let owned_depth = depth.to_owned();
        converted_ms.push(decode_ms + t.elapsed().as_secs_f64() * 1e3);
        checksum = checksum.wrapping_add(owned_rgb.data[1] as u64 + owned_depth.data[2].to_bits() as u64);
    }
    let rosbags_p50 = peer["rosbags_p50_ms"].as_f64().ok_or("rosbags peer JSON lacks rosbags_p50_ms")?;
    let ours_p50 = median(ours_ms);
    let frame_p50 = median(frame_ms);
    let converted_p50 = median(converted_ms);
    let ratio = rosbags_p50 / ours_p50;
    Ok(json!({
        "setting": "1280x720 rgb8 + 16UC1 depth (4.6 MB of CDR, made by rosbags) decoded as a pair",
        "ours_p50_ms": ours_p50,
        "ours_what": "CDR -> our Image (rgb8) + DepthImage (16UC1 millimetres) as ros2-bag-sensors and ros2-bridge send them: header fields checked, pixels viewed in the payload",
        "rosbags_p50_ms": rosbags_p50,
        "rosbags_what": "rosbags Typestore.deserialize_cdr of both (numpy views of the pixels, no conversion)",
        "ratio": ratio,
        "ours_into_frame_p50_ms": frame_p50,
        "ours_into_frame_what": "both bodies written into one frame buffer: the copy a send makes, into the shared-memory sample (not part of decoding; rosbags has no counterpart)",
        "frame_bytes": frame_len,
        "ours_converted_p50_ms": converted_p50,
        "ours_converted_what": "before the views (this crate until now): CDR -> owned Image (pixels copied) + DepthImage (f32 metres)",
        "converted_ratio": rosbags_p50 / converted_p50,
        "samples": samples,
        "peer": peer,
        "checksum": checksum,
        "target": { "ratio_min": 10.0 },
        "meets_target": ratio >= 10.0,
    }))
}
