//! The perceived surface of one recorded frame, against the map it was recorded with:
//! `cargo run --release -p dataflow-perception --example surface_of_frame -- DEPTH.bin CAMERA_INFO.json OCCUPANCY.bin [OUT.png]`
//! (message bodies, e.g. `/executor/depth`, `/executor/camera_info`, `/executor/occupancy` of
//! a recording). Prints JSON: the surface's counts, how its cells agree with the map's, and,
//! when the map has a heights layer (the simulator's ground truth), the height errors on the
//! cells both measured. With OUT.png, draws the obstacles' heights, 4 pixels per cell, y up
//! (occupied: orange 0 m .. yellow 2 m, red NaN; free: dark blue-grey seen floor, grey unseen,
//! green where the camera saw something above the floor that the map does not have).

use dataflow_api::geometry::GridFrame;
use dataflow_api::message::Decode;
use dataflow_api::messages::sensor::{
    CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, CameraInfo, DepthImage, DepthView, OccupancyGrid,
};
use dataflow_perception::backproject::{Backprojector, SurfaceSettings};
use dataflow_perception::bench::compare_heights;
use dataflow_perception::local_map::obstacles;
use serde_json::json;

fn main() {
    if let Err(e) = run() {
        eprintln!("surface_of_frame: {e}");
        std::process::exit(1);
    }
}

fn read(path: &str) -> Result<Vec<u8>, String> {
    std::fs::read(path).map_err(|e| format!("{path}: {e}"))
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    v.sort_by(f64::total_cmp);
    (!v.is_empty()).then(|| v[v.len() / 2])
}

fn run() -> Result<(), String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [depth, camera, map] = [0, 1, 2].map(|i| args.get(i).cloned());
    let (Some(depth), Some(camera), Some(map)) = (depth, camera, map) else {
        return Err("usage: surface_of_frame DEPTH.bin CAMERA_INFO.json OCCUPANCY.bin [OUT.png]".into());
    };
    let depth = DepthImage::decode_body(&read(&depth)?).map_err(|e| e.to_string())?;
    let camera = CameraInfo::decode_body(&read(&camera)?).map_err(|e| e.to_string())?;
    let map = OccupancyGrid::decode_body(&read(&map)?).map_err(|e| e.to_string())?;
    let bytes: Vec<u8> = depth.data.iter().flat_map(|d| d.to_le_bytes()).collect();
    let view = DepthView::metres(depth.width, depth.height, &bytes);
    let frame = GridFrame::of(&map);
    let mut bp = Backprojector::new();
    let s = bp.surface(&view, &camera, &frame, &SurfaceSettings::default()).map_err(|e| e.to_string())?;
    let counts = json!({
        "points_binned": s.point_count, "invalid": s.invalid_count, "outside_map": s.outside_map_count,
        "below_floor": s.below_floor_count, "top_unmeasured": s.unmeasured_top_count, "top_raised": s.raised_count,
    });
    let surface = s.grid.clone();
    let obs = obstacles(&map, &surface).map_err(|e| e.to_string())?;
    let oh = obs.heights.as_ref().expect("the obstacles have heights");
    let n = map.cells.len();
    let pairs = |m: u8, p: u8| (0..n).filter(|&i| map.cells[i] == m && surface.cells[i] == p).count();
    let mut agreement = serde_json::Map::new();
    for (mn, m) in [("map_free", CELL_FREE), ("map_occupied", CELL_OCCUPIED), ("map_unknown", CELL_UNKNOWN)] {
        for (pn, p) in [("seen_floor", CELL_FREE), ("seen_above_floor", CELL_OCCUPIED), ("unseen", CELL_UNKNOWN)] {
            agreement.insert(format!("{mn}/{pn}"), json!(pairs(m, p)));
        }
    }
    let occupied: Vec<usize> = (0..n).filter(|&i| map.cells[i] == CELL_OCCUPIED).collect();
    let measured = occupied.iter().filter(|&&i| oh[i].is_finite()).count();
    let truth = match map.heights {
        None => serde_json::Value::Null,
        Some(_) => {
            let c = compare_heights(&map, &surface)?;
            let err = &c.errors_m;
            json!({
                "cells_both_measured": err.len(),
                "median_abs_error_m": median(err.iter().map(|e| e.abs()).collect()),
                "median_error_m": median(err.clone()),
                "cells_perceived_lower_by_more_than_5cm": err.iter().filter(|&&e| e < -0.05).count(),
                "cells_perceived_higher_by_more_than_5cm": err.iter().filter(|&&e| e > 0.05).count(),
                "worst_lower_m": err.iter().copied().fold(0.0, f64::min),
            })
        }
    };
    let heights: Vec<f64> = occupied.iter().filter(|&&i| oh[i].is_finite()).map(|&i| oh[i] as f64).collect();
    let summary = json!({
        "frame": [depth.width, depth.height],
        "map": [map.width, map.height, map.resolution],
        "surface": counts,
        "agreement": agreement,
        "obstacles": {
            "occupied": occupied.len(), "occupied_measured": measured,
            "median_measured_height_m": median(heights.clone()),
            "max_measured_height_m": heights.iter().copied().fold(f64::NAN, f64::max),
            // (x, y, height) of every measured occupied cell, at its centre.
            "measured_cells": occupied.iter().filter(|&&i| oh[i].is_finite()).map(|&i| {
                let [x, y] = frame.cell_center(frame.cell_at(i));
                [(x * 1000.0).round() / 1000.0, (y * 1000.0).round() / 1000.0, (oh[i] as f64 * 1000.0).round() / 1000.0]
            }).collect::<Vec<_>>(),
        },
        "against_ground_truth_heights": truth,
    });
    println!("{}", serde_json::to_string_pretty(&summary).expect("JSON"));
    if let Some(out) = args.get(3) {
        let (w, h, k) = (map.width, map.height, 4);
        let img = image::RgbImage::from_fn(w * k, h * k, |x, y| {
            // Row 0 of the image at the top = the map's last row (y up).
            let i = (h - 1 - y / k) as usize * w as usize + (x / k) as usize;
            match (obs.cells[i], oh[i], surface.cells[i]) {
                (CELL_OCCUPIED, z, _) if z.is_nan() => image::Rgb([200, 0, 0]),
                (CELL_OCCUPIED, z, _) => {
                    let g = (z / 2.0 * 255.0).clamp(0.0, 255.0) as u8;
                    image::Rgb([255, g, 0])
                }
                (CELL_FREE, _, CELL_OCCUPIED) => image::Rgb([0, 200, 0]),
                (CELL_FREE, _, CELL_FREE) => image::Rgb([60, 60, 90]),
                _ => image::Rgb([128, 128, 128]),
            }
        });
        img.save(out).map_err(|e| format!("{out}: {e}"))?;
    }
    Ok(())
}
