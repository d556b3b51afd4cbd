//! The thin `Operator` wrappers: `segmentation`, `backproject` and `local-map`. Each keeps the
//! latest message of each input, runs its core when its trigger has arrived and every input it
//! needs is there, and sends what the core returns. Core errors stop the graph with the core's
//! message (which names the cause). The port names below are each operator's constants
//! (`SegmentationOp::MASK`, `LocalMapOp::FOOTPRINT`, ...), the ones its `ports`, its
//! `on_input` and its sends use.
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
//! Config: [`BackprojectConfig`]: `step` ([`StepConfig`]; the object name in the footprint),
//! `surface` (default false), `floor_tolerance_m` (default 0.03), `check_tops` (default true).
//! Inputs: `depth` (DepthImage), `mask` (Mask; the trigger), `camera_info` (CameraInfo),
//! `occupancy` (OccupancyGrid: the grid of R_t and of the surface), `task` (Task), `outcome`
//! when `step.advance_on_success`. A mask waits until depth, camera info, map and task are
//! there, then uses the latest of each. Outputs, once per mask (per observation): `points`
//! (Points, world frame, the object's points on the map), `surface` when `surface` is set,
//! and `footprint` (Footprint: R_t, c_t, counts).
//!
//! `surface` (OccupancyGrid with a heights layer, on the `occupancy` grid: same size,
//! resolution, origin) is what the robot perceives of the whole depth frame: per cell the
//! highest back-projected point; 100 (occupied) where it is above `floor_tolerance_m`, 0 where
//! only the floor was seen, 255 (height NaN) where no point fell; an occupied cell whose top
//! was not seen (the column above its highest point leaves the view or hides behind something
//! nearer) has height NaN. See [`crate::backproject`] ("Surface", "Checked tops").
//!
//! # `local-map`
//! Config: [`LocalMapConfig`]. Inputs: `occupancy` (OccupancyGrid), `base_pose` (Pose2),
//! `footprint` (Footprint) when `footprint_is_obstacle`, `surface` (OccupancyGrid with
//! heights: `backproject/surface`) when `obstacle_heights`. Outputs: `x_free` (OccupancyGrid,
//! global georeference, 0 = in X_free, 100 = not), `obstacles` when `obstacle_heights`,
//! `local_map` (LocalMap: M_local and X_free in the egocentric heading-up frame) and
//! `local_map_image` (Image, RGB8: the same drawn for viewing, see [`local_map_image`]).
//!
//! `obstacles` (OccupancyGrid with a heights layer, the map's grid and cells) is the obstacle
//! map with the robot's perceived heights: an occupied cell has the surface's height where the
//! surface saw it above the floor, else NaN (not measured: as tall as anything); a free cell
//! 0; an unknown cell NaN ([`obstacles`]). It is sent with every `x_free`.
//!
//! When: the once-per-observation inputs (`footprint`, `surface`, those configured) trigger;
//! once each of them has arrived since the last send (in any order), the outputs are sent from
//! the latest map and pose. With neither configured, every input sends. X_free is recomputed
//! only when the map or the footprint changes; a map on a different georeference drops the
//! stored footprint and surface (they belong to the old map) until the next ones arrive.

use dataflow_api::geometry::GridFrame;
use dataflow_api::messages::perception::{Footprint, LocalMap, MaskInfo};
use dataflow_api::messages::sensor::{
    CameraInfo, DepthEncoding, DepthImage, DepthView, Image, Mask, MaskView, OccupancyGrid, PointFrame, Points, Pose2,
    Segmentation, SegmentationView,
};
use dataflow_api::messages::sim::Outcome;
use dataflow_api::operator::{ConfigError, Validate};
use dataflow_api::{BuiltinOperator, Context, Flow, Operator, OperatorError, Output, Ports, Received};
use serde::{Deserialize, Serialize};

use crate::backproject::{Backprojector, SurfaceSettings};
use crate::local_map::{FreeSpace, LocalMapConfig, free_space, local_map, local_map_image, obstacles};
use crate::segmentation::{HttpConfig, HttpSegmenter, sim_mask};
use dataflow_api::step::{self, StepConfig, StepTracker};

fn failed(e: impl std::fmt::Display) -> OperatorError {
    OperatorError::failed(e.to_string())
}

