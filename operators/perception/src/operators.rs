//! The thin `Operator` wrappers: `segmentation`, `backproject` and `local-map`. Each keeps the
//! latest message of each input, runs its core when its trigger has arrived and every input it
//! needs is there, and sends what the core returns. Core errors stop the graph with the core's
//! message (which names the cause).
//!
//! # `segmentation`
//! Config: `backend` (`sim` | `http`), `http` ([`HttpConfig`]), `step` ([`StepConfig`]).
//! Inputs: `rgb` (Image), `segmentation` (Segmentation), `task` (Task), and `outcome` (Outcome)
//! when `step.advance_on_success`. The `sim` backend reads `segmentation` and ignores `rgb`;
//! `http` reads `rgb` and ignores `segmentation`, so one wiring serves both.
//! Outputs: `mask_info` (MaskInfo) then `mask` (Mask), once per new frame (the backend's input)
//! while a task is known; a task arriving after an unsegmented frame runs on that frame.
//!
//! # `backproject`
//! Config: `step` ([`StepConfig`]; the object name in the footprint).
//! Inputs: `depth` (DepthImage), `mask` (Mask; the trigger), `camera_info` (CameraInfo),
//! `occupancy` (OccupancyGrid: the grid of R_t), `task` (Task), `outcome` when
//! `step.advance_on_success`. A mask waits until depth, camera info, map and task are there,
//! then uses the latest of each. Outputs: `points` (Points, world frame, the object's points
//! on the map) then `footprint` (Footprint: R_t, c_t, counts).
//!
//! # `local-map`
//! Config: [`LocalMapConfig`]. Inputs: `occupancy` (OccupancyGrid), `base_pose` (Pose2), and
//! `footprint` (Footprint) when `footprint_is_obstacle`. Once all are there, every input sends
//! `x_free` (OccupancyGrid, global georeference, 0 = in X_free, 100 = not) and `local_map`
//! (LocalMap: M_local and X_free in the egocentric heading-up frame) and `local_map_image`
//! (Image, RGB8: the same drawn for viewing, see [`local_map_image`]). X_free is recomputed only
//! when the map or the footprint changes; a map on a different georeference drops the stored
//! footprint (it belongs to the old map) until the next one arrives.

use dataflow_api::geometry::GridFrame;
use dataflow_api::message::Message;
use dataflow_api::messages::perception::{Footprint, LocalMap, MaskInfo};
use dataflow_api::messages::sensor::{
    CameraInfo, DEPTH, DepthView, IMAGE, Image, MASK, Mask, MaskView, OCCUPANCY_GRID, OccupancyGrid, POINTS, PointFrame,
    Points, Pose2, SEGMENTATION, SegmentationView,
};
use dataflow_api::messages::sim::{Outcome, Task};
use dataflow_api::operator::{ConfigError, parse_config};
use dataflow_api::{Context, Flow, Operator, OperatorDescriptor, OperatorError, PortSpec, Ports, Received};
use serde::{Deserialize, Serialize};

use crate::backproject::Backprojector;
use crate::local_map::{FreeSpace, LocalMapConfig, free_space, local_map, local_map_image};
use crate::segmentation::{HttpConfig, HttpSegmenter, sim_mask};
use crate::step::{StepConfig, StepTracker};

fn failed(e: impl std::fmt::Display) -> OperatorError {
    OperatorError::failed(e.to_string())
}

fn unknown_input(op: &str, input: &str) -> OperatorError {
    OperatorError::failed(format!("{op} has no input `{input}`"))
}

fn step_ports(step: &StepConfig, inputs: &mut Vec<PortSpec>) {
    inputs.push(PortSpec::new("task", &<Task as Message>::KIND));
    if step.advance_on_success {
        inputs.push(PortSpec::new("outcome", &<Outcome as Message>::KIND));
    }
}

// ---------------------------------------------------------------- segmentation

