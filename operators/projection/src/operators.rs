//! The thin `Operator` wrappers around the cores: `arrow-renderer`, `keypoint-clusterer` and
//! `round-heatmap`.
//! They keep the latest sensor messages, run a core when its trigger arrives (and every input it
//! needs is there), and send what the core returns.
//!
//! Each operator's port names are the constants of its `*_port` module ([`arrow_renderer_port`],
//! [`keypoint_clusterer_port`], [`crate::heatmap::round_heatmap_port`]).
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
//! * `affordance_rgb`: I_aff in the configured variant, once per footprint, when the direction
//!   arrives (none when the VLM had no direction), in every variant: with "A" for `full` and
//!   `no_arrows`, without it for `no_direction`, the plain RGB for `no_projection`. The executor
//!   holds the affordance point until it comes, so its timing is the same in every variant;
//!   sent at once for the variants without "A", it came before the direction and the executor
//!   waited for it for ever;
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
use dataflow_api::messages::perception::Footprint;
use dataflow_api::messages::planning::{CandidateSet, PromptImages};
use dataflow_api::messages::projection::{ArrowInfo, ArrowSet};
use dataflow_api::messages::sensor::{
    CameraInfo, DepthEncoding, DepthImage, DepthView, EncodedImage, Image, ImageFormat, Mask, MaskView, OccupancyGrid,
    Pose2,
};
use dataflow_api::messages::vlm::{CandidatePoint, DirectionDecision, DirectionRequest, ImageRole, PointRequest};
use dataflow_api::step::{StepConfig, StepTracker};
use dataflow_api::{
    BuiltinOperator, ConfigError, Context, Flow, Operator, OperatorError, Ports, Received, Validate, View,
};
use serde::{Deserialize, Serialize};

use crate::affordance_rgb::{
    ArrowDrawing, RgbFrame, RgbRendering, RgbStyle, render_affordance_rgb, render_candidates_rgb,
};
use crate::arrows::{ArrowLayoutConfig, ArrowScene, FloorArrow, Variant, layout_arrows};
use crate::canvas::Canvas;
use crate::error::ProjectionError;
use crate::keypoints::{ClusterConfig, FeatureFrame, SensorFeatures, SensorFeaturesConfig, cluster_keypoints};
use crate::obstacle_map::{MapOverlay, MapRendering, MapStyle, render_obstacle_map};

/// The inputs of the step count, shared by both operators that send VLM requests (the rule is
/// `dataflow_api::step`, the one every operator follows).
pub mod step_port {
    pub use dataflow_api::step::{OUTCOME, TASK};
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
    encoding: DepthEncoding,
    bytes: Vec<u8>,
}

impl DepthBytes {
    fn from_msg(msg: &Received<'_>) -> Result<DepthBytes, OperatorError> {
        let v: DepthView<'_> = msg.view()?;
        Ok(DepthBytes { width: v.width, height: v.height, encoding: v.encoding, bytes: v.bytes.to_vec() })
    }
    fn view(&self) -> DepthView<'_> {
        DepthView { width: self.width, height: self.height, encoding: self.encoding, bytes: &self.bytes }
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

impl Validate for ArrowRendererConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        self.layout.validate().map_err(|e| e.within("layout"))?;
        self.map.validate().map_err(|e| e.within("map"))
    }
}

/// The ports of `arrow-renderer` (what each image is and when it is sent: see the module docs).
pub mod arrow_renderer_port {
    use dataflow_api::Output;
    use dataflow_api::messages::projection::ArrowSet;
    use dataflow_api::messages::sensor::EncodedImage;
    use dataflow_api::messages::vlm::DirectionRequest;

    pub use super::step_port::{OUTCOME, TASK};

    pub const RGB: &str = "rgb";
    pub const DEPTH: &str = "depth";
    pub const CAMERA_INFO: &str = "camera_info";
    /// The global occupancy grid.
    pub const OCCUPANCY: &str = "occupancy";
    pub const BASE_POSE: &str = "base_pose";
    /// R_t and c_t; each one starts a new rendering.
    pub const FOOTPRINT: &str = "footprint";
    /// The VLM ranker's chosen arrow "A".
    pub const DIRECTION: &str = "direction";
    /// The sampler's candidates of a round.
    pub const CANDIDATES: &str = "candidates";

    /// The RGB image with the 12 numbered arrows and no "A" (the direction query's image).
    pub const DIRECTION_RGB: Output<EncodedImage> = Output::new("direction_rgb");
    /// I_aff in the configured variant.
    pub const AFFORDANCE_RGB: Output<EncodedImage> = Output::new("affordance_rgb");
    /// M_local^+ with the round's numbered candidates.
    pub const OBSTACLE_MAP_PLUS: Output<EncodedImage> = Output::new("obstacle_map_plus");
    /// The plain RGB image with the numbered candidates (PIVOT(I)).
    pub const CANDIDATE_RGB: Output<EncodedImage> = Output::new("candidate_rgb");
    /// The arrows as drawn.
    pub const ARROWS: Output<ArrowSet> = Output::new("arrows");
    /// The VLM ranker's request (only with `vlm_requests`).
    pub const DIRECTION_REQUEST: Output<DirectionRequest> = Output::new("direction_request");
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

