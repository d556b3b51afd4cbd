//! The thin `Operator` wrappers around the cores: `arrow-renderer`, `keypoint-clusterer` and
//! `round-heatmap`.
//! They keep the latest sensor messages, run a core when its trigger arrives (and every input it
//! needs is there), and send what the core returns.
//!
//! # `arrow-renderer`
//! Inputs: `rgb` (Image), `depth` (DepthImage), `camera_info` (CameraInfo), `occupancy`
//! (OccupancyGrid, the global map), `base_pose` (Pose2), `footprint` (Footprint: R_t, c_t),
//! `direction` (DirectionDecision, from the VLM ranker), `candidates` (CandidateSet, from the
//! sampler), and `task` (Task) when `vlm_requests` is on.
//!
//! Outputs (PNG as `EncodedImage`):
//! * `direction_rgb`: the RGB image with the 12 numbered arrows and no "A" (the direction
//!   query's image), one per footprint;
//! * `affordance_rgb`: I_aff in the configured variant, once per footprint: when the direction
//!   arrives for the variants with "A" (`full`, `no_arrows`; none when the VLM had no
//!   direction), right after `direction_rgb` for `no_direction` and `no_projection` (plain RGB);
//! * `obstacle_map_plus`: M_local^+ in the variant with the round's numbered candidates, one per
//!   `CandidateSet` whose `images` is `map_and_affordance_rgb`;
//! * `candidate_rgb`: the plain RGB image with the numbered candidates on the floor, one per
//!   `CandidateSet` whose `images` is `rgb` (PIVOT(I));
//! * `arrows` (ArrowSet): the arrows as drawn, per footprint and again with "A" once chosen;
//! * `direction_request` (DirectionRequest, when `vlm_requests`): the VLM ranker's request,
//!   one per footprint, sent just before its `direction_rgb`. Its `step` is the current task
//!   step by the perception operators' rule (see [`StepConfig`]).
//!
//! # `keypoint-clusterer`
//! Inputs: `rgb`, `depth`, `camera_info`, `mask` (Mask; the trigger), and `task` when
//! `vlm_requests` is on. Outputs: `keypoints` (Keypoints), `annotated` (EncodedImage, PNG), and
//! `point_request` (PointRequest, when `vlm_requests`; `step` as for the renderer), sent just
//! before its `annotated` image.
//!
//! # `round-heatmap`
//! Inputs: `x_free` (OccupancyGrid, X_free: 0 = free, 100 = not, 255 = unknown) and `rounds`
//! (RoundRecord, from the sampler; the trigger). Output: `heatmap` (EncodedImage, PNG), one per
//! `RoundRecord`, drawn on the latest X_free by [`crate::heatmap::render_round_heatmap`].
//! Records that come before any X_free are held (at most
//! [`crate::heatmap::MAX_HELD_RECORDS`]); if the inputs end with records still held, the
//! operator fails naming how many were dropped. Config: [`crate::heatmap::HeatmapStyle`]
//! (`crop_radius_m` 2.5, `size_px` 400, `blur_cells` 1).

use dataflow_api::geometry::{Cell, GridFrame};
use dataflow_api::message::Message;
use dataflow_api::messages::perception::Footprint;
use dataflow_api::messages::planning::{CandidateSet, PromptImages};
use dataflow_api::messages::projection::{ArrowInfo, ArrowSet, Keypoints};
use dataflow_api::messages::sensor::{
    CameraInfo, DEPTH, DepthView, ENCODED_IMAGE, EncodedImage, IMAGE, Image, ImageFormat, MASK, MaskView,
    OCCUPANCY_GRID, OccupancyGrid, Pose2,
};
use dataflow_api::messages::sim::{Outcome, Task};
use dataflow_api::messages::vlm::{CandidatePoint, DirectionDecision, DirectionRequest, ImageRole, PointRequest};
use dataflow_api::operator::{ConfigError, parse_config};
use dataflow_api::{Context, Flow, Operator, OperatorDescriptor, OperatorError, PortSpec, Ports, Received, View};
use serde::{Deserialize, Serialize};