/// Which segmentation backend.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// Simulated: the simulator's ground-truth instance mask.
    #[default]
    Sim,
    /// A Grounded-SAM-style HTTP service.
    Http,
}

/// Config of `segmentation`. Default: the `sim` backend (ground truth), step 0.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SegmentationConfig {
    pub backend: Backend,
    /// Used by the `http` backend (its `url` is required then).
    pub http: HttpConfig,
    pub step: StepConfig,
}

impl SegmentationConfig {
    fn ports(&self) -> Ports {
        let mut inputs = vec![PortSpec::new("rgb", &IMAGE), PortSpec::new("segmentation", &SEGMENTATION)];
        step_ports(&self.step, &mut inputs);
        Ports { inputs, outputs: vec![PortSpec::new("mask_info", &<MaskInfo as Message>::KIND), PortSpec::new("mask", &MASK)] }
    }
}

enum Frame {
    /// The simulator's segmentation: width, height, id bytes (as on the wire), name table.
    Sim(u32, u32, Vec<u8>, std::collections::BTreeMap<String, u32>),
    Http(Image),
}

/// The `segmentation` operator.
pub struct SegmentationOp {
    backend: Backend,
    http: Option<HttpSegmenter>,
    steps: StepTracker,
    /// The latest frame not yet segmented.
    pending: Option<Frame>,
}

impl SegmentationOp {
    pub fn new(config: SegmentationConfig) -> Result<Self, ConfigError> {
        let http = match config.backend {
            Backend::Http => Some(HttpSegmenter::new(config.http).map_err(ConfigError)?),
            Backend::Sim => None,
        };
        Ok(SegmentationOp { backend: config.backend, http, steps: StepTracker::new(config.step), pending: None })
    }

    fn pump(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        if !self.steps.has_task() || self.pending.is_none() {
            return Ok(());
        }
        let object = self.steps.current().map_err(failed)?.object.clone();
        let out = match self.pending.take().expect("checked above") {
            Frame::Sim(width, height, id_bytes, names) => {
                sim_mask(&SegmentationView { width, height, id_bytes: &id_bytes, names }, &object).map_err(failed)?
            }
            Frame::Http(image) => self.http.as_ref().expect("http backend has a client").segment(&image.as_view(), &object).map_err(failed)?,
        };
        ctx.send("mask_info", &out.info)?;
        ctx.send("mask", &out.mask)?;
        Ok(())
    }
}

impl Operator for SegmentationOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            "task" => self.steps.on_task(msg.decode()?),
            "outcome" => {
                self.steps.on_outcome(&msg.decode::<Outcome>()?);
            }
            "segmentation" => {
                if self.backend == Backend::Sim {
                    let v: SegmentationView<'_> = msg.view()?;
                    self.pending = Some(Frame::Sim(v.width, v.height, v.id_bytes.to_vec(), v.names));
                }
            }
            "rgb" => {
                if self.backend == Backend::Http {
                    self.pending = Some(Frame::Http(msg.decode()?));
                }
            }
            other => return Err(unknown_input("segmentation", other)),
        }
        self.pump(ctx)?;
        Ok(Flow::Continue)
    }
}

// ---------------------------------------------------------------- backproject

/// Config of `backproject`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BackprojectConfig {
    pub step: StepConfig,
}

impl BackprojectConfig {
    fn ports(&self) -> Ports {
        let mut inputs = vec![
            PortSpec::new("depth", &DEPTH),
            PortSpec::new("mask", &MASK),
            PortSpec::new("camera_info", &<CameraInfo as Message>::KIND),
            PortSpec::new("occupancy", &OCCUPANCY_GRID),
        ];
        step_ports(&self.step, &mut inputs);
        Ports { inputs, outputs: vec![PortSpec::new("points", &POINTS), PortSpec::new("footprint", &<Footprint as Message>::KIND)] }
    }
}