    /// The variant's Obstacle Map+ with candidates, and the check of its labels.
    pub fn obstacle_map(
        &self,
        inputs: &RenderInputs<'_>,
        arrows: &[FloorArrow],
        selected: Option<u8>,
        candidates: &[(u32, [f64; 2])],
    ) -> Result<MapRendering, ProjectionError> {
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
    steps: StepTracker,
}

impl BuiltinOperator for ArrowRendererOp {
    const NAME: &'static str = "arrow-renderer";
    const SUMMARY: &'static str =
        "Affordance RGB and Obstacle Map+ (12 numbered arrows, \"A\", fan F_t, candidates; ablation variants)";
    type Config = ArrowRendererConfig;

    fn ports(config: &ArrowRendererConfig) -> Ports {
        use arrow_renderer_port as port;
        let ports = Ports::new()
            .input::<Image>(port::RGB)
            .input::<DepthImage>(port::DEPTH)
            .input::<CameraInfo>(port::CAMERA_INFO)
            .input::<OccupancyGrid>(port::OCCUPANCY)
            .input::<Pose2>(port::BASE_POSE)
            .input::<Footprint>(port::FOOTPRINT)
            // Without a direction: the direction query's image only, no Affordance RGB, and
            // candidates drawn without "A"; without candidates: no map or candidate image.
            .optional_input::<DirectionDecision>(port::DIRECTION)
            .optional_input::<CandidateSet>(port::CANDIDATES)
            .output(&port::DIRECTION_RGB)
            .output(&port::AFFORDANCE_RGB)
            .output(&port::OBSTACLE_MAP_PLUS)
            .output(&port::CANDIDATE_RGB)
            .output(&port::ARROWS);
        if config.vlm_requests { config.step.inputs(ports).output(&port::DIRECTION_REQUEST) } else { ports }
    }

    fn new(config: ArrowRendererConfig) -> Result<Self, ConfigError> {
        let steps = StepTracker::new(config.step.clone());
        Ok(ArrowRendererOp {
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
        })
    }
}

impl ArrowRendererOp {
    /// Runs whatever is pending and possible now.
    fn pump(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        use arrow_renderer_port as port;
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
                    &port::DIRECTION_REQUEST,
                    &DirectionRequest { step: self.steps.index(), arrows: arrow_set.vlm_arrows() },
                )?;
            }
            ctx.send(&port::DIRECTION_RGB, &png(&query.canvas)?)?;
            ctx.send(&port::ARROWS, &arrow_set)?;
            self.laid = Some(Laid { arrows, arrow_set });
        }
        let Some(laid) = &mut self.laid else { return Ok(()) };
        if self.direction_pending {
            self.direction_pending = false;
            let selected = self.direction.flatten();
            laid.arrow_set.selected = if variant.draws_direction() { selected } else { None };
            ctx.send(&port::ARROWS, &laid.arrow_set)?;
            if selected.is_some() {
                // `affordance_rgb` draws "A" only in the variants that have it.
                let aff = core.affordance_rgb(&inputs, &laid.arrows, selected).map_err(core_error)?;
                ctx.send(&port::AFFORDANCE_RGB, &png(&aff.canvas)?)?;
            }
        }
        while let Some(set) = self.candidates.pop_front() {
            let points: Vec<(u32, [f64; 2])> = set.candidates.iter().map(|c| (c.index, [c.x, c.y])).collect();
            match set.images {
                PromptImages::MapAndAffordanceRgb => {
                    let map = core
                        .obstacle_map(&inputs, &laid.arrows, self.direction.flatten(), &points)
                        .map_err(core_error)?;
                    ctx.send(&port::OBSTACLE_MAP_PLUS, &png(&map.canvas)?)?;
                }
                PromptImages::Rgb => {
                    let (canvas, _) =
                        render_candidates_rgb(&inputs.frame, &points, &core.config.rgb).map_err(core_error)?;
                    ctx.send(&port::CANDIDATE_RGB, &png(&canvas)?)?;
                }
            }
        }
        Ok(())
    }
}

