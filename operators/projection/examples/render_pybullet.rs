//! Renders every projection image from a frame captured from the pybullet sim bridge:
//!
//!     .venv/bin/python operators/projection/scripts/capture_pybullet_frame.py /tmp/frame open_cabinet 0
//!     cargo run --release -p dataflow-projection --example render_pybullet -- /tmp/frame OUT_DIR
//!
//! "A" is the arrow nearest the scene's ground-truth approach direction (standing in for the
//! VLM's choice), and the numbered candidates are illustrative points 0.7 m from the true
//! affordance point inside the fan: this example shows the images, it does not run the method.

use std::path::PathBuf;

use dataflow_api::geometry::GridFrame;
use dataflow_api::messages::projection::nearest_arrow;
use dataflow_api::messages::sensor::{CELL_FREE, DepthView, MaskView};
use dataflow_projection::affordance_rgb::{ArrowDrawing, RgbFrame, render_candidates_rgb};
use dataflow_projection::arrows::Variant;
use dataflow_projection::captured::CapturedFrame;
use dataflow_projection::keypoints::{ClusterConfig, FeatureFrame, SensorFeatures, cluster_keypoints};
use dataflow_projection::operators::{ArrowRenderer, ArrowRendererConfig, RenderInputs};

fn main() -> Result<(), String> {
    let args: Vec<String> = std::env::args().collect();
    let (dir, out) = match &args[..] {
        [_, dir, out] => (PathBuf::from(dir), PathBuf::from(out)),
        _ => return Err("usage: render_pybullet CAPTURE_DIR OUT_DIR".into()),
    };
    let f = CapturedFrame::load(&dir)?;
    std::fs::create_dir_all(&out).map_err(|e| e.to_string())?;
    let depth = f.depth_bytes();
    let frame = RgbFrame {
        rgb: f.rgb.as_view(),
        depth: DepthView::metres(f.depth.width, f.depth.height, &depth),
        camera: &f.camera,
    };
    let inputs = RenderInputs {
        frame,
        occupancy: &f.occupancy,
        base: &f.base,
        footprint_cells: &f.footprint,
        centroid: f.centroid,
        target_point_in_world: f.points_mean,
    };
    let step = &f.truth.steps[0];
    let selected = nearest_arrow(step.approach_yaw, f.base.yaw).ok_or("approach yaw not finite")?;
    let grid = GridFrame::of(&f.occupancy);
    let g = step.affordance_point;
    let candidates: Vec<(u32, [f64; 2])> = [-60.0f64, -40.0, -20.0, 0.0, 20.0, 40.0, 60.0]
        .iter()
        .map(|d| step.approach_yaw + d.to_radians())
        .map(|a| [g[0] + 0.7 * a.cos(), g[1] + 0.7 * a.sin()])
        .filter(|p| grid.cell_of(p[0], p[1]).is_some_and(|c| f.occupancy.cells[grid.index(c)] == CELL_FREE))
        .enumerate()
        .map(|(i, p)| (i as u32 + 1, p))
        .collect();
    let write = |name: &str, canvas: &dataflow_projection::canvas::Canvas| -> Result<(), String> {
        let path = out.join(format!("{name}.png"));
        std::fs::write(&path, canvas.encode_png().map_err(|e| e.to_string())?).map_err(|e| e.to_string())?;
        println!("{}", path.display());
        Ok(())
    };
    for variant in [Variant::Full, Variant::NoArrows, Variant::NoDirection, Variant::NoProjection] {
        let core = ArrowRenderer { config: ArrowRendererConfig { variant, ..Default::default() } };
        let arrows = core.arrows(&inputs).map_err(|e| e.to_string())?;
        if variant == Variant::Full {
            let q = core.rgb(&inputs, &arrows, ArrowDrawing::DIRECTION_QUERY).map_err(|e| e.to_string())?;
            write("direction_rgb", &q.canvas)?;
        }
        let rgb = core.affordance_rgb(&inputs, &arrows, Some(selected)).map_err(|e| e.to_string())?;
        write(&format!("affordance_rgb_{}", variant.name()), &rgb.canvas)?;
        let map = core.obstacle_map(&inputs, &arrows, Some(selected), &candidates).map_err(|e| e.to_string())?;
        write(&format!("obstacle_map_plus_{}", variant.name()), &map.canvas)?;
    }
    let (pivot, _) = render_candidates_rgb(&frame, &candidates, &Default::default()).map_err(|e| e.to_string())?;
    write("candidate_rgb", &pivot)?;
    let mask = MaskView {
        width: f.mask.width,
        height: f.mask.height,
        pixel_count: f.mask.pixel_count(),
        bbox: f.mask.bbox(),
        data: &f.mask.data,
    };
    let ff = FeatureFrame { rgb: f.rgb.as_view(), depth: frame.depth, camera: &f.camera };
    let kp = cluster_keypoints(&ff, &mask, &SensorFeatures::default(), &ClusterConfig::default(), 7)
        .map_err(|e| e.to_string())?;
    write("keypoints", &kp.annotated)?;
    println!(
        "object `{}`: {} masked px, {} footprint cells, c_t {:?}, A = arrow {selected}, {} keypoints ({} pruned)",
        f.object,
        f.mask.pixel_count(),
        f.footprint.len(),
        f.centroid,
        kp.keypoints.keypoints.len(),
        kp.keypoints.pruned
    );
    Ok(())
}
