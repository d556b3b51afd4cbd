//! A frame captured from the pybullet sim bridge as wire bodies (one `<output>.bin` per message,
//! written by `scripts/capture_pybullet_frame.py`), decoded and turned into the renderers'
//! inputs: the target's mask from the simulator's segmentation (ground truth, as the `sim`
//! segmentation backend does) and its footprint R_t / centroid c_t on the bridge's map.
//!
//! The footprint here is computed with the shared conversions of `dataflow_api::geometry`
//! (pixel -> camera -> world -> cell), for examples and benchmarks; the graph uses the
//! perception crate's back-projection operator.

use std::collections::BTreeSet;
use std::path::Path;

use dataflow_api::geometry::{Cell, GridFrame};
use dataflow_api::message::Decode;
use dataflow_api::messages::sensor::{CameraInfo, DepthImage, Image, Mask, OccupancyGrid, Pose2, Segmentation};
use dataflow_api::messages::sim::{GroundTruth, Task};

/// A decoded captured frame.
#[derive(Debug, Clone)]
pub struct CapturedFrame {
    pub task: Task,
    pub truth: GroundTruth,
    pub camera: CameraInfo,
    pub rgb: Image,
    pub depth: DepthImage,
    pub occupancy: OccupancyGrid,
    pub base: Pose2,
    /// The first step's object.
    pub object: String,
    pub mask: Mask,
    pub footprint: Vec<Cell>,
    pub centroid: [f64; 2],
    pub points_mean: [f64; 3],
}

fn read<M: Decode>(dir: &Path, name: &str) -> Result<M, String> {
    let path = dir.join(format!("{name}.bin"));
    let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    M::decode_body(&bytes).map_err(|e| format!("{}: {e}", path.display()))
}

impl CapturedFrame {
    /// Loads a capture directory.
    pub fn load(dir: &Path) -> Result<CapturedFrame, String> {
        let task: Task = read(dir, "task")?;
        let truth: GroundTruth = read(dir, "ground_truth")?;
        let camera: CameraInfo = read(dir, "camera_info")?;
        let rgb: Image = read(dir, "rgb")?;
        let depth: DepthImage = read(dir, "depth")?;
        let occupancy: OccupancyGrid = read(dir, "occupancy")?;
        let base: Pose2 = read(dir, "base_pose")?;
        let seg: Segmentation = read(dir, "segmentation")?;
        let object = task.steps.first().ok_or("the task has no steps")?.object.clone();
        let id = *seg
            .names
            .get(&object)
            .ok_or_else(|| format!("object `{object}` is not in the segmentation table {:?}", seg.names))?;
        let mask =
            Mask { width: seg.width, height: seg.height, data: seg.ids.iter().map(|&i| (i == id) as u8).collect() };
        let grid = GridFrame::of(&occupancy);
        let world_from_camera = camera.world_from_camera();
        let mut cells = BTreeSet::new();
        let (mut sum, mut n) = ([0.0; 3], 0usize);
        for (i, &m) in mask.data.iter().enumerate() {
            let d = depth.data[i];
            if m == 0 || !camera.depth_is_valid(d) {
                continue;
            }
            let (u, v) = (i as u32 % depth.width, i as u32 / depth.width);
            let p = world_from_camera.transform_point(camera.back_project_pixel(u, v, d as f64));
            if let Some(c) = grid.cell_of(p[0], p[1]) {
                cells.insert((c.row, c.col));
                (0..3).for_each(|j| sum[j] += p[j]);
                n += 1;
            }
        }
        if n == 0 {
            return Err(format!("object `{object}`: no masked pixel with valid depth on the map"));
        }
        let footprint: Vec<Cell> = cells.into_iter().map(|(row, col)| Cell { col, row }).collect();
        let s = footprint.iter().map(|&c| grid.cell_center(c)).fold([0.0; 2], |a, p| [a[0] + p[0], a[1] + p[1]]);
        let centroid = [s[0] / footprint.len() as f64, s[1] / footprint.len() as f64];
        Ok(CapturedFrame {
            task,
            truth,
            camera,
            rgb,
            depth,
            occupancy,
            base,
            object,
            mask,
            footprint,
            centroid,
            points_mean: sum.map(|x| x / n as f64),
        })
    }

    /// The depth as little-endian bytes, for a `DepthView`.
    pub fn depth_bytes(&self) -> Vec<u8> {
        self.depth.data.iter().flat_map(|v| v.to_le_bytes()).collect()
    }
}