use crate::affordance_rgb::{
    ArrowDrawing, RgbFrame, RgbRendering, RgbStyle, render_affordance_rgb, render_candidates_rgb,
};
use crate::arrows::{ArrowLayoutConfig, ArrowScene, FloorArrow, Variant, layout_arrows};
use crate::canvas::Canvas;
use crate::error::ProjectionError;
use crate::heatmap::{RoundHeatmapConfig, RoundHeatmapOp};
use crate::keypoints::{ClusterConfig, FeatureFrame, SensorFeatures, SensorFeaturesConfig, cluster_keypoints};
use crate::obstacle_map::{MapOverlay, MapStyle, render_obstacle_map};

/// Which task step is current, by the same rule as the perception operators
/// (`dataflow_perception::step`): `first_step` plus the successful `execute` outcomes since the
/// latest `Task` (counted only with `advance_on_success`, which adds an `outcome` input).
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StepConfig {
    pub first_step: u32,
    pub advance_on_success: bool,
}

#[derive(Debug, Default)]
struct StepCounter {
    config: StepConfig,
    completed: u32,
}

impl StepCounter {
    fn ports(&self, inputs: &mut Vec<PortSpec>) {
        inputs.push(PortSpec::new("task", &<Task as Message>::KIND));
        if self.config.advance_on_success {
            inputs.push(PortSpec::new("outcome", &<Outcome as Message>::KIND));
        }
    }
    fn on_task(&mut self) {
        self.completed = 0;
    }
    fn on_outcome(&mut self, outcome: &Outcome) {
        if self.config.advance_on_success && outcome.command == "execute" && outcome.success == Some(true) {
            self.completed += 1;
        }
    }
    fn current(&self) -> u32 {
        self.config.first_step.saturating_add(self.completed)
    }
}

fn core_error(e: ProjectionError) -> OperatorError {
    OperatorError::failed(e.to_string())
}

fn png(canvas: &Canvas) -> Result<EncodedImage, OperatorError> {
    Ok(EncodedImage { format: ImageFormat::Png, data: canvas.encode_png().map_err(core_error)? })
}

/// A depth image kept as its little-endian bytes, so the cores read it through a `DepthView`.
#[derive(Debug)]
struct DepthBytes {
    width: u32,
    height: u32,
    bytes: Vec<u8>,
}

impl DepthBytes {
    fn from_msg(msg: &Received<'_>) -> Result<DepthBytes, OperatorError> {
        let v: DepthView<'_> = msg.view()?;
        Ok(DepthBytes { width: v.width, height: v.height, bytes: v.bytes.to_vec() })
    }
    fn view(&self) -> DepthView<'_> {
        DepthView { width: self.width, height: self.height, bytes: &self.bytes }
    }
}

// ---------------------------------------------------------------- arrow-renderer

/// Config of `arrow-renderer`. Defaults: the paper's full method (3.0 m arrows, +/-60 deg fan).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArrowRendererConfig {
    /// `full`, `no_arrows`, `no_direction` or `no_projection` (the paper's ablation).
    pub variant: Variant,
    pub layout: ArrowLayoutConfig,
    pub rgb: RgbStyle,
    pub map: MapStyle,
    /// Also take `task` (and `outcome`, see `step`) and send the VLM ranker's `direction_request`.
    pub vlm_requests: bool,
    /// How the request's step is counted.
    pub step: StepConfig,
}

impl ArrowRendererConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        self.layout.validate().map_err(|e| ConfigError(e.to_string()))?;
        self.map.validate().map_err(|e| ConfigError(e.to_string()))
    }

    fn ports(&self) -> Ports {
        let mut inputs = vec![
            PortSpec::new("rgb", &IMAGE),
            PortSpec::new("depth", &DEPTH),
            PortSpec::new("camera_info", &<CameraInfo as Message>::KIND),
            PortSpec::new("occupancy", &OCCUPANCY_GRID),
            PortSpec::new("base_pose", &<Pose2 as Message>::KIND),
            PortSpec::new("footprint", &<Footprint as Message>::KIND),
            PortSpec::new("direction", &<DirectionDecision as Message>::KIND),
            PortSpec::new("candidates", &<CandidateSet as Message>::KIND),
        ];
        let mut outputs = vec![
            PortSpec::new("direction_rgb", &ENCODED_IMAGE),
            PortSpec::new("affordance_rgb", &ENCODED_IMAGE),
            PortSpec::new("obstacle_map_plus", &ENCODED_IMAGE),
            PortSpec::new("candidate_rgb", &ENCODED_IMAGE),
            PortSpec::new("arrows", &<ArrowSet as Message>::KIND),
        ];
        if self.vlm_requests {
            StepCounter { config: self.step.clone(), completed: 0 }.ports(&mut inputs);
            outputs.push(PortSpec::new("direction_request", &<DirectionRequest as Message>::KIND));
        }
        Ports { inputs, outputs }
    }
}