fn unknown_input(op: &str, input: &str) -> OperatorError {
    OperatorError::failed(format!("{op} has no input `{input}`"))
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

impl Validate for SegmentationConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        // The `sim` backend never reads `http`, so its settings are not held against it.
        if self.backend == Backend::Http {
            self.http.validate().map_err(|e| e.within("http"))?;
        }
        Ok(())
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
    /// The frame of the `http` backend.
    pub const RGB: &str = "rgb";
    /// The frame of the `sim` backend.
    pub const SEGMENTATION: &str = "segmentation";
    pub const TASK: &str = step::TASK;
    pub const OUTCOME: &str = step::OUTCOME;
    /// What produced the mask; sent before the mask.
    pub const MASK_INFO: Output<MaskInfo> = Output::new("mask_info");
    pub const MASK: Output<Mask> = Output::new("mask");

    fn pump(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        if !self.steps.has_task() || self.pending.is_none() {
            return Ok(());
        }
        let object = self.steps.current().map_err(failed)?.object.clone();
        let out = match self.pending.take().expect("checked above") {
            Frame::Sim(width, height, id_bytes, names) => {
                sim_mask(&SegmentationView { width, height, id_bytes: &id_bytes, names }, &object).map_err(failed)?
            }
            Frame::Http(image) => self
                .http
                .as_ref()
                .expect("http backend has a client")
                .segment(&image.as_view(), &object)
                .map_err(failed)?,
        };
        ctx.send(&Self::MASK_INFO, &out.info)?;
        ctx.send(&Self::MASK, &out.mask)?;
        Ok(())
    }
}

impl BuiltinOperator for SegmentationOp {
    const NAME: &'static str = "segmentation";
    const SUMMARY: &'static str =
        "object mask by name: `sim` (simulated, ground-truth instance mask) or `http` (Grounded-SAM-style service)";
    type Config = SegmentationConfig;

    fn ports(config: &SegmentationConfig) -> Ports {
        let ports = Ports::new().input::<Image>(Self::RGB).input::<Segmentation>(Self::SEGMENTATION);
        config.step.inputs(ports).output(&Self::MASK_INFO).output(&Self::MASK)
    }

    fn new(config: SegmentationConfig) -> Result<Self, ConfigError> {
        let http = match config.backend {
            Backend::Http => Some(HttpSegmenter::new(config.http).map_err(|e| e.within("http"))?),
            Backend::Sim => None,
        };
        Ok(SegmentationOp { backend: config.backend, http, steps: StepTracker::new(config.step), pending: None })
    }
}

impl Operator for SegmentationOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            Self::TASK => self.steps.on_task(msg.decode()?),
            Self::OUTCOME => {
                self.steps.on_outcome(&msg.decode::<Outcome>()?);
            }
            Self::SEGMENTATION => {
                if self.backend == Backend::Sim {
                    let v: SegmentationView<'_> = msg.view()?;
                    self.pending = Some(Frame::Sim(v.width, v.height, v.id_bytes.to_vec(), v.names));
                }
            }
            Self::RGB => {
                if self.backend == Backend::Http {
                    self.pending = Some(Frame::Http(msg.decode()?));
                }
            }
            other => return Err(unknown_input(Self::NAME, other)),
        }
        self.pump(ctx)?;
        Ok(Flow::Continue)
    }
}

// ---------------------------------------------------------------- backproject

/// Config of `backproject`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BackprojectConfig {
    pub step: StepConfig,
    /// Compute and send the `surface` output (the perceived surface of the whole frame). Off
    /// by default, so today's graphs and their recordings (replayed output by output) stay
    /// valid; on wherever `local-map` has `obstacle_heights`.
    pub surface: bool,
    /// The surface: points up to this height (metres) are the floor, not obstacles; points
    /// below its negative are noise and dropped (ours: 0.03, above the depth noise of a
    /// head camera at a few metres, below the lowest obstacle worth walking around).
    pub floor_tolerance_m: f64,
    /// The surface: an occupied cell's height stands only where the column above its highest
    /// point was seen (else NaN; see [`crate::backproject`], "Checked tops"; ours: true).
    pub check_tops: bool,
}

impl Default for BackprojectConfig {
    fn default() -> Self {
        let s = SurfaceSettings::default();
        BackprojectConfig {
            step: StepConfig::default(),
            surface: false,
            floor_tolerance_m: s.floor_tolerance_m,
            check_tops: s.check_tops,
        }
    }
}

impl Validate for BackprojectConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        // Checked with `surface` off too: turning it on later must not reveal a bad value.
        if !(self.floor_tolerance_m.is_finite() && self.floor_tolerance_m >= 0.0) {
            return Err(ConfigError::at(
                "floor_tolerance_m",
                format!("must be finite and >= 0, got {}", self.floor_tolerance_m),
            ));
        }
        Ok(())
    }
}

/// The `backproject` operator.
pub struct BackprojectOp {
    core: Backprojector,
    /// `Some` when the `surface` output is on.
    surface: Option<SurfaceSettings>,
    steps: StepTracker,
    /// The latest depth image as its body bytes (read through a `DepthView`).
    depth: Option<(u32, u32, DepthEncoding, Vec<u8>)>,
    camera: Option<CameraInfo>,
    grid: Option<GridFrame>,
    pending_mask: Option<Mask>,
}