/// The `backproject` operator.
pub struct BackprojectOp {
    core: Backprojector,
    steps: StepTracker,
    /// The latest depth image as its body bytes (read through a `DepthView`).
    depth: Option<(u32, u32, Vec<u8>)>,
    camera: Option<CameraInfo>,
    grid: Option<GridFrame>,
    pending_mask: Option<Mask>,
}

impl BackprojectOp {
    pub fn new(config: BackprojectConfig) -> Self {
        BackprojectOp { core: Backprojector::new(), steps: StepTracker::new(config.step), depth: None, camera: None, grid: None, pending_mask: None }
    }

    fn pump(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let (Some(mask), Some((w, h, bytes)), Some(camera), Some(grid)) = (&self.pending_mask, &self.depth, &self.camera, &self.grid) else {
            return Ok(());
        };
        if !self.steps.has_task() {
            return Ok(());
        }
        let object = self.steps.current().map_err(failed)?.object.clone();
        let depth = DepthView { width: *w, height: *h, bytes };
        let mask_view = MaskView { width: mask.width, height: mask.height, pixel_count: 0, bbox: None, data: &mask.data };
        let out = self.core.object(&object, &depth, &mask_view, camera, grid).map_err(failed)?;
        self.pending_mask = None;
        let points = Points { frame: PointFrame::World, invalid_count: out.footprint.invalid_count, points: out.points };
        ctx.send("points", &points)?;
        ctx.send("footprint", &out.footprint)?;
        Ok(())
    }
}

impl Operator for BackprojectOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            "task" => self.steps.on_task(msg.decode()?),
            "outcome" => {
                self.steps.on_outcome(&msg.decode::<Outcome>()?);
            }
            "depth" => {
                let v: DepthView<'_> = msg.view()?;
                match &mut self.depth {
                    // Reuse the buffer: frames keep their size.
                    Some((w, h, buf)) => {
                        (*w, *h) = (v.width, v.height);
                        buf.clear();
                        buf.extend_from_slice(v.bytes);
                    }
                    None => self.depth = Some((v.width, v.height, v.bytes.to_vec())),
                }
            }
            "mask" => self.pending_mask = Some(msg.decode()?),
            "camera_info" => self.camera = Some(msg.decode()?),
            "occupancy" => {
                let grid: OccupancyGrid = msg.decode()?;
                self.grid = Some(GridFrame::of(&grid));
            }
            other => return Err(unknown_input("backproject", other)),
        }
        self.pump(ctx)?;
        Ok(Flow::Continue)
    }
}

// ---------------------------------------------------------------- local-map

impl LocalMapConfig {
    fn ports(&self) -> Ports {
        let mut inputs = vec![PortSpec::new("occupancy", &OCCUPANCY_GRID), PortSpec::new("base_pose", &<Pose2 as Message>::KIND)];
        if self.footprint_is_obstacle {
            inputs.push(PortSpec::new("footprint", &<Footprint as Message>::KIND));
        }
        Ports {
            inputs,
            outputs: vec![
                PortSpec::new("x_free", &OCCUPANCY_GRID),
                PortSpec::new("local_map", &<LocalMap as Message>::KIND),
                PortSpec::new("local_map_image", &IMAGE),
            ],
        }
    }
}

/// The `local-map` operator.
pub struct LocalMapOp {
    config: LocalMapConfig,
    map: Option<OccupancyGrid>,
    base: Option<Pose2>,
    footprint: Option<Footprint>,
    /// X_free for the current map and footprint; `None` after either changes.
    free: Option<FreeSpace>,
}

impl LocalMapOp {
    pub fn new(config: LocalMapConfig) -> Self {
        LocalMapOp { config, map: None, base: None, footprint: None, free: None }
    }

    fn pump(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let (Some(map), Some(base)) = (&self.map, &self.base) else { return Ok(()) };
        if self.config.footprint_is_obstacle && self.footprint.is_none() {
            return Ok(());
        }
        if self.free.is_none() {
            self.free = Some(free_space(map, self.footprint.as_ref(), &self.config).map_err(failed)?);
        }
        let free = self.free.as_ref().expect("computed above");
        let local = local_map(map, &free.grid, base, &self.config).map_err(failed)?;
        ctx.send("x_free", &free.grid)?;
        ctx.send("local_map", &local)?;
        ctx.send("local_map_image", &local_map_image(&local))?;
        Ok(())
    }
}