/// The pure core of `arrow-renderer` for one footprint: the arrows, then the images.
#[derive(Debug)]
pub struct ArrowRenderer {
    pub config: ArrowRendererConfig,
}

/// Everything one rendering needs, borrowed.
#[derive(Debug, Clone, Copy)]
pub struct RenderInputs<'a> {
    pub frame: RgbFrame<'a>,
    pub occupancy: &'a OccupancyGrid,
    pub base: &'a Pose2,
    pub footprint_cells: &'a [Cell],
    pub centroid: [f64; 2],
    /// A 3-D point of the object (the footprint's `points_mean`): it must be in the image.
    pub target_point_in_world: [f64; 3],
}

impl ArrowRenderer {
    fn scene<'a>(&self, inputs: &RenderInputs<'a>) -> ArrowScene<'a> {
        ArrowScene {
            centroid: inputs.centroid,
            footprint: inputs.footprint_cells,
            occupancy: inputs.occupancy,
            heading_yaw: inputs.base.yaw,
        }
    }

    /// Lays out the 12 arrows.
    pub fn arrows(&self, inputs: &RenderInputs<'_>) -> Result<Vec<FloorArrow>, ProjectionError> {
        layout_arrows(&self.scene(inputs), &self.config.layout)
    }

    /// The RGB image with the given drawing (plain RGB for `no_projection`).
    pub fn rgb(
        &self,
        inputs: &RenderInputs<'_>,
        arrows: &[FloorArrow],
        drawing: ArrowDrawing,
    ) -> Result<RgbRendering, ProjectionError> {
        render_affordance_rgb(&inputs.frame, inputs.target_point_in_world, arrows, drawing, &self.config.rgb)
    }

    /// The variant's Affordance RGB.
    pub fn affordance_rgb(
        &self,
        inputs: &RenderInputs<'_>,
        arrows: &[FloorArrow],
        selected: Option<u8>,
    ) -> Result<RgbRendering, ProjectionError> {
        let v = self.config.variant;
        let drawing = if v.projects() {
            ArrowDrawing::for_variant(v, selected)
        } else {
            ArrowDrawing { numbered: false, selected: None }
        };
        self.rgb(inputs, arrows, drawing)
    }

    /// The variant's Obstacle Map+ with candidates.
    pub fn obstacle_map(
        &self,
        inputs: &RenderInputs<'_>,
        arrows: &[FloorArrow],
        selected: Option<u8>,
        candidates: &[(u32, [f64; 2])],
    ) -> Result<Canvas, ProjectionError> {
        let v = self.config.variant;
        let overlay = MapOverlay {
            projection: v.projects(),
            drawing: if v.projects() {
                ArrowDrawing::for_variant(v, selected)
            } else {
                ArrowDrawing { numbered: false, selected: None }
            },
            fan_half_angle: self.config.layout.fan_half_angle_deg.to_radians(),
            candidates,
        };
        render_obstacle_map(&self.scene(inputs), inputs.base, arrows, &overlay, &self.config.map)
    }

    /// The `ArrowSet` message for arrows and their visibility in the direction image.
    pub fn arrow_set(
        &self,
        inputs: &RenderInputs<'_>,
        arrows: &[FloorArrow],
        rendering: &RgbRendering,
        selected: Option<u8>,
    ) -> ArrowSet {
        ArrowSet {
            variant: self.config.variant.name().to_string(),
            centroid: inputs.centroid,
            heading_yaw: inputs.base.yaw,
            arrows: arrows
                .iter()
                .zip(&rendering.visibility)
                .map(|(a, vis)| ArrowInfo {
                    index: a.index,
                    yaw_in_world: a.yaw_in_world,
                    start: a.start,
                    end: a.end,
                    length_m: a.length_m,
                    clipped: a.clipped,
                    colour_rgb: a.colour,
                    label_pixel: vis.label_pixel,
                    visible_fraction: vis.visible_fraction,
                })
                .collect(),
            selected: if self.config.variant.draws_direction() { selected } else { None },
            fan_half_angle: self.config.layout.fan_half_angle_deg.to_radians(),
        }
    }
}