impl BackprojectOp {
    pub const DEPTH: &str = "depth";
    /// The object's mask: the trigger, one per observation.
    pub const MASK: &str = "mask";
    pub const CAMERA_INFO: &str = "camera_info";
    /// The map whose grid the footprint and the surface are on.
    pub const OCCUPANCY: &str = "occupancy";
    pub const TASK: &str = step::TASK;
    pub const OUTCOME: &str = step::OUTCOME;
    /// The object's points, world frame, those on the map.
    pub const POINTS: Output<Points> = Output::new("points");
    /// The perceived surface of the whole frame (with `surface`), on the `occupancy` grid.
    pub const SURFACE: Output<OccupancyGrid> = Output::new("surface");
    /// R_t, c_t and the counts; sent last.
    pub const FOOTPRINT: Output<Footprint> = Output::new("footprint");

    fn pump(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let (Some(mask), Some((w, h, encoding, bytes)), Some(camera), Some(grid)) =
            (&self.pending_mask, &self.depth, &self.camera, &self.grid)
        else {
            return Ok(());
        };
        if !self.steps.has_task() {
            return Ok(());
        }
        let object = self.steps.current().map_err(failed)?.object.clone();
        let depth = DepthView { width: *w, height: *h, encoding: *encoding, bytes };
        let mask_view =
            MaskView { width: mask.width, height: mask.height, pixel_count: 0, bbox: None, data: &mask.data };
        let out = self.core.object(&object, &depth, &mask_view, camera, grid).map_err(failed)?;
        self.pending_mask = None;
        let points =
            Points { frame: PointFrame::World, invalid_count: out.footprint.invalid_count, points: out.points };
        ctx.send(&Self::POINTS, &points)?;
        // The same frame's surface, before the footprint (a consumer triggered by the
        // footprint alone then already holds this observation's surface).
        if let Some(settings) = &self.surface {
            let surface = self.core.surface(&depth, camera, grid, settings).map_err(failed)?;
            ctx.send(&Self::SURFACE, surface.grid)?;
        }
        ctx.send(&Self::FOOTPRINT, &out.footprint)?;
        Ok(())
    }
}

impl BuiltinOperator for BackprojectOp {
    const NAME: &'static str = "backproject";
    const SUMMARY: &'static str = "masked depth -> world points, object footprint R_t and centroid c_t on the map grid; the frame's perceived surface (highest point per cell)";
    type Config = BackprojectConfig;

    fn ports(config: &BackprojectConfig) -> Ports {
        let ports = Ports::new()
            .input::<DepthImage>(Self::DEPTH)
            .input::<Mask>(Self::MASK)
            .input::<CameraInfo>(Self::CAMERA_INFO)
            .input::<OccupancyGrid>(Self::OCCUPANCY);
        let ports = config.step.inputs(ports).output(&Self::POINTS);
        let ports = if config.surface { ports.output(&Self::SURFACE) } else { ports };
        ports.output(&Self::FOOTPRINT)
    }

    fn new(config: BackprojectConfig) -> Result<Self, ConfigError> {
        let surface = config
            .surface
            .then_some(SurfaceSettings { floor_tolerance_m: config.floor_tolerance_m, check_tops: config.check_tops });
        Ok(BackprojectOp {
            core: Backprojector::new(),
            surface,
            steps: StepTracker::new(config.step),
            depth: None,
            camera: None,
            grid: None,
            pending_mask: None,
        })
    }
}

impl Operator for BackprojectOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            Self::TASK => self.steps.on_task(msg.decode()?),
            Self::OUTCOME => {
                self.steps.on_outcome(&msg.decode::<Outcome>()?);
            }
            Self::DEPTH => {
                let v: DepthView<'_> = msg.view()?;
                match &mut self.depth {
                    // Reuse the buffer: frames keep their size.
                    Some((w, h, encoding, buf)) => {
                        (*w, *h, *encoding) = (v.width, v.height, v.encoding);
                        buf.clear();
                        buf.extend_from_slice(v.bytes);
                    }
                    None => self.depth = Some((v.width, v.height, v.encoding, v.bytes.to_vec())),
                }
            }
            Self::MASK => self.pending_mask = Some(msg.decode()?),
            Self::CAMERA_INFO => self.camera = Some(msg.decode()?),
            Self::OCCUPANCY => {
                let grid: OccupancyGrid = msg.decode()?;
                self.grid = Some(GridFrame::of(&grid));
            }
            other => return Err(unknown_input(Self::NAME, other)),
        }
        self.pump(ctx)?;
        Ok(Flow::Continue)
    }
}

// ---------------------------------------------------------------- local-map

/// The `local-map` operator.
pub struct LocalMapOp {
    config: LocalMapConfig,
    map: Option<OccupancyGrid>,
    base: Option<Pose2>,
    footprint: Option<Footprint>,
    surface: Option<OccupancyGrid>,
    /// Whether the footprint / the surface arrived since the last send (the triggers).
    fresh_footprint: bool,
    fresh_surface: bool,
    /// X_free for the current map and footprint; `None` after either changes.
    free: Option<FreeSpace>,
}