impl Operator for LocalMapOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            "occupancy" => {
                let map: OccupancyGrid = msg.decode()?;
                // A footprint on another grid belongs to an older map: wait for a new one.
                if self.footprint.as_ref().is_some_and(|f| f.grid != GridFrame::of(&map)) {
                    self.footprint = None;
                }
                self.map = Some(map);
                self.free = None;
            }
            "base_pose" => self.base = Some(msg.decode()?),
            "footprint" => {
                self.footprint = Some(msg.decode()?);
                self.free = None;
            }
            other => return Err(unknown_input("local-map", other)),
        }
        // With a footprint input, the footprint is the trigger: it comes once per observation,
        // after that observation's map and pose, so X_free and M_local are sent once per step
        // and never from a mix of two observations (sending on every input made their number
        // and content depend on how the three inputs interleaved: a replay found it).
        if !self.config.footprint_is_obstacle || msg.input == "footprint" {
            self.pump(ctx)?;
        }
        Ok(Flow::Continue)
    }
}

// ---------------------------------------------------------------- registration

pub(crate) fn descriptors() -> [OperatorDescriptor; 3] {
    [
        OperatorDescriptor {
            name: "segmentation",
            summary: "object mask by name: `sim` (simulated, ground-truth instance mask) or `http` (Grounded-SAM-style service)",
            ports: |v| Ok(parse_config::<SegmentationConfig>(v)?.ports()),
            build: |v| Ok(Box::new(SegmentationOp::new(parse_config(v)?)?)),
        },
        OperatorDescriptor {
            name: "backproject",
            summary: "masked depth -> world points, object footprint R_t and centroid c_t on the map grid",
            ports: |v| Ok(parse_config::<BackprojectConfig>(v)?.ports()),
            build: |v| Ok(Box::new(BackprojectOp::new(parse_config(v)?))),
        },
        OperatorDescriptor {
            name: "local-map",
            summary: "X_free (>= 0.4 m clearance, exact EDT, unknown = obstacle) and the egocentric heading-up M_local",
            ports: |v| {
                let c: LocalMapConfig = parse_config(v)?;
                c.check().map_err(failed_config)?;
                Ok(c.ports())
            },
            build: |v| {
                let c: LocalMapConfig = parse_config(v)?;
                c.check().map_err(failed_config)?;
                Ok(Box::new(LocalMapOp::new(c)))
            },
        },
    ]
}