impl Operator for ArrowRendererOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        use arrow_renderer_port as port;
        match msg.input {
            port::RGB => self.rgb = Some(msg.view::<dataflow_api::messages::sensor::ImageView<'_>>()?.to_owned()),
            port::DEPTH => self.depth = Some(DepthBytes::from_msg(&msg)?),
            port::CAMERA_INFO => self.camera = Some(msg.decode()?),
            port::OCCUPANCY => self.occupancy = Some(msg.decode()?),
            port::BASE_POSE => self.base = Some(msg.decode()?),
            port::FOOTPRINT => {
                self.footprint = Some(msg.decode()?);
                self.footprint_pending = true;
                self.laid = None;
                self.direction = None;
                self.direction_pending = false;
            }
            port::DIRECTION => {
                let d: DirectionDecision = msg.decode()?;
                let arrow = match d.arrow {
                    Some(a) if (1..=12).contains(&a) => Some(a as u8),
                    Some(a) => return Err(core_error(ProjectionError::BadDirection(a))),
                    None => None,
                };
                self.direction = Some(arrow);
                self.direction_pending = true;
            }
            port::CANDIDATES => self.candidates.push_back(msg.decode()?),
            port::TASK => {
                self.steps.on_task(msg.decode()?);
            }
            port::OUTCOME => {
                self.steps.on_outcome(&msg.decode()?);
            }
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

impl Validate for KeypointClustererConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        self.cluster.validate().map_err(|e| e.within("cluster"))
    }
}

/// The ports of `keypoint-clusterer`.
pub mod keypoint_clusterer_port {
    use dataflow_api::Output;
    use dataflow_api::messages::projection::Keypoints;
    use dataflow_api::messages::sensor::EncodedImage;
    use dataflow_api::messages::vlm::PointRequest;

    pub use super::step_port::{OUTCOME, TASK};

    pub const RGB: &str = "rgb";
    pub const DEPTH: &str = "depth";
    pub const CAMERA_INFO: &str = "camera_info";
    /// The object mask; each one triggers a clustering.
    pub const MASK: &str = "mask";

    pub const KEYPOINTS: Output<Keypoints> = Output::new("keypoints");
    /// The RGB image with the numbered keypoints (PNG).
    pub const ANNOTATED: Output<EncodedImage> = Output::new("annotated");
    /// The VLM ranker's request (only with `vlm_requests`).
    pub const POINT_REQUEST: Output<PointRequest> = Output::new("point_request");
}

/// The `keypoint-clusterer` operator.
pub struct KeypointClustererOp {
    config: KeypointClustererConfig,
    rgb: Option<Image>,
    depth: Option<DepthBytes>,
    camera: Option<CameraInfo>,
    mask: Option<Mask>,
    steps: StepTracker,
}

impl BuiltinOperator for KeypointClustererOp {
    const NAME: &'static str = "keypoint-clusterer";
    const SUMMARY: &'static str = "affordance-point candidates: per-pixel features in the mask, cosine k-means (k=20), 0.08 m pruning, annotated image";
    type Config = KeypointClustererConfig;

    fn ports(config: &KeypointClustererConfig) -> Ports {
        use keypoint_clusterer_port as port;
        let ports = Ports::new()
            .input::<Image>(port::RGB)
            .input::<DepthImage>(port::DEPTH)
            .input::<CameraInfo>(port::CAMERA_INFO)
            .input::<Mask>(port::MASK)
            .output(&port::KEYPOINTS)
            .output(&port::ANNOTATED);
        if config.vlm_requests { config.step.inputs(ports).output(&port::POINT_REQUEST) } else { ports }
    }

    fn new(config: KeypointClustererConfig) -> Result<Self, ConfigError> {
        let steps = StepTracker::new(config.step.clone());
        Ok(KeypointClustererOp { config, rgb: None, depth: None, camera: None, mask: None, steps })
    }
}

impl KeypointClustererOp {
    fn pump(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        use keypoint_clusterer_port as port;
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
        ctx.send(&port::KEYPOINTS, &out.keypoints)?;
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
            ctx.send(&port::POINT_REQUEST, &PointRequest { step: self.steps.index(), keypoints })?;
        }
        ctx.send(&port::ANNOTATED, &png(&out.annotated)?)?;
        Ok(())
    }
}

impl Operator for KeypointClustererOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        use keypoint_clusterer_port as port;
        match msg.input {
            port::RGB => self.rgb = Some(msg.view::<dataflow_api::messages::sensor::ImageView<'_>>()?.to_owned()),
            port::DEPTH => self.depth = Some(DepthBytes::from_msg(&msg)?),
            port::CAMERA_INFO => self.camera = Some(msg.decode()?),
            port::MASK => {
                self.mask = Some(
                    MaskView::view_body(msg.body)
                        .map_err(|source| OperatorError::Decode { input: msg.input.into(), source })?
                        .to_owned(),
                );
            }
            port::TASK => {
                self.steps.on_task(msg.decode()?);
            }
            port::OUTCOME => {
                self.steps.on_outcome(&msg.decode()?);
            }
            other => return Err(OperatorError::failed(format!("keypoint-clusterer has no input `{other}`"))),
        }
        self.pump(ctx)?;
        Ok(Flow::Continue)
    }
}