impl LocalMapOp {
    pub const OCCUPANCY: &str = "occupancy";
    pub const BASE_POSE: &str = "base_pose";
    /// R_t, marked as obstacles (with `footprint_is_obstacle`).
    pub const FOOTPRINT: &str = "footprint";
    /// `backproject`'s perceived surface (with `obstacle_heights`).
    pub const SURFACE: &str = "surface";
    /// X_free on the map's grid: 0 = in X_free, 100 = not.
    pub const X_FREE: Output<OccupancyGrid> = Output::new("x_free");
    /// The map's cells with the perceived heights (with `obstacle_heights`).
    pub const OBSTACLES: Output<OccupancyGrid> = Output::new("obstacles");
    /// M_local and X_free, egocentric and heading up.
    pub const LOCAL_MAP: Output<LocalMap> = Output::new("local_map");
    /// `local_map` drawn for viewing (RGB8).
    pub const LOCAL_MAP_IMAGE: Output<Image> = Output::new("local_map_image");

    /// Every configured once-per-observation input has arrived since the last send (with
    /// none configured, always).
    fn triggered(&self) -> bool {
        (!self.config.footprint_is_obstacle || self.fresh_footprint)
            && (!self.config.obstacle_heights || self.fresh_surface)
    }

    fn pump(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let (Some(map), Some(base)) = (&self.map, &self.base) else { return Ok(()) };
        if self.config.footprint_is_obstacle && self.footprint.is_none() {
            return Ok(());
        }
        let obstacles = match (self.config.obstacle_heights, &self.surface) {
            (false, _) => None,
            (true, None) => return Ok(()),
            (true, Some(surface)) => Some(obstacles(map, surface).map_err(failed)?),
        };
        if self.free.is_none() {
            self.free = Some(free_space(map, self.footprint.as_ref(), &self.config).map_err(failed)?);
        }
        let free = self.free.as_ref().expect("computed above");
        let local = local_map(map, &free.grid, base, &self.config).map_err(failed)?;
        ctx.send(&Self::X_FREE, &free.grid)?;
        if let Some(obstacles) = &obstacles {
            ctx.send(&Self::OBSTACLES, obstacles)?;
        }
        ctx.send(&Self::LOCAL_MAP, &local)?;
        ctx.send(&Self::LOCAL_MAP_IMAGE, &local_map_image(&local))?;
        (self.fresh_footprint, self.fresh_surface) = (false, false);
        Ok(())
    }
}

impl BuiltinOperator for LocalMapOp {
    const NAME: &'static str = "local-map";
    const SUMMARY: &'static str = "X_free (>= 0.4 m clearance, exact EDT, unknown = obstacle), the egocentric heading-up M_local, and with obstacle_heights the obstacle map with perceived heights";
    type Config = LocalMapConfig;

    fn ports(config: &LocalMapConfig) -> Ports {
        let mut ports = Ports::new().input::<OccupancyGrid>(Self::OCCUPANCY).input::<Pose2>(Self::BASE_POSE);
        if config.footprint_is_obstacle {
            ports = ports.input::<Footprint>(Self::FOOTPRINT);
        }
        ports = ports.output(&Self::X_FREE);
        if config.obstacle_heights {
            ports = ports.input::<OccupancyGrid>(Self::SURFACE).output(&Self::OBSTACLES);
        }
        ports.output(&Self::LOCAL_MAP).output(&Self::LOCAL_MAP_IMAGE)
    }

    fn new(config: LocalMapConfig) -> Result<Self, ConfigError> {
        Ok(LocalMapOp {
            config,
            map: None,
            base: None,
            footprint: None,
            surface: None,
            fresh_footprint: false,
            fresh_surface: false,
            free: None,
        })
    }
}