fn failed_config(e: impl std::fmt::Display) -> ConfigError {
    ConfigError(e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::step::tests::task;
    use crate::synthetic::{Scene, Shape};
    use dataflow_api::message::{Decode, Encode};
    use dataflow_api::messages::sensor::{CELL_FREE, DepthImage, Segmentation};
    use dataflow_api::operator::testing::{Captured, received};
    use std::collections::BTreeMap;

    fn feed<M: Encode>(op: &mut dyn Operator, out: &mut Captured, input: &str, msg: &M) -> Result<Flow, OperatorError> {
        let body = msg.encode_body().unwrap().to_vec();
        let mut ctx = Context::new("node", 1, out);
        op.on_input(received(input, &M::KIND, &body), &mut ctx)
    }

    #[test]
    fn registry_names_ports_and_configs() {
        let mut r = dataflow_api::Registry::new();
        crate::register(&mut r);
        assert_eq!(r.names().collect::<Vec<_>>(), vec!["backproject", "local-map", "segmentation"]);
        let seg = r.get("segmentation").unwrap();
        let ports = (seg.ports)(&serde_json::Value::Null).unwrap();
        assert_eq!(ports.inputs.iter().map(|p| p.name.as_str()).collect::<Vec<_>>(), ["rgb", "segmentation", "task"]);
        let ports = (seg.ports)(&serde_json::json!({"step": {"advance_on_success": true}})).unwrap();
        assert!(ports.inputs.iter().any(|p| p.name == "outcome"));
        assert!((seg.ports)(&serde_json::json!({"backend": "sam"})).is_err());
        assert!((seg.ports)(&serde_json::json!({"bakend": "sim"})).is_err(), "unknown fields are errors");
        assert!((seg.build)(&serde_json::json!({"backend": "http"})).is_err(), "http needs a url");
        assert!((seg.build)(&serde_json::json!({"backend": "http", "http": {"url": "http://127.0.0.1:1/segment"}})).is_ok());
        let lm = r.get("local-map").unwrap();
        assert!((lm.ports)(&serde_json::json!({"clearance_m": -1.0})).is_err());
        let ports = (lm.ports)(&serde_json::json!({"footprint_is_obstacle": false})).unwrap();
        assert_eq!(ports.inputs.len(), 2);
        assert!((r.get("backproject").unwrap().build)(&serde_json::Value::Null).is_ok());
    }

    #[test]
    fn segmentation_then_backproject_then_local_map() {
        // Scene: floor and a box; the simulator's segmentation labels the box pixels id 5.
        let mut scene = Scene::looking_down(160, 120, 0.8);
        scene.shapes.push(Shape::Floor);
        scene.shapes.push(Shape::Box { min: [1.512, -0.188, 0.0], max: [1.838, 0.237, 0.27] });
        let (depth, hits) = scene.render();
        let ids: Vec<u32> = hits.iter().map(|h| if matches!(h, Some(h) if h.shape == 1) { 5 } else { 0 }).collect();
        let seg = Segmentation { width: 160, height: 120, ids, names: BTreeMap::from([("box".to_string(), 5)]) };
        let mut out = Captured::default();

        let mut op = SegmentationOp::new(SegmentationConfig::default()).unwrap();
        feed(&mut op, &mut out, "segmentation", &seg).unwrap();
        assert!(out.sent.is_empty(), "no task yet");
        feed(&mut op, &mut out, "task", &task(&["box"])).unwrap();
        let infos: Vec<MaskInfo> = out.decoded("mask_info");
        let masks: Vec<Mask> = out.decoded("mask");
        assert_eq!((infos.len(), masks.len()), (1, 1));
        assert!(infos[0].simulated && infos[0].backend == "sim");
        let mask = masks[0].clone();

        let map = OccupancyGrid { width: 200, height: 200, resolution: 0.05, origin_x: -5.0, origin_y: -5.0, cells: vec![CELL_FREE; 40_000], heights: None };
        let mut bp = BackprojectOp::new(BackprojectConfig::default());
        let mut out = Captured::default();
        feed(&mut bp, &mut out, "mask", &mask).unwrap();
        feed(&mut bp, &mut out, "task", &task(&["box"])).unwrap();
        feed(&mut bp, &mut out, "camera_info", &scene.camera).unwrap();
        feed(&mut bp, &mut out, "occupancy", &map).unwrap();
        assert!(out.sent.is_empty(), "the mask waits for the depth");
        feed(&mut bp, &mut out, "depth", &depth).unwrap();
        let footprints: Vec<Footprint> = out.decoded("footprint");
        let points: Vec<Points> = out.decoded("points");
        assert_eq!((footprints.len(), points.len()), (1, 1));
        assert_eq!(footprints[0].object, "box");
        assert_eq!(points[0].points.len() as u32, footprints[0].point_count);
        assert_eq!(points[0].frame, PointFrame::World);
        assert_eq!(footprints[0].cells.len(), 63);

        let mut lm = LocalMapOp::new(LocalMapConfig::default());
        let mut out = Captured::default();
        feed(&mut lm, &mut out, "occupancy", &map).unwrap();
        feed(&mut lm, &mut out, "base_pose", &Pose2 { x: 0.0, y: 0.0, yaw: 0.0 }).unwrap();
        assert!(out.sent.is_empty(), "waits for the footprint");
        feed(&mut lm, &mut out, "footprint", &footprints[0]).unwrap();
        let x_free: Vec<OccupancyGrid> = out.decoded("x_free");
        let local: Vec<LocalMap> = out.decoded("local_map");
        assert_eq!((x_free.len(), local.len()), (1, 1));
        assert_eq!(out.decoded::<Image>("local_map_image").len(), 1);
        let grid = GridFrame::of(&x_free[0]);
        let c = footprints[0].centroid;
        assert_eq!(x_free[0].cells[grid.index(grid.cell_of(c[0], c[1]).unwrap())], 100, "the object is not in X_free");
        assert_eq!(x_free[0].cells[grid.index(grid.cell_of(0.0, 0.0).unwrap())], 0);
        // The next observation's map and pose wait for its footprint: nothing is sent from a
        // mix of the new pose and the old footprint.
        feed(&mut lm, &mut out, "occupancy", &map).unwrap();
        feed(&mut lm, &mut out, "base_pose", &Pose2 { x: 0.5, y: 0.0, yaw: 0.0 }).unwrap();
        assert_eq!(out.decoded::<LocalMap>("local_map").len(), 1);
        feed(&mut lm, &mut out, "footprint", &footprints[0]).unwrap();
        assert_eq!(out.decoded::<LocalMap>("local_map").len(), 2);
    }

    #[test]
    fn operator_errors_name_the_cause() {
        let mut out = Captured::default();
        let mut op = SegmentationOp::new(SegmentationConfig::default()).unwrap();
        let seg = Segmentation { width: 2, height: 1, ids: vec![0, 0], names: BTreeMap::from([("can".to_string(), 3)]) };
        feed(&mut op, &mut out, "task", &task(&["box"])).unwrap();
        let err = feed(&mut op, &mut out, "segmentation", &seg).unwrap_err();
        assert!(err.to_string().contains("`box` is not in"), "{err}");

        let mut bp = BackprojectOp::new(BackprojectConfig::default());
        let depth = DepthImage { width: 2, height: 1, data: vec![f32::NAN, 0.0] };
        let mut cam = Scene::looking_down(2, 1, 0.5).camera;
        feed(&mut bp, &mut out, "task", &task(&["box"])).unwrap();
        feed(&mut bp, &mut out, "depth", &depth).unwrap();
        feed(&mut bp, &mut out, "occupancy", &OccupancyGrid { width: 1, height: 1, resolution: 0.05, origin_x: 0.0, origin_y: 0.0, cells: vec![0], heights: None }).unwrap();
        // NaN cannot travel in JSON (serde_json writes null): the input's decode names it.
        cam.cx = f64::NAN;
        let err = feed(&mut bp, &mut out, "camera_info", &cam).unwrap_err();
        assert!(err.to_string().contains("camera_info"), "{err}");
        // A camera that decodes but is unusable is named by the core.
        cam.cx = 1.0;
        cam.fx = -1.0;
        feed(&mut bp, &mut out, "camera_info", &cam).unwrap();
        let err = feed(&mut bp, &mut out, "mask", &Mask { width: 2, height: 1, data: vec![1, 1] }).unwrap_err();
        assert!(err.to_string().contains("fx"), "{err}");
        let err = feed(&mut bp, &mut out, "nonsense", &depth).unwrap_err();
        assert!(err.to_string().contains("nonsense"));
        // A body of the wrong kind is a decode error naming the input.
        let body = depth.encode_body().unwrap().to_vec();
        let mut ctx = Context::new("node", 1, &mut out);
        let err = bp.on_input(received("mask", &DepthImage::KIND, &body), &mut ctx).unwrap_err();
        assert!(err.to_string().contains("mask"), "{err}");
        assert!(Mask::decode_body(&body).is_err());
    }
}