/// The renderer's state for the current footprint.
#[derive(Debug)]
struct Laid {
    arrows: Vec<FloorArrow>,
    arrow_set: ArrowSet,
}

/// The `arrow-renderer` operator.
pub struct ArrowRendererOp {
    core: ArrowRenderer,
    rgb: Option<Image>,
    depth: Option<DepthBytes>,
    camera: Option<CameraInfo>,
    occupancy: Option<OccupancyGrid>,
    base: Option<Pose2>,
    footprint: Option<Footprint>,
    laid: Option<Laid>,
    footprint_pending: bool,
    /// The chosen direction of the current footprint: `None` = not yet known,
    /// `Some(None)` = the VLM had none.
    direction: Option<Option<u8>>,
    direction_pending: bool,
    candidates: std::collections::VecDeque<CandidateSet>,
    steps: StepCounter,
}

impl ArrowRendererOp {
    pub fn new(config: ArrowRendererConfig) -> Self {
        let steps = StepCounter { config: config.step.clone(), completed: 0 };
        ArrowRendererOp {
            core: ArrowRenderer { config },
            rgb: None,
            depth: None,
            camera: None,
            occupancy: None,
            base: None,
            footprint: None,
            laid: None,
            footprint_pending: false,
            direction: None,
            direction_pending: false,
            candidates: Default::default(),
            steps,
        }
    }

    /// Runs whatever is pending and possible now.
    fn pump(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let (Some(rgb), Some(depth), Some(camera), Some(occupancy), Some(base), Some(footprint)) =
            (&self.rgb, &self.depth, &self.camera, &self.occupancy, &self.base, &self.footprint)
        else {
            return Ok(());
        };
        let cells: Vec<Cell> = footprint.cells().collect();
        let grid = GridFrame::of(occupancy);
        let same_grid = footprint.grid.width == grid.width
            && footprint.grid.height == grid.height
            && (footprint.grid.resolution - grid.resolution).abs() < 1e-6
            && (footprint.grid.origin_x - grid.origin_x).abs() < 1e-6
            && (footprint.grid.origin_y - grid.origin_y).abs() < 1e-6;
        if !same_grid {
            return Err(core_error(ProjectionError::GridMismatch {
                footprint: format!("{:?}", footprint.grid),
                occupancy: format!("{grid:?}"),
            }));
        }
        let inputs = RenderInputs {
            frame: RgbFrame { rgb: rgb.as_view(), depth: depth.view(), camera },
            occupancy,
            base,
            footprint_cells: &cells,
            centroid: footprint.centroid,
            target_point_in_world: footprint.points_mean,
        };
        let core = &self.core;
        let variant = core.config.variant;
        if self.footprint_pending {
            self.footprint_pending = false;
            let arrows = core.arrows(&inputs).map_err(core_error)?;
            let query = core.rgb(&inputs, &arrows, ArrowDrawing::DIRECTION_QUERY).map_err(core_error)?;
            let arrow_set = core.arrow_set(&inputs, &arrows, &query, None);
            if core.config.vlm_requests {
                ctx.send(
                    "direction_request",
                    &DirectionRequest { step: self.steps.current(), arrows: arrow_set.vlm_arrows() },
                )?;
            }
            ctx.send("direction_rgb", &png(&query.canvas)?)?;
            ctx.send("arrows", &arrow_set)?;
            if !variant.draws_direction() {
                let aff = core.affordance_rgb(&inputs, &arrows, None).map_err(core_error)?;
                ctx.send("affordance_rgb", &png(&aff.canvas)?)?;
            }
            self.laid = Some(Laid { arrows, arrow_set });
        }
        let Some(laid) = &mut self.laid else { return Ok(()) };
        if self.direction_pending {
            self.direction_pending = false;
            let selected = self.direction.flatten();
            laid.arrow_set.selected = if variant.draws_direction() { selected } else { None };
            ctx.send("arrows", &laid.arrow_set)?;
            if variant.draws_direction() && selected.is_some() {
                let aff = core.affordance_rgb(&inputs, &laid.arrows, selected).map_err(core_error)?;
                ctx.send("affordance_rgb", &png(&aff.canvas)?)?;
            }
        }
        while let Some(set) = self.candidates.pop_front() {
            let points: Vec<(u32, [f64; 2])> = set.candidates.iter().map(|c| (c.index, [c.x, c.y])).collect();
            match set.images {
                PromptImages::MapAndAffordanceRgb => {
                    let map = core
                        .obstacle_map(&inputs, &laid.arrows, self.direction.flatten(), &points)
                        .map_err(core_error)?;
                    ctx.send("obstacle_map_plus", &png(&map)?)?;
                }
                PromptImages::Rgb => {
                    let (canvas, _) =
                        render_candidates_rgb(&inputs.frame, &points, &core.config.rgb).map_err(core_error)?;
                    ctx.send("candidate_rgb", &png(&canvas)?)?;
                }
            }
        }
        Ok(())
    }
}