impl Operator for LocalMapOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            Self::OCCUPANCY => {
                let map: OccupancyGrid = msg.decode()?;
                // A footprint or surface on another grid belongs to an older map: wait for new ones.
                let frame = GridFrame::of(&map);
                if self.footprint.as_ref().is_some_and(|f| f.grid != frame) {
                    (self.footprint, self.fresh_footprint) = (None, false);
                }
                if self.surface.as_ref().is_some_and(|s| GridFrame::of(s) != frame) {
                    (self.surface, self.fresh_surface) = (None, false);
                }
                self.map = Some(map);
                self.free = None;
            }
            Self::BASE_POSE => self.base = Some(msg.decode()?),
            Self::FOOTPRINT if self.config.footprint_is_obstacle => {
                self.footprint = Some(msg.decode()?);
                self.fresh_footprint = true;
                self.free = None;
            }
            Self::SURFACE if self.config.obstacle_heights => {
                self.surface = Some(msg.decode()?);
                self.fresh_surface = true;
            }
            other => return Err(unknown_input(Self::NAME, other)),
        }
        // The footprint and the surface come once per observation, after that observation's
        // map and pose, so they are the triggers: X_free, the obstacles and M_local are sent
        // once per step and never from a mix of two observations (sending on every input made
        // their number and content depend on how the inputs interleaved: a replay found it).
        // Waiting for both, in either order, keeps one observation's footprint and surface together.
        if self.triggered() {
            self.pump(ctx)?;
        }
        Ok(Flow::Continue)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use dataflow_api::message::{Decode, Encode, Message};
    use dataflow_api::messages::sensor::{
        CELL_FREE, CELL_OCCUPIED, DEPTH, IMAGE, MASK, OCCUPANCY_GRID, POINTS, SEGMENTATION,
    };
    use dataflow_api::messages::sim::Task;
    use dataflow_api::operator::parse_config;
    use dataflow_api::operator::testing::task;
    use dataflow_api::operator::testing::{Captured, received};
    use dataflow_api::{OperatorDescriptor, PortSpec};
    use dataflow_synthetic::ray::{Scene, Shape};
    use serde_json::{Value, json};
    use std::collections::BTreeMap;

    fn feed<M: Encode>(op: &mut dyn Operator, out: &mut Captured, input: &str, msg: &M) -> Result<Flow, OperatorError> {
        let body = msg.encode_body().unwrap().to_vec();
        let mut ctx = Context::new("node", 1, out);
        op.on_input(received(input, &M::KIND, &body), &mut ctx)
    }

    /// Each config of `rows` is refused by `dataflow check` (the descriptor's `ports`) with an
    /// error at the given path, or accepted (`None`); construction refuses the same configs
    /// at the same paths.
    pub(crate) fn assert_config_errors<T: BuiltinOperator>(rows: &[(Value, Option<&str>)]) {
        let d = OperatorDescriptor::of::<T>();
        for (config, path) in rows {
            let checked = (d.ports)(config).map(|_| ());
            assert_eq!(checked.as_ref().err().map(|e| e.path.as_str()), *path, "{} {config}: {checked:?}", T::NAME);
            if let Some(path) = path {
                let built = (d.build)(config).err();
                assert_eq!(built.map(|e| e.path), Some(path.to_string()), "{} {config}: built", T::NAME);
            }
        }
    }

    fn names(ports: &[PortSpec]) -> Vec<&str> {
        ports.iter().map(|p| p.name.as_str()).collect()
    }

    #[test]
    fn registry_names_ports_and_configs() {
        let mut r = dataflow_api::Registry::new();
        crate::register(&mut r);
        assert_eq!(r.names().collect::<Vec<_>>(), ["backproject", "local-map", "recorded-sensors", "segmentation"]);
        let seg = r.get("segmentation").unwrap();
        let ports = (seg.ports)(&json!({"step": {"advance_on_success": true}})).unwrap();
        assert_eq!(names(&ports.inputs), ["rgb", "segmentation", "task", "outcome"]);
        assert!(
            (seg.build)(&json!({"backend": "http", "http": {"url": "http://127.0.0.1:1/segment"}})).is_ok(),
            "the service is not contacted before the first frame"
        );
        let lm = r.get("local-map").unwrap();
        let ports = (lm.ports)(&json!({"footprint_is_obstacle": false})).unwrap();
        assert_eq!(names(&ports.inputs), ["occupancy", "base_pose"]);
        assert!((r.get("backproject").unwrap().build)(&Value::Null).is_ok());

        // The surface and the obstacles.
        let bp = r.get("backproject").unwrap();
        let ports = (bp.ports)(&json!({"surface": true})).unwrap();
        assert_eq!(names(&ports.outputs), ["points", "surface", "footprint"]);
        assert!((bp.build)(&json!({"floor_tolerance_m": 0.05, "check_tops": false})).is_ok());
        let heights = (lm.ports)(&json!({"obstacle_heights": true})).unwrap();
        assert_eq!(names(&heights.inputs), ["occupancy", "base_pose", "footprint", "surface"]);
        assert_eq!(names(&heights.outputs), ["x_free", "obstacles", "local_map", "local_map_image"]);
        assert!((lm.build)(&json!({"obstacle_heights": true})).is_ok());
    }

    /// No `config:` (null) and an empty one are the defaults, and give the ports the
    /// operators had before their port constants (names and kinds as graphs and recordings
    /// have them).
    #[test]
    fn a_missing_config_is_the_default_with_the_same_ports() {
        assert_eq!(parse_config::<SegmentationConfig>(&json!({})).unwrap(), SegmentationConfig::default());
        assert_eq!(parse_config::<BackprojectConfig>(&json!({})).unwrap(), BackprojectConfig::default());
        assert_eq!(parse_config::<LocalMapConfig>(&json!({})).unwrap(), LocalMapConfig::default());
        let task = PortSpec::new("task", &<Task as Message>::KIND);
        let expected = [
            (
                OperatorDescriptor::of::<SegmentationOp>(),
                Ports {
                    inputs: vec![
                        PortSpec::new("rgb", &IMAGE),
                        PortSpec::new("segmentation", &SEGMENTATION),
                        task.clone(),
                    ],
                    outputs: vec![
                        PortSpec::new("mask_info", &<MaskInfo as Message>::KIND),
                        PortSpec::new("mask", &MASK),
                    ],
                },
            ),
            (
                OperatorDescriptor::of::<BackprojectOp>(),
                Ports {
                    inputs: vec![
                        PortSpec::new("depth", &DEPTH),
                        PortSpec::new("mask", &MASK),
                        PortSpec::new("camera_info", &<CameraInfo as Message>::KIND),
                        PortSpec::new("occupancy", &OCCUPANCY_GRID),
                        task,
                    ],
                    // No surface by default: today's graphs and recordings stay valid.
                    outputs: vec![
                        PortSpec::new("points", &POINTS),
                        PortSpec::new("footprint", &<Footprint as Message>::KIND),
                    ],
                },
            ),
            (
                OperatorDescriptor::of::<LocalMapOp>(),
                Ports {
                    inputs: vec![
                        PortSpec::new("occupancy", &OCCUPANCY_GRID),
                        PortSpec::new("base_pose", &<Pose2 as Message>::KIND),
                        PortSpec::new("footprint", &<Footprint as Message>::KIND),
                    ],
                    outputs: vec![
                        PortSpec::new("x_free", &OCCUPANCY_GRID),
                        PortSpec::new("local_map", &<LocalMap as Message>::KIND),
                        PortSpec::new("local_map_image", &IMAGE),
                    ],
                },
            ),
        ];
        for (d, ports) in expected {
            for config in [Value::Null, json!({})] {
                assert_eq!((d.ports)(&config).unwrap(), ports, "{} {config}", d.name);
                assert!((d.build)(&config).is_ok(), "{} {config}", d.name);
            }
        }
    }

    #[test]
    fn segmentation_config_errors_name_the_field() {
        let url = "http://127.0.0.1:1/segment";
        assert_config_errors::<SegmentationOp>(&[
            (json!({"backend": "http"}), Some("http.url")),
            (json!({"backend": "http", "http": {"url": ""}}), Some("http.url")),
            (json!({"backend": "http", "http": {"url": "ftp://x"}}), Some("http.url")),
            (json!({"backend": "http", "http": {"url": url, "timeout_ms": 0}}), Some("http.timeout_ms")),
            (json!({"backend": "http", "http": {"url": url}}), None),
            (json!({"backend": "http", "http": {"url": "https://x/segment", "timeout_ms": 1}}), None),
            // The `sim` backend never reads `http`.
            (json!({"http": {"url": "ftp://x", "timeout_ms": 0}}), None),
            (json!({"backend": "sam"}), Some("backend")),
            (json!({"step": {"first_step": -1}}), Some("step.first_step")),
            (json!({"step": {"advance_on_success": true}}), None),
        ]);
    }

    #[test]
    fn backproject_config_errors_name_the_field() {
        assert_config_errors::<BackprojectOp>(&[
            (json!({"floor_tolerance_m": -0.1}), Some("floor_tolerance_m")),
            (json!({"floor_tolerance_m": -0.1, "surface": true}), Some("floor_tolerance_m")),
            (json!({"floor_tolerance_m": 0.0, "surface": true}), None),
            (json!({"floor_tolerance_m": "low"}), Some("floor_tolerance_m")),
            (json!({"surface": "yes"}), Some("surface")),
            (json!({"check_tops": false, "surface": true}), None),
        ]);
    }

    #[test]
    fn local_map_config_errors_name_the_field() {
        assert_config_errors::<LocalMapOp>(&[
            (json!({"clearance_m": -1.0}), Some("clearance_m")),
            (json!({"clearance_m": 0.0}), None),
            (json!({"local_resolution": 0.0}), Some("local_resolution")),
            (json!({"local_resolution": -0.05}), Some("local_resolution")),
            (json!({"local_width": 0}), Some("local_width")),
            (json!({"local_width": 4097}), Some("local_width")),
            (json!({"local_height": 0}), Some("local_height")),
            (json!({"local_width": 4096, "local_height": 1}), None),
            (json!({"local_width": -1}), Some("local_width")),
            (json!({"obstacle_heights": true, "footprint_is_obstacle": false}), None),
        ]);
    }

    /// A misspelt key is reported at that key (serde's error, before `validate`), nested
    /// keys at their path.
    #[test]
    fn unknown_keys_are_reported_at_the_key() {
        let recording = json!({"recording": "run.mcap", "nodes": "sim"});
        let rows = [
            (OperatorDescriptor::of::<SegmentationOp>(), json!({"bakend": "sim"}), "bakend"),
            (OperatorDescriptor::of::<SegmentationOp>(), json!({"http": {"urll": "http://x"}}), "http.urll"),
            (OperatorDescriptor::of::<BackprojectOp>(), json!({"step": {"advance": true}}), "step.advance"),
            (OperatorDescriptor::of::<LocalMapOp>(), json!({"clearence_m": 0.4}), "clearence_m"),
            (OperatorDescriptor::of::<crate::recorded_sensors::RecordedSensors>(), recording, "nodes"),
        ];
        for (d, config, path) in rows {
            let err = (d.ports)(&config).unwrap_err();
            assert_eq!(err.path, path, "{} {config}: {err}", d.name);
            assert!(err.message.contains("unknown field"), "{} {config}: {err}", d.name);
        }
    }

    #[test]
    fn backproject_surface_feeds_the_local_map_obstacles() {
        // A box 0.27 m tall on the floor; the map (as the simulator draws it) has the box's cells occupied.
        let mut scene = Scene::looking_down(160, 120, 0.8);
        scene.shapes.extend([Shape::Floor, Shape::Box { min: [1.512, -0.188, 0.0], max: [1.838, 0.237, 0.27] }]);
        let (depth, hits) = scene.render();
        let mask = Mask {
            width: 160,
            height: 120,
            data: hits.iter().map(|h| matches!(h, Some(h) if h.shape == 1) as u8).collect(),
        };
        let frame = GridFrame { width: 200, height: 200, resolution: 0.05f32 as f64, origin_x: -5.0, origin_y: -5.0 };
        let box_cell = frame.index(frame.cell_of(1.7, 0.0).unwrap());
        let behind = frame.index(frame.cell_of(-2.0, 0.0).unwrap());
        let mut cells = vec![CELL_FREE; frame.len()];
        cells[box_cell] = CELL_OCCUPIED;
        cells[behind] = CELL_OCCUPIED;
        let map = OccupancyGrid {
            width: 200,
            height: 200,
            resolution: 0.05,
            origin_x: -5.0,
            origin_y: -5.0,
            cells,
            heights: None,
        };

        let mut bp = BackprojectOp::new(BackprojectConfig { surface: true, ..Default::default() }).unwrap();
        let mut out = Captured::default();
        feed(&mut bp, &mut out, "task", &task(&["box"])).unwrap();
        feed(&mut bp, &mut out, "camera_info", &scene.camera).unwrap();
        feed(&mut bp, &mut out, "occupancy", &map).unwrap();
        feed(&mut bp, &mut out, "depth", &depth).unwrap();
        assert!(out.sent.is_empty(), "waits for the mask");
        feed(&mut bp, &mut out, "mask", &mask).unwrap();
        let order: Vec<&str> = out.sent.iter().map(|m| m.0.as_str()).collect();
        assert_eq!(order, ["points", "surface", "footprint"], "once per mask, the surface before the footprint");
        let surface = out.decoded::<OccupancyGrid>("surface").remove(0);
        assert_eq!(GridFrame::of(&surface), GridFrame::of(&map));
        assert_eq!(surface.cells[box_cell], CELL_OCCUPIED);
        assert!((surface.heights.as_ref().unwrap()[box_cell] - 0.27).abs() < 3e-3);
        let footprint = out.decoded::<Footprint>("footprint").remove(0);

        // local-map: nothing until both the footprint and the surface are there, in either order.
        let config = LocalMapConfig { obstacle_heights: true, ..Default::default() };
        for first_surface in [false, true] {
            let mut lm = LocalMapOp::new(config.clone()).unwrap();
            let mut out = Captured::default();
            feed(&mut lm, &mut out, "occupancy", &map).unwrap();
            feed(&mut lm, &mut out, "base_pose", &Pose2 { x: 0.0, y: 0.0, yaw: 0.0 }).unwrap();
            if first_surface {
                feed(&mut lm, &mut out, "surface", &surface).unwrap();
                assert!(out.sent.is_empty(), "waits for the footprint");
                feed(&mut lm, &mut out, "footprint", &footprint).unwrap();
            } else {
                feed(&mut lm, &mut out, "footprint", &footprint).unwrap();
                assert!(out.sent.is_empty(), "waits for the surface");
                feed(&mut lm, &mut out, "surface", &surface).unwrap();
            }
            let order: Vec<&str> = out.sent.iter().map(|m| m.0.as_str()).collect();
            assert_eq!(order, ["x_free", "obstacles", "local_map", "local_map_image"]);
            let obstacles = out.decoded::<OccupancyGrid>("obstacles").remove(0);
            assert_eq!(obstacles.cells, map.cells);
            let h = obstacles.heights.unwrap();
            assert!((h[box_cell] - 0.27).abs() < 3e-3, "{}", h[box_cell]);
            assert!(h[behind].is_nan(), "never seen");
            assert_eq!(h[frame.index(frame.cell_of(1.0, 1.0).unwrap())], 0.0);
            // The next observation: a new pose and footprint alone do not send.
            feed(&mut lm, &mut out, "base_pose", &Pose2 { x: 0.5, y: 0.0, yaw: 0.0 }).unwrap();
            feed(&mut lm, &mut out, "footprint", &footprint).unwrap();
            assert_eq!(out.decoded::<OccupancyGrid>("x_free").len(), 1);
            feed(&mut lm, &mut out, "surface", &surface).unwrap();
            assert_eq!(
                (out.decoded::<OccupancyGrid>("x_free").len(), out.decoded::<OccupancyGrid>("obstacles").len()),
                (2, 2)
            );
        }

        // A surface on another grid than the map: the error names both.
        let mut lm = LocalMapOp::new(LocalMapConfig {
            obstacle_heights: true,
            footprint_is_obstacle: false,
            ..Default::default()
        })
        .unwrap();
        let mut out = Captured::default();
        feed(&mut lm, &mut out, "occupancy", &map).unwrap();
        feed(&mut lm, &mut out, "base_pose", &Pose2 { x: 0.0, y: 0.0, yaw: 0.0 }).unwrap();
        assert!(out.sent.is_empty(), "waits for the surface");
        let shifted = OccupancyGrid { origin_x: -4.0, ..surface.clone() };
        let err = feed(&mut lm, &mut out, "surface", &shifted).unwrap_err().to_string();
        assert!(err.contains("from (-4, -5)") && err.contains("from (-5, -5)"), "{err}");
        // The map moves onto the surface's grid: they fit, and the waiting surface is sent.
        let moved = OccupancyGrid { origin_x: -4.0, ..map.clone() };
        feed(&mut lm, &mut out, "occupancy", &moved).unwrap();
        assert_eq!(out.decoded::<OccupancyGrid>("obstacles").len(), 1);
        // A map on another grid drops the stored surface: the next send waits for a new one.
        feed(&mut lm, &mut out, "occupancy", &map).unwrap();
        feed(&mut lm, &mut out, "base_pose", &Pose2 { x: 0.1, y: 0.0, yaw: 0.0 }).unwrap();
        assert_eq!(out.decoded::<OccupancyGrid>("obstacles").len(), 1);
        feed(&mut lm, &mut out, "surface", &surface).unwrap();
        assert_eq!(out.decoded::<OccupancyGrid>("obstacles").len(), 2);
        // An input that is not configured is refused.
        let err = feed(&mut lm, &mut out, "footprint", &footprint).unwrap_err();
        assert!(err.to_string().contains("no input `footprint`"), "{err}");
        let err =
            feed(&mut LocalMapOp::new(LocalMapConfig::default()).unwrap(), &mut out, "surface", &surface).unwrap_err();
        assert!(err.to_string().contains("no input `surface`"), "{err}");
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

        let map = OccupancyGrid {
            width: 200,
            height: 200,
            resolution: 0.05,
            origin_x: -5.0,
            origin_y: -5.0,
            cells: vec![CELL_FREE; 40_000],
            heights: None,
        };
        let mut bp = BackprojectOp::new(BackprojectConfig::default()).unwrap();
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
        assert!(out.decoded::<OccupancyGrid>("surface").is_empty(), "no surface unless configured");
        assert_eq!(footprints[0].object, "box");
        assert_eq!(points[0].points.len() as u32, footprints[0].point_count);
        assert_eq!(points[0].frame, PointFrame::World);
        assert_eq!(footprints[0].cells.len(), 63);

        let mut lm = LocalMapOp::new(LocalMapConfig::default()).unwrap();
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
        let seg =
            Segmentation { width: 2, height: 1, ids: vec![0, 0], names: BTreeMap::from([("can".to_string(), 3)]) };
        feed(&mut op, &mut out, "task", &task(&["box"])).unwrap();
        let err = feed(&mut op, &mut out, "segmentation", &seg).unwrap_err();
        assert!(err.to_string().contains("`box` is not in"), "{err}");

        let mut bp = BackprojectOp::new(BackprojectConfig::default()).unwrap();
        let depth = DepthImage { width: 2, height: 1, data: vec![f32::NAN, 0.0] };
        let mut cam = Scene::looking_down(2, 1, 0.5).camera;
        feed(&mut bp, &mut out, "task", &task(&["box"])).unwrap();
        feed(&mut bp, &mut out, "depth", &depth).unwrap();
        feed(
            &mut bp,
            &mut out,
            "occupancy",
            &OccupancyGrid {
                width: 1,
                height: 1,
                resolution: 0.05,
                origin_x: 0.0,
                origin_y: 0.0,
                cells: vec![0],
                heights: None,
            },
        )
        .unwrap();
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