impl Operator for ArrowRendererOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            "rgb" => self.rgb = Some(msg.view::<dataflow_api::messages::sensor::ImageView<'_>>()?.to_owned()),
            "depth" => self.depth = Some(DepthBytes::from_msg(&msg)?),
            "camera_info" => self.camera = Some(msg.decode()?),
            "occupancy" => self.occupancy = Some(msg.decode()?),
            "base_pose" => self.base = Some(msg.decode()?),
            "footprint" => {
                self.footprint = Some(msg.decode()?);
                self.footprint_pending = true;
                self.laid = None;
                self.direction = None;
                self.direction_pending = false;
            }
            "direction" => {
                let d: DirectionDecision = msg.decode()?;
                let arrow = match d.arrow {
                    Some(a) if (1..=12).contains(&a) => Some(a as u8),
                    Some(a) => return Err(core_error(ProjectionError::BadDirection(a))),
                    None => None,
                };
                self.direction = Some(arrow);
                self.direction_pending = true;
            }
            "candidates" => self.candidates.push_back(msg.decode()?),
            "task" => {
                let _task: Task = msg.decode()?;
                self.steps.on_task();
            }
            "outcome" => self.steps.on_outcome(&msg.decode()?),
            other => return Err(OperatorError::failed(format!("arrow-renderer has no input `{other}`"))),
        }
        self.pump(ctx)?;
        Ok(Flow::Continue)
    }
}

// ---------------------------------------------------------------- keypoint-clusterer

/// The feature backends of `keypoint-clusterer`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FeatureBackend {
    /// [`SensorFeatures`]: colour, surface normal and position from the RGB-D frame.
    #[default]
    SensorFeatures,
}

/// Config of `keypoint-clusterer`. Defaults: the paper's k = 20, 0.08 m pruning.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct KeypointClustererConfig {
    pub features: FeatureBackend,
    pub sensor_features: SensorFeaturesConfig,
    pub cluster: ClusterConfig,
    /// k-means seed; `None` = the node's seed (run seed mixed with the node id).
    pub seed: Option<u64>,
    /// Also take `task` (and `outcome`, see `step`) and send the VLM ranker's `point_request`.
    pub vlm_requests: bool,
    /// How the request's step is counted.
    pub step: StepConfig,
}

impl KeypointClustererConfig {
    fn ports(&self) -> Ports {
        let mut inputs = vec![
            PortSpec::new("rgb", &IMAGE),
            PortSpec::new("depth", &DEPTH),
            PortSpec::new("camera_info", &<CameraInfo as Message>::KIND),
            PortSpec::new("mask", &MASK),
        ];
        let mut outputs =
            vec![PortSpec::new("keypoints", &<Keypoints as Message>::KIND), PortSpec::new("annotated", &ENCODED_IMAGE)];
        if self.vlm_requests {
            StepCounter { config: self.step.clone(), completed: 0 }.ports(&mut inputs);
            outputs.push(PortSpec::new("point_request", &<PointRequest as Message>::KIND));
        }
        Ports { inputs, outputs }
    }
}

/// The `keypoint-clusterer` operator.
pub struct KeypointClustererOp {
    config: KeypointClustererConfig,
    rgb: Option<Image>,
    depth: Option<DepthBytes>,
    camera: Option<CameraInfo>,
    mask: Option<dataflow_api::messages::sensor::Mask>,
    steps: StepCounter,
}

impl KeypointClustererOp {
    pub fn new(config: KeypointClustererConfig) -> Self {
        let steps = StepCounter { config: config.step.clone(), completed: 0 };
        KeypointClustererOp { config, rgb: None, depth: None, camera: None, mask: None, steps }
    }

    fn pump(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let (Some(rgb), Some(depth), Some(camera)) = (&self.rgb, &self.depth, &self.camera) else { return Ok(()) };
        let Some(mask) = self.mask.take() else { return Ok(()) };
        let frame = FeatureFrame { rgb: rgb.as_view(), depth: depth.view(), camera };
        let view = MaskView {
            width: mask.width,
            height: mask.height,
            pixel_count: mask.pixel_count(),
            bbox: mask.bbox(),
            data: &mask.data,
        };
        let features = match self.config.features {
            FeatureBackend::SensorFeatures => SensorFeatures { config: self.config.sensor_features.clone() },
        };
        let seed = self.config.seed.unwrap_or_else(|| ctx.node_seed());
        let out = cluster_keypoints(&frame, &view, &features, &self.config.cluster, seed).map_err(core_error)?;
        ctx.send("keypoints", &out.keypoints)?;
        if self.config.vlm_requests {
            let keypoints = out
                .keypoints
                .keypoints
                .iter()
                .map(|k| CandidatePoint {
                    index: k.index,
                    x: k.point_in_world[0],
                    y: k.point_in_world[1],
                    z: Some(k.point_in_world[2]),
                    visible_in: vec![ImageRole::KeypointRgb],
                })
                .collect();
            ctx.send("point_request", &PointRequest { step: self.steps.current(), keypoints })?;
        }
        ctx.send("annotated", &png(&out.annotated)?)?;
        Ok(())
    }
}

impl Operator for KeypointClustererOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            "rgb" => self.rgb = Some(msg.view::<dataflow_api::messages::sensor::ImageView<'_>>()?.to_owned()),
            "depth" => self.depth = Some(DepthBytes::from_msg(&msg)?),
            "camera_info" => self.camera = Some(msg.decode()?),
            "mask" => {
                self.mask = Some(
                    MaskView::view_body(msg.body)
                        .map_err(|source| OperatorError::Decode { input: msg.input.into(), source })?
                        .to_owned(),
                );
            }
            "task" => {
                let _task: Task = msg.decode()?;
                self.steps.on_task();
            }
            "outcome" => self.steps.on_outcome(&msg.decode()?),
            other => return Err(OperatorError::failed(format!("keypoint-clusterer has no input `{other}`"))),
        }
        self.pump(ctx)?;
        Ok(Flow::Continue)
    }
}

// ---------------------------------------------------------------- registration

pub(crate) fn descriptors() -> [OperatorDescriptor; 3] {
    [
        OperatorDescriptor {
            name: "arrow-renderer",
            summary: "Affordance RGB and Obstacle Map+ (12 numbered arrows, \"A\", fan F_t, candidates; ablation variants)",
            ports: |v| {
                let c: ArrowRendererConfig = parse_config(v)?;
                c.validate()?;
                Ok(c.ports())
            },
            build: |v| {
                let c: ArrowRendererConfig = parse_config(v)?;
                c.validate()?;
                Ok(Box::new(ArrowRendererOp::new(c)))
            },
        },
        OperatorDescriptor {
            name: "keypoint-clusterer",
            summary: "affordance-point candidates: per-pixel features in the mask, cosine k-means (k=20), 0.08 m pruning, annotated image",
            ports: |v| {
                let c: KeypointClustererConfig = parse_config(v)?;
                c.cluster.validate().map_err(|e| ConfigError(e.to_string()))?;
                Ok(c.ports())
            },
            build: |v| {
                let c: KeypointClustererConfig = parse_config(v)?;
                c.cluster.validate().map_err(|e| ConfigError(e.to_string()))?;
                Ok(Box::new(KeypointClustererOp::new(c)))
            },
        },
        OperatorDescriptor {
            name: "round-heatmap",
            summary: "heat map PNG of a round's candidate distribution p(x) on X_free around g, with shown candidates, VLM picks, g and mu",
            ports: |v| {
                let c: RoundHeatmapConfig = parse_config(v)?;
                c.validate().map_err(|e| ConfigError(e.to_string()))?;
                Ok(c.ports())
            },
            build: |v| {
                let c: RoundHeatmapConfig = parse_config(v)?;
                c.validate().map_err(|e| ConfigError(e.to_string()))?;
                Ok(Box::new(RoundHeatmapOp::new(c)))
            },
        },
    ]
}
