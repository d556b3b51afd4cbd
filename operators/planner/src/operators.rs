//! The thin `Operator` wrappers: they decode inputs, call the pure cores, and send what the
//! cores return. Ports and behaviour are documented in the crate docs; each operator's port
//! names are the constants of its `*_port` module.
//!
//! | operator | type | config |
//! |---|---|---|
//! | `coarse-to-fine-sampler` | [`CoarseToFineSampler`] | [`SamplerNodeConfig`] |
//! | `pivot-sampler` | [`PivotSampler`] | [`PivotNodeConfig`] |
//! | `coarse-navigation` | [`CoarseNavigation`] | [`CoarseNavigationConfig`] |
//! | `fixed-distance-placement` | [`FixedDistancePlacement`] | [`FixedDistanceConfig`] |

use dataflow_api::messages::planning::{
    BasePlacement, CandidateRanking, CandidateSet, NavigationOutcome, NavigationPlan, PathPlanner, PlacementMethod,
    PlacementOutcome, PlannedPath, PlanningFailure, PlanningFailureKind, PromptImages,
};
use dataflow_api::messages::sensor::{CameraInfo, OccupancyGrid, PointFrame, Points, Pose2};
use dataflow_api::messages::sim::{GroundTruth, Task};
use dataflow_api::messages::vlm::{CandidatePoint, ImageRole, PointChoice, Ranking, RankingRequest};
use dataflow_api::operator::{ConfigError, Validate, mix_seed};
use dataflow_api::{BuiltinOperator, Context, Flow, Operator, OperatorError, Ports, Received};
use serde::{Deserialize, Serialize};

use crate::error::PlannerError;
use crate::navigation::{PlannerSettings, coarse_navigation, fixed_distance_placement};
use crate::pivot::{Pivot, PivotConfig};
use crate::reach::{ReachInputs, ReachScorer};
use crate::sampler::{Next, Sampler, SamplerConfig, Step};
use dataflow_kinematics::reach_term::{ReachTerm, ReachTermConfig};

// ---------------------------------------------------------------- ports

/// The ports of `coarse-to-fine-sampler` and `pivot-sampler` (both a [`LoopOperator`]).
pub mod loop_port {
    use dataflow_api::Output;
    use dataflow_api::messages::planning::{BasePlacement, CandidateSet, RoundRecord};
    use dataflow_api::messages::vlm::RankingRequest;

    /// The trial being run (its (task, trial) seed the optimisations; p_t of its steps).
    pub const TASK: &str = "task";
    /// g: a `PointChoice` or `Points` (`wiring.point_input`).
    pub const AFFORDANCE_POINT: &str = "affordance_point";
    pub const X_FREE: &str = "x_free";
    /// The map sent with each observation (the executor's `occupancy`): the freshness
    /// reference of X_free. An X_free published before the latest map was made from an earlier
    /// observation, and no optimisation starts on it. Optional: unwired, the latest X_free is
    /// taken as it comes.
    pub const MAP: &str = "map";
    /// The round's picks: a `CandidateRanking` or the `vlm-ranker`'s `Ranking` (`wiring.ranking_input`).
    pub const RANKING: &str = "ranking";
    /// `images: rgb` only (PIVOT(I)): which candidates the RGB image shows.
    pub const CAMERA: &str = "camera";
    /// The reachability term's only (issue 13): the perceived obstacle map with heights.
    pub const OBSTACLES: &str = "obstacles";
    /// The reachability term's only: G_t of the step.
    pub const GROUND_TRUTH: &str = "ground_truth";

    /// Each round's candidate set.
    pub const CANDIDATES: Output<CandidateSet> = Output::new("candidates");
    /// The same round in the `vlm-ranker`'s `ranking_request` form.
    pub const RANKING_REQUEST: Output<RankingRequest> = Output::new("ranking_request");
    /// The final pose facing g, or a typed failure.
    pub const PLACEMENT: Output<BasePlacement> = Output::new("placement");
    /// Each answered round's record.
    pub const ROUNDS: Output<RoundRecord> = Output::new("rounds");
}

/// The ports of `coarse-navigation`.
pub mod navigation_port {
    use dataflow_api::Output;
    use dataflow_api::messages::planning::NavigationPlan;
    use dataflow_api::messages::sensor::Pose2;

    /// The global map: 0 free, 100 occupied, 255 unknown.
    pub const MAP: &str = "map";
    pub const BASE_POSE: &str = "base_pose";
    /// `target_input: task` only: p_t is `steps[step].position`.
    pub const TASK: &str = "task";
    /// `target_input: points` only: the first world point is p_t.
    pub const TARGET: &str = "target";

    /// The path, its length, or a typed failure.
    pub const PLAN: Output<NavigationPlan> = Output::new("plan");
    /// The plan's goal pose, on success only.
    pub const GOAL: Output<Pose2> = Output::new("goal");
}

/// The ports of `fixed-distance-placement`.
pub mod fixed_distance_port {
    use dataflow_api::Output;
    use dataflow_api::messages::planning::BasePlacement;

    /// The plan and the goal as `coarse-navigation` publishes them (both go through `send_plan`).
    pub use super::navigation_port::{GOAL, PLAN};

    /// The global map: 0 free, 100 occupied, 255 unknown.
    pub const MAP: &str = "map";
    pub const BASE_POSE: &str = "base_pose";
    /// c_t or g: `Points` or a `PointChoice` (`target_input`).
    pub const TARGET: &str = "target";
    /// `use_x_free` only.
    pub const X_FREE: &str = "x_free";

    /// The pose reached at r* from the target, or a typed failure.
    pub const PLACEMENT: Output<BasePlacement> = Output::new("placement");
}

// ---------------------------------------------------------------- shared input handling

/// The message kind carrying a target point (g, c_t or p_t).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PointInput {
    /// The VLM ranker's `PointChoice` (its `point_in_world`; a failed choice fails the problem).
    PointChoice,
    /// `Points` in the world frame; the first point is used.
    Points,
}

/// Which message kind the sampler reads its rankings from (its `ranking` input). Not the VLM
/// ranker's `RankingRequestKind`, which says what asks for a ranking: the ranker sends `Ranking`
/// with either, so the two are chosen independently.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RankingKind {
    /// The VLM ranker's `Ranking` (matched by step and round).
    VlmRanking,
    /// This crate's `CandidateRanking` (matched by optimisation and round).
    CandidateRanking,
}

impl PointInput {
    /// Declares the input `name` with the kind this option reads.
    fn declare(self, ports: Ports, name: &str) -> Ports {
        match self {
            PointInput::PointChoice => ports.input::<PointChoice>(name),
            PointInput::Points => ports.input::<Points>(name),
        }
    }
}

/// A target read from a message: `(step, xy, z)`, or the upstream failure it carries.
type PointRead = Result<(u32, [f64; 2], f64), PlanningFailure>;

/// A target point from a message: `Ok(Ok((step, xy, z)))`, `Ok(Err(failure))` for a failed
/// choice upstream (a trial-level failure, published), `Err` for malformed input (an operator
/// error).
fn read_point(msg: &Received<'_>, input: PointInput) -> Result<PointRead, OperatorError> {
    match input {
        PointInput::PointChoice => {
            let choice: PointChoice = msg.decode()?;
            Ok(match (choice.point_in_world, choice.failure) {
                (Some(p), None) => Ok((choice.step, [p[0], p[1]], p[2])),
                (_, failure) => Err(PlanningFailure {
                    kind: PlanningFailureKind::MissingInput,
                    detail: format!(
                        "step {}: no affordance point: {}",
                        choice.step,
                        failure.unwrap_or_else(|| "point_in_world absent".into())
                    ),
                }),
            })
        }
        PointInput::Points => {
            let points: Points = msg.decode()?;
            if points.frame != PointFrame::World {
                return Err(OperatorError::failed(format!(
                    "input `{}`: points in the {:?} frame, expected world",
                    msg.input, points.frame
                )));
            }
            Ok(match points.points.first() {
                Some(p) => Ok((0, [p[0] as f64, p[1] as f64], p[2] as f64)),
                None => Err(PlanningFailure {
                    kind: PlanningFailureKind::MissingInput,
                    detail: format!("input `{}`: empty point set", msg.input),
                }),
            })
        }
    }
}

fn missing(detail: impl Into<String>) -> PlanningFailure {
    PlanningFailure { kind: PlanningFailureKind::MissingInput, detail: detail.into() }
}

// ---------------------------------------------------------------- the ranked loop (sampler, PIVOT)

/// The seed of one optimisation's random stream: the node's base seed (`wiring.seed` or the
/// node seed) mixed with the identity of the placement problem, (task, trial, step), and with
/// nothing else, so a trial's candidates do not depend on the episodes run before it in the
/// same operator instance. `trial` is `None` when no `Task` has arrived on the `task` input:
/// the stream then depends on the step only. The one place the planner's loop seeds are mixed.
pub fn optimisation_seed(base: u64, trial: Option<(&str, u32)>, step: u32) -> u64 {
    let key = match trial {
        Some((task, trial)) => format!("optimisation/task={task}/trial={trial}/step={step}"),
        None => format!("optimisation/step={step}"),
    };
    mix_seed(base, &key)
}

/// What the loop operator needs from a core (the sampler or PIVOT).
pub trait LoopCore: Send {
    fn start(&mut self, g: [f64; 2], x_free: &OccupancyGrid, seed: u64) -> Result<CandidateSet, PlannerError>;
    fn on_ranking(&mut self, ranking: &CandidateRanking) -> Result<Step, PlannerError>;
    fn abort(&mut self) -> Option<u64>;
    fn current(&self) -> Option<u64>;
    fn last_optimisation(&self) -> u64;
    fn method(&self) -> PlacementMethod;
    fn label(&self) -> String;
    /// Whether w_geo needs the step's reachability inputs (issue 13): the operator then waits
    /// for the obstacle map and the ground truth's G_t and calls [`LoopCore::begin_reach`]
    /// before every start.
    fn uses_reachability(&self) -> bool {
        false
    }
    fn begin_reach(&mut self, _inputs: &ReachInputs<'_>) -> Result<(), PlannerError> {
        Ok(())
    }
}

/// The sampler and PIVOT have the same inherent API: the trait forwards to it.
macro_rules! loop_core {
    ($core:ident, $method:expr, reach) => {
        loop_core!($core, $method, {
            fn uses_reachability(&self) -> bool {
                self.config().uses_reachability()
            }
            fn begin_reach(&mut self, inputs: &ReachInputs<'_>) -> Result<(), PlannerError> {
                $core::begin_reach(self, inputs)
            }
        });
    };
    ($core:ident, $method:expr) => {
        loop_core!($core, $method, {});
    };
    ($core:ident, $method:expr, { $($extra:tt)* }) => {
        impl LoopCore for $core {
            $($extra)*
            fn start(&mut self, g: [f64; 2], x_free: &OccupancyGrid, seed: u64) -> Result<CandidateSet, PlannerError> {
                $core::start(self, g, x_free, seed)
            }
            fn on_ranking(&mut self, ranking: &CandidateRanking) -> Result<Step, PlannerError> {
                $core::on_ranking(self, ranking)
            }
            fn abort(&mut self) -> Option<u64> {
                $core::abort(self)
            }
            fn current(&self) -> Option<u64> {
                self.current_optimisation()
            }
            fn last_optimisation(&self) -> u64 {
                $core::last_optimisation(self)
            }
            fn method(&self) -> PlacementMethod {
                $method
            }
            fn label(&self) -> String {
                self.config().label()
            }
        }
    };
}

loop_core!(Sampler, PlacementMethod::CoarseToFine, reach);
loop_core!(Pivot, PlacementMethod::Pivot);

/// Wiring options shared by the two loop operators.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LoopWiring {
    /// Kind of the `affordance_point` input. Default `point_choice`.
    pub point_input: PointInput,
    /// Kind of the `ranking` input. Default `candidate_ranking` (the `vlm-ranker`'s
    /// `candidate_ranking` output, matched by optimisation id).
    pub ranking_input: RankingKind,
    /// Seed of the node's draws; default: the run's seed mixed with the node id.
    pub seed: Option<u64>,
}

impl Default for LoopWiring {
    fn default() -> Self {
        LoopWiring { point_input: PointInput::PointChoice, ranking_input: RankingKind::CandidateRanking, seed: None }
    }
}

impl LoopWiring {
    fn ports(&self, images: PromptImages, reach: bool) -> Ports {
        use loop_port as port;
        // The task first (declaration order breaks ties between frames published at the same
        // nanosecond; otherwise inputs reach the operator in publish order).
        let ports = self.point_input.declare(Ports::new().input::<Task>(port::TASK), port::AFFORDANCE_POINT);
        let ports = ports.input::<OccupancyGrid>(port::X_FREE).optional_input::<OccupancyGrid>(port::MAP);
        let mut ports = match self.ranking_input {
            RankingKind::VlmRanking => ports.input::<Ranking>(port::RANKING),
            RankingKind::CandidateRanking => ports.input::<CandidateRanking>(port::RANKING),
        };
        if images == PromptImages::Rgb {
            ports = ports.input::<CameraInfo>(port::CAMERA);
        }
        if reach {
            ports = ports.input::<OccupancyGrid>(port::OBSTACLES).input::<GroundTruth>(port::GROUND_TRUTH);
        }
        ports.output(&port::CANDIDATES).output(&port::RANKING_REQUEST).output(&port::PLACEMENT).output(&port::ROUNDS)
    }
}

/// Config of `coarse-to-fine-sampler`: `sampler` = Algorithm 1's parameters (paper defaults);
/// `reach` = the reachability term's settings, used only when `sampler.geometric` is not
/// `distance`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SamplerNodeConfig {
    pub sampler: SamplerConfig,
    pub wiring: LoopWiring,
    pub reach: ReachTermConfig,
}

/// `reach` is validated only when the sampler uses the term: otherwise it is not read (and a
/// graph that leaves it with values the term refuses has always run).
impl Validate for SamplerNodeConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        self.sampler.validate().map_err(|e| e.within("sampler"))?;
        if self.sampler.uses_reachability() {
            self.reach.validate().map_err(|e| e.within("reach"))?;
        }
        Ok(())
    }
}

/// The kinematics crate's term behind the planner's seam (see [`crate::reach`]).
impl ReachScorer for ReachTerm {
    fn begin_step(&mut self, step: &ReachInputs<'_>) -> Result<(), String> {
        ReachTerm::begin_step(self, step).map_err(|e| e.to_string())
    }
    fn scores(&mut self, bases: &[Pose2]) -> Result<Vec<f64>, String> {
        ReachTerm::scores(self, bases).map_err(|e| e.to_string())
    }
}

/// Config of `pivot-sampler`.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PivotNodeConfig {
    pub pivot: PivotConfig,
    pub wiring: LoopWiring,
}

impl Validate for PivotNodeConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        self.pivot.validate().map_err(|e| e.within("pivot"))
    }
}

/// `coarse-to-fine-sampler`: the loop around the [`Sampler`] (Algorithm 1).
pub type CoarseToFineSampler = LoopOperator<Sampler>;

/// `pivot-sampler`: the loop around [`Pivot`].
pub type PivotSampler = LoopOperator<Pivot>;

impl BuiltinOperator for CoarseToFineSampler {
    const NAME: &'static str = "coarse-to-fine-sampler";
    const SUMMARY: &'static str =
        "The paper's coarse-to-fine base placement optimisation (Algorithm 1) in a loop with the VLM ranker";
    type Config = SamplerNodeConfig;

    fn ports(c: &SamplerNodeConfig) -> Ports {
        c.wiring.ports(c.sampler.images, c.sampler.uses_reachability())
    }

    fn new(c: SamplerNodeConfig) -> Result<Self, ConfigError> {
        let images = c.sampler.images;
        let core = if c.sampler.uses_reachability() {
            // Only construction knows whether the URDF is there and builds a robot model.
            let urdf_configured = c.reach.urdf_path.is_some();
            let term = ReachTerm::new(c.reach).map_err(|e| e.into_config_error(urdf_configured).within("reach"))?;
            Sampler::with_reach(c.sampler, Box::new(term))
        } else {
            Sampler::new(c.sampler)
        }
        // Cannot fail: the core checks its config with the `validate` the runtime already ran.
        .map_err(|e| ConfigError::at("sampler", e.to_string()))?;
        Ok(LoopOperator::with_core(core, images, c.wiring))
    }
}

impl BuiltinOperator for PivotSampler {
    const NAME: &'static str = "pivot-sampler";
    const SUMMARY: &'static str =
        "PIVOT baselines: iterative visual prompting with Gaussian refits, candidates restricted to X_free";
    type Config = PivotNodeConfig;

    fn ports(c: &PivotNodeConfig) -> Ports {
        c.wiring.ports(c.pivot.images, false)
    }

    fn new(c: PivotNodeConfig) -> Result<Self, ConfigError> {
        let images = c.pivot.images;
        let core = Pivot::new(c.pivot).map_err(|e| ConfigError::at("pivot", e.to_string()))?;
        Ok(LoopOperator::with_core(core, images, c.wiring))
    }
}

/// The operator around a [`LoopCore`]: starts an optimisation when g and X_free are known,
/// forwards each round to the ranker, and publishes the records and the placement.
pub struct LoopOperator<C: LoopCore> {
    core: C,
    images: PromptImages,
    wiring: LoopWiring,
    x_free: Option<OccupancyGrid>,
    camera: Option<CameraInfo>,
    /// (task, trial) of the latest `Task`: with the step, the identity the seed is mixed with.
    trial: Option<(String, u32)>,
    /// A target (step, g, g's height) waiting for X_free (or, for PIVOT(I), the camera; with
    /// the reachability term, its inputs).
    pending: Option<(u32, [f64; 2], f64)>,
    /// `publish_time_ns` of the latest X_free (the obstacle map must be as new).
    x_free_published_ns: u64,
    /// `publish_time_ns` of the latest observation's map (input `map`; 0 until one arrives):
    /// the X_free must be as new.
    map_published_ns: u64,
    /// The reachability term's inputs (only when the core uses it): the latest obstacle map
    /// with its `publish_time_ns`, the latest ground truth, p_t of the latest task's steps.
    obstacles: Option<(OccupancyGrid, u64)>,
    ground_truth: Option<GroundTruth>,
    step_positions: Vec<[f64; 2]>,
    /// (step, g) of the optimisation in flight.
    current: Option<(u32, [f64; 2])>,
    upstream_closed: bool,
}

impl<C: LoopCore> LoopOperator<C> {
    /// The operator around a core built from its config; `images` and `wiring` as configured.
    pub fn with_core(core: C, images: PromptImages, wiring: LoopWiring) -> Self {
        LoopOperator {
            core,
            images,
            wiring,
            x_free: None,
            camera: None,
            trial: None,
            pending: None,
            x_free_published_ns: 0,
            map_published_ns: 0,
            obstacles: None,
            ground_truth: None,
            step_positions: Vec::new(),
            current: None,
            upstream_closed: false,
        }
    }

    fn placement_failure(&self, optimisation: u64, g: Option<[f64; 2]>, failure: PlanningFailure) -> BasePlacement {
        BasePlacement {
            optimisation,
            method: self.core.method(),
            label: self.core.label(),
            affordance_point: g,
            rounds_done: 0,
            outcome: PlacementOutcome::Failed(failure),
        }
    }

    fn fail_current(&mut self, failure: PlanningFailure, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        if let (Some(id), Some((_, g))) = (self.core.abort(), self.current.take()) {
            ctx.send(&loop_port::PLACEMENT, &self.placement_failure(id, Some(g), failure))?;
        }
        Ok(())
    }

    fn ready(&self) -> bool {
        self.current_x_free().is_some()
            && (self.images != PromptImages::Rgb || self.camera.is_some())
            && self.missing_reach_input().is_none()
    }

    /// The X_free to plan in: the latest, if it was published no earlier than the latest
    /// observation's map (the same rule as `fixed-distance-placement`'s).
    fn current_x_free(&self) -> Option<&OccupancyGrid> {
        self.x_free.as_ref().filter(|_| self.x_free_published_ns >= self.map_published_ns)
    }

    /// What the reachability term still waits for (`None`: nothing, or the term is off). The
    /// obstacle map comes from the node that sends X_free, just after it: one published before
    /// the latest X_free belongs to an earlier observation.
    fn missing_reach_input(&self) -> Option<&'static str> {
        if !self.core.uses_reachability() {
            return None;
        }
        match &self.obstacles {
            None => return Some("the obstacle map (input `obstacles`)"),
            Some((_, ns)) if *ns < self.x_free_published_ns => {
                return Some("the obstacle map of the latest X_free (input `obstacles`)");
            }
            _ => {}
        }
        match (&self.ground_truth, &self.trial) {
            (None, _) => Some("the ground truth's G_t (input `ground_truth`)"),
            (Some(gt), Some((task, trial))) if gt.task != *task || gt.trial != *trial => {
                Some("the ground truth of the current trial (input `ground_truth`)")
            }
            _ => None,
        }
    }

    /// Gives the core the step's reachability inputs; a failure that names what is wrong.
    fn begin_reach(&mut self, step: u32, g: [f64; 2], z: f64, seed: u64) -> Result<(), PlanningFailure> {
        if !self.core.uses_reachability() {
            return Ok(());
        }
        let (Some((obstacles, _)), Some(gt)) = (&self.obstacles, &self.ground_truth) else {
            return Err(missing("the reachability term's inputs never arrived"));
        };
        let Some(truth) = gt.steps.get(step as usize) else {
            return Err(missing(format!(
                "step {step}: the ground truth of `{}` trial {} has {} steps",
                gt.task,
                gt.trial,
                gt.steps.len()
            )));
        };
        let Some(&object_position) = self.step_positions.get(step as usize) else {
            return Err(missing(format!(
                "step {step}: the task has {} steps (input `task`)",
                self.step_positions.len()
            )));
        };
        let inputs = ReachInputs {
            obstacles,
            grasps: &truth.grasps,
            free_axis_rotation: truth.free_axis_rotation,
            free_yaw: truth.free_yaw,
            yaw_axis: object_position,
            target_point: [g[0], g[1], z],
            seed: mix_seed(seed, "reachability"),
        };
        self.core.begin_reach(&inputs).map_err(|e| e.to_failure())
    }

    fn try_start(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        if !self.ready() {
            return Ok(());
        }
        let Some((step, g, z)) = self.pending.take() else { return Ok(()) };
        if self.core.current().is_some() {
            let detail = format!("a new affordance point (step {step}) arrived before the placement was done");
            self.fail_current(PlanningFailure { kind: PlanningFailureKind::Superseded, detail }, ctx)?;
        }
        let base = self.wiring.seed.unwrap_or_else(|| ctx.node_seed());
        let seed = optimisation_seed(base, self.trial.as_ref().map(|(task, trial)| (task.as_str(), *trial)), step);
        if let Err(failure) = self.begin_reach(step, g, z, seed) {
            let id = self.core.last_optimisation() + 1;
            ctx.send(&loop_port::PLACEMENT, &self.placement_failure(id, Some(g), failure))?;
            return Ok(());
        }
        // ready() checked that this X_free is the latest observation's.
        let x_free = self.x_free.as_ref().expect("ready() checked X_free");
        match self.core.start(g, x_free, seed) {
            Ok(set) => {
                self.current = Some((step, g));
                self.send_round(&set, step, ctx)?;
            }
            Err(e) => {
                let id = self.core.last_optimisation();
                ctx.send(&loop_port::PLACEMENT, &self.placement_failure(id, Some(g), e.to_failure()))?;
            }
        }
        Ok(())
    }

    fn send_round(&self, set: &CandidateSet, step: u32, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        ctx.send(&loop_port::CANDIDATES, set)?;
        let request = RankingRequest {
            step,
            round: set.round,
            final_round: set.final_round,
            k: set.ranking_size,
            candidates: set
                .candidates
                .iter()
                .map(|c| CandidatePoint {
                    index: c.index,
                    x: c.x,
                    y: c.y,
                    z: None,
                    visible_in: self.visible_in(c.x, c.y),
                })
                .collect(),
        };
        ctx.send(&loop_port::RANKING_REQUEST, &request)?;
        Ok(())
    }

    /// The images a candidate is visible in. On the Obstacle Map+ every candidate is drawn (the
    /// map covers X_free); in the RGB image only those whose floor point projects inside it.
    fn visible_in(&self, x: f64, y: f64) -> Vec<ImageRole> {
        match self.images {
            PromptImages::MapAndAffordanceRgb => vec![ImageRole::ObstacleMapPlus],
            PromptImages::Rgb => {
                let Some(camera) = &self.camera else { return vec![] };
                let point_in_camera = camera.world_from_camera().inverse().transform_point([x, y, 0.0]);
                match camera.project(point_in_camera) {
                    Some(uv) if camera.in_image(uv) => vec![ImageRole::PlainRgb],
                    _ => vec![],
                }
            }
        }
    }

    fn on_ranking_msg(&mut self, ranking: CandidateRanking, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match self.core.on_ranking(&ranking) {
            Ok(Step { record, next }) => {
                ctx.send(&loop_port::ROUNDS, &record)?;
                match next {
                    Next::Round(set) => {
                        let step = self.current.map_or(0, |(s, _)| s);
                        self.send_round(&set, step, ctx)?;
                    }
                    Next::Done(placement) => {
                        self.current = None;
                        ctx.send(&loop_port::PLACEMENT, &placement)?;
                        // A target that arrived meanwhile has superseded nothing: start it now.
                        self.try_start(ctx)?;
                    }
                }
            }
            Err(e) => self.fail_current(e.to_failure(), ctx)?,
        }
        Ok(self.flow())
    }

    fn flow(&self) -> Flow {
        if self.upstream_closed && self.core.current().is_none() && self.pending.is_none() {
            Flow::Finish
        } else {
            Flow::Continue
        }
    }
}

impl<C: LoopCore> Operator for LoopOperator<C> {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        use loop_port as port;
        match msg.input {
            port::X_FREE => {
                self.x_free = Some(msg.decode()?);
                self.x_free_published_ns = msg.header.publish_time_ns;
                self.try_start(ctx)?;
            }
            port::MAP => {
                // Only its time matters; decoding checks that it is a map.
                let _: OccupancyGrid = msg.decode()?;
                self.map_published_ns = msg.header.publish_time_ns;
            }
            port::OBSTACLES => {
                self.obstacles = Some((msg.decode()?, msg.header.publish_time_ns));
                self.try_start(ctx)?;
            }
            port::GROUND_TRUTH => {
                self.ground_truth = Some(msg.decode()?);
                self.try_start(ctx)?;
            }
            port::CAMERA => {
                self.camera = Some(msg.decode()?);
                self.try_start(ctx)?;
            }
            port::TASK => {
                let task: Task = msg.decode()?;
                self.step_positions = task.steps.iter().map(|s| s.position).collect();
                self.trial = Some((task.task, task.trial));
            }
            port::AFFORDANCE_POINT => match read_point(&msg, self.wiring.point_input)? {
                Ok(target) => {
                    self.pending = Some(target);
                    self.try_start(ctx)?;
                }
                Err(failure) => {
                    // Report under a fresh id so the trial's outcome is recorded.
                    let failed = self.placement_failure(self.core.last_optimisation() + 1, None, failure);
                    ctx.send(&port::PLACEMENT, &failed)?;
                }
            },
            port::RANKING => {
                let ranking = match self.wiring.ranking_input {
                    RankingKind::CandidateRanking => {
                        let r: CandidateRanking = msg.decode()?;
                        if Some(r.optimisation) != self.core.current() {
                            // An answer to a superseded or failed optimisation: nothing waits for it.
                            return Ok(self.flow());
                        }
                        if r.ranked.is_empty() {
                            // The vlm-ranker's signal for a failed query (details on its `ranking`).
                            let detail =
                                format!("round {}: the ranker returned no indices (a failed VLM query)", r.round);
                            self.fail_current(PlanningFailure { kind: PlanningFailureKind::VlmFailure, detail }, ctx)?;
                            return Ok(self.flow());
                        }
                        r
                    }
                    RankingKind::VlmRanking => {
                        let r: Ranking = msg.decode()?;
                        let (Some(id), Some((step, _))) = (self.core.current(), self.current) else {
                            return Ok(self.flow());
                        };
                        if r.step != step {
                            return Ok(self.flow());
                        }
                        if let Some(failure) = r.failure {
                            let detail = format!("step {} round {}: {failure}", r.step, r.round);
                            self.fail_current(PlanningFailure { kind: PlanningFailureKind::VlmFailure, detail }, ctx)?;
                            return Ok(self.flow());
                        }
                        let backend = Some(if r.simulated { "simulated".to_string() } else { "vlm".to_string() });
                        CandidateRanking { optimisation: id, round: r.round, ranked: r.indices, backend }
                    }
                };
                return self.on_ranking_msg(ranking, ctx);
            }
            other => return Err(OperatorError::failed(format!("unexpected input `{other}`"))),
        }
        Ok(self.flow())
    }

    fn on_upstream_closed(&mut self, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        self.upstream_closed = true;
        if let Some((_, g, _)) = self.pending.take() {
            let what = if self.x_free.is_none() {
                "X_free"
            } else if self.current_x_free().is_none() {
                "the X_free of the latest observation (input `map`)"
            } else {
                self.missing_reach_input().unwrap_or("the camera info")
            };
            let failed = self.placement_failure(
                self.core.last_optimisation() + 1,
                Some(g),
                missing(format!("{what} never arrived")),
            );
            ctx.send(&loop_port::PLACEMENT, &failed)?;
        }
        Ok(self.flow())
    }

    fn on_input_closed(&mut self, input: &str, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if input == loop_port::RANKING && self.core.current().is_some() {
            self.fail_current(missing("the ranking input ended while a round was waiting for its answer"), ctx)?;
        }
        Ok(self.flow())
    }
}

// ---------------------------------------------------------------- navigation and fixed distance

/// Where the navigation target comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetInput {
    /// The `Task` message: `steps[step].position` (p_t).
    Task,
    /// `Points` in the world frame (first point).
    Points,
}

/// Config of `coarse-navigation`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CoarseNavigationConfig {
    /// Goal: a waypoint within this distance of p_t, metres. Default 1.5 (the paper).
    pub reach_m: f64,
    /// ... and at least this far from p_t, metres: the viewpoint from which the arrows around
    /// the object are seen (the paper's renderer "ensures that all 12 directions are
    /// visible"). Nearer, the floor between the robot and the object is below the image and
    /// the arrows that point at the robot are not drawn: a robot that ended the previous step
    /// beside the next object (the place steps) only turned to it and then often had no arrow
    /// for the right direction. Default 0 (none).
    pub min_distance_m: f64,
    /// Default `task`.
    pub target_input: TargetInput,
    /// Task step whose object is approached. Default 0.
    pub step: usize,
    pub planning: PlannerSettings,
    pub seed: Option<u64>,
    pub label: Option<String>,
}

/// The goal ring's radii and the planner's settings (`planning.*`).
impl Validate for CoarseNavigationConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        if !(self.reach_m.is_finite() && self.reach_m > 0.0) {
            return Err(ConfigError::at("reach_m", format!("must be finite and > 0, got {}", self.reach_m)));
        }
        if !(self.min_distance_m.is_finite() && (0.0..self.reach_m).contains(&self.min_distance_m)) {
            return Err(ConfigError::at(
                "min_distance_m",
                format!("must be finite, >= 0 and < reach_m ({}), got {}", self.reach_m, self.min_distance_m),
            ));
        }
        self.planning.validate().map_err(|e| e.within("planning"))
    }
}

impl Default for CoarseNavigationConfig {
    fn default() -> Self {
        CoarseNavigationConfig {
            reach_m: 1.5,
            min_distance_m: 0.0,
            target_input: TargetInput::Task,
            step: 0,
            planning: PlannerSettings::default(),
            seed: None,
            label: None,
        }
    }
}

/// Config of `fixed-distance-placement` (Object Center / Affordance Point + A* / RRT*).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FixedDistanceConfig {
    /// Preferred distance from the target, metres. Default 0.7 (the paper's r*).
    pub r_star: f64,
    /// Accepted deviation from r*, metres. Default 0.05 (one X_free cell).
    pub tolerance: f64,
    /// Restrict the placement to X_free (input `x_free`). Default true (the paper).
    pub use_x_free: bool,
    /// Kind of the `target` input (c_t or g). Default `points`.
    pub target_input: PointInput,
    /// The placement faces the target with the arm mounted this far left of the base axis
    /// (as the sampler's). Default `TIAGO_LEFT_ARM_OFFSET_M`.
    pub arm_lateral_offset_m: f64,
    pub planning: PlannerSettings,
    pub seed: Option<u64>,
    /// Default "object_center+astar" style labels are the graph's business: e.g.
    /// "affordance_point+rrt_star".
    pub label: Option<String>,
}

/// The ring's radius and width, and the planner's settings (`planning.*`).
impl Validate for FixedDistanceConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        for (name, v) in [("r_star", self.r_star), ("tolerance", self.tolerance)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ConfigError::at(name, format!("must be finite and > 0, got {v}")));
            }
        }
        self.planning.validate().map_err(|e| e.within("planning"))
    }
}

impl Default for FixedDistanceConfig {
    fn default() -> Self {
        FixedDistanceConfig {
            r_star: 0.7,
            tolerance: 0.05,
            use_x_free: true,
            target_input: PointInput::Points,
            arm_lateral_offset_m: crate::sampler::TIAGO_LEFT_ARM_OFFSET_M,
            planning: PlannerSettings::default(),
            seed: None,
            label: None,
        }
    }
}

fn planner_name(p: PathPlanner) -> &'static str {
    match p {
        PathPlanner::Astar => "astar",
        PathPlanner::RrtStar => "rrt_star",
    }
}

/// `coarse-navigation`: A* (or RRT*) on the inflated global map to within reach of p_t.
pub struct CoarseNavigation {
    config: CoarseNavigationConfig,
    map: Option<OccupancyGrid>,
    pose: Option<Pose2>,
    pending: Option<[f64; 2]>,
    requests: u64,
}

impl BuiltinOperator for CoarseNavigation {
    const NAME: &'static str = "coarse-navigation";
    const SUMMARY: &'static str =
        "A* (or RRT*) on the inflated global map to a waypoint within 1.5 m of the object, facing it";
    type Config = CoarseNavigationConfig;

    fn ports(config: &CoarseNavigationConfig) -> Ports {
        use navigation_port as port;
        let ports = Ports::new().input::<OccupancyGrid>(port::MAP).input::<Pose2>(port::BASE_POSE);
        let ports = match config.target_input {
            TargetInput::Task => ports.input::<Task>(port::TASK),
            TargetInput::Points => ports.input::<Points>(port::TARGET),
        };
        ports.output(&port::PLAN).output(&port::GOAL)
    }

    fn new(config: CoarseNavigationConfig) -> Result<Self, ConfigError> {
        Ok(CoarseNavigation { config, map: None, pose: None, pending: None, requests: 0 })
    }
}

impl CoarseNavigation {
    fn try_plan(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let (Some(map), Some(pose)) = (&self.map, self.pose) else { return Ok(()) };
        let Some(target) = self.pending.take() else { return Ok(()) };
        self.requests += 1;
        let seed = mix_seed(self.config.seed.unwrap_or_else(|| ctx.node_seed()), &format!("request-{}", self.requests));
        let result = coarse_navigation(
            map,
            &pose,
            target,
            [self.config.min_distance_m, self.config.reach_m],
            &self.config.planning,
            seed,
        );
        send_plan(
            ctx,
            self.requests,
            &self.config.planning,
            self.config.label.clone().unwrap_or_else(|| "coarse_navigation".into()),
            Some(pose),
            target,
            result.as_ref().map_err(|e| e.to_failure()),
        )
    }
}

fn send_plan(
    ctx: &mut Context<'_>,
    request: u64,
    planning: &PlannerSettings,
    label: String,
    start: Option<Pose2>,
    target: [f64; 2],
    result: Result<&PlannedPath, PlanningFailure>,
) -> Result<(), OperatorError> {
    let outcome = match result {
        Ok(path) => NavigationOutcome::Reached(path.clone()),
        Err(f) => NavigationOutcome::Failed(f),
    };
    let plan = NavigationPlan { request, planner: planning.planner, label, start, target, outcome };
    ctx.send(&navigation_port::PLAN, &plan)?;
    if let NavigationOutcome::Reached(path) = &plan.outcome {
        ctx.send(&navigation_port::GOAL, &path.goal)?;
    }
    Ok(())
}

impl Operator for CoarseNavigation {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        use navigation_port as port;
        match msg.input {
            port::MAP => self.map = Some(msg.decode()?),
            port::BASE_POSE => self.pose = Some(msg.decode()?),
            port::TASK => {
                let task: Task = msg.decode()?;
                let Some(step) = task.steps.get(self.config.step) else {
                    return Err(OperatorError::failed(format!(
                        "task `{}` has {} steps, config asks for step {}",
                        task.task,
                        task.steps.len(),
                        self.config.step
                    )));
                };
                self.pending = Some(step.position);
            }
            port::TARGET => {
                let points: Points = msg.decode()?;
                let Some(p) = points.points.first().filter(|_| points.frame == PointFrame::World) else {
                    return Err(OperatorError::failed(
                        "input `target`: expected at least one point in the world frame",
                    ));
                };
                self.pending = Some([p[0] as f64, p[1] as f64]);
            }
            other => return Err(OperatorError::failed(format!("unexpected input `{other}`"))),
        }
        self.try_plan(ctx)?;
        Ok(Flow::Continue)
    }

    fn on_upstream_closed(&mut self, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if let Some(target) = self.pending.take() {
            self.requests += 1;
            let what = if self.map.is_none() { "the global map" } else { "the base pose" };
            let failure = missing(format!("{what} never arrived"));
            send_plan(
                ctx,
                self.requests,
                &self.config.planning,
                "coarse_navigation".into(),
                self.pose,
                target,
                Err(failure),
            )?;
        }
        Ok(Flow::Finish)
    }
}

/// `fixed-distance-placement`: the Object Center / Affordance Point + A* / RRT* baselines.
///
/// X_free is derived from the map (by the `local-map` node, from the same observation), so an
/// X_free published before the latest map belongs to an earlier map (another scene, or the
/// previous step's object footprint) and is not used: the operator waits for the X_free that
/// follows the map. The pairing is by the frames' publish stamps, not by arrival order: the
/// map comes straight from the executor and X_free one node later, and a node polls its
/// inputs one after another, so arrival order could pair a fresh map with the X_free of the
/// old one (more easily on a loaded machine), while X_free's stamp is later than its map's
/// whatever the load.
pub struct FixedDistancePlacement {
    config: FixedDistanceConfig,
    map: Option<OccupancyGrid>,
    /// `publish_time_ns` of the latest map's frame.
    map_published_ns: u64,
    x_free: Option<OccupancyGrid>,
    /// `publish_time_ns` of the latest X_free's frame.
    x_free_published_ns: u64,
    pose: Option<Pose2>,
    pending: Option<[f64; 2]>,
    requests: u64,
}

impl BuiltinOperator for FixedDistancePlacement {
    const NAME: &'static str = "fixed-distance-placement";
    const SUMMARY: &'static str = "Object Center / Affordance Point + A* / RRT* baselines: a free pose at r* from the target, reached by the planner";
    type Config = FixedDistanceConfig;

    fn ports(config: &FixedDistanceConfig) -> Ports {
        use fixed_distance_port as port;
        let ports = Ports::new().input::<OccupancyGrid>(port::MAP).input::<Pose2>(port::BASE_POSE);
        let mut ports = config.target_input.declare(ports, port::TARGET);
        if config.use_x_free {
            ports = ports.input::<OccupancyGrid>(port::X_FREE);
        }
        ports.output(&port::PLACEMENT).output(&port::PLAN).output(&port::GOAL)
    }

    fn new(config: FixedDistanceConfig) -> Result<Self, ConfigError> {
        Ok(FixedDistancePlacement {
            config,
            map: None,
            map_published_ns: 0,
            x_free: None,
            x_free_published_ns: 0,
            pose: None,
            pending: None,
            requests: 0,
        })
    }
}

impl FixedDistancePlacement {
    fn label(&self) -> String {
        self.config
            .label
            .clone()
            .unwrap_or_else(|| format!("fixed_distance+{}", planner_name(self.config.planning.planner)))
    }

    fn send_failure(
        &mut self,
        target: Option<[f64; 2]>,
        failure: PlanningFailure,
        ctx: &mut Context<'_>,
    ) -> Result<(), OperatorError> {
        let placement = BasePlacement {
            optimisation: self.requests,
            method: PlacementMethod::FixedDistance,
            label: self.label(),
            affordance_point: target,
            rounds_done: 0,
            outcome: PlacementOutcome::Failed(failure),
        };
        ctx.send(&fixed_distance_port::PLACEMENT, &placement)?;
        Ok(())
    }

    /// The X_free to plan in: the latest, if it was published no earlier than the latest map.
    fn current_x_free(&self) -> Option<&OccupancyGrid> {
        self.x_free.as_ref().filter(|_| self.x_free_published_ns >= self.map_published_ns)
    }

    /// What the planner still waits for, named for the failure at the end of the stream.
    fn missing_inputs(&self) -> String {
        let mut missing = Vec::new();
        if self.map.is_none() {
            missing.push("the map");
        }
        if self.pose.is_none() {
            missing.push("the base pose");
        }
        if self.config.use_x_free {
            match (&self.x_free, self.current_x_free()) {
                (None, _) => missing.push("X_free"),
                (Some(_), None) => {
                    missing.push("the X_free of the latest map (the last X_free was published before that map)")
                }
                _ => {}
            }
        }
        format!("{} never arrived", missing.join(", "))
    }

    fn try_plan(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let ready =
            self.map.is_some() && self.pose.is_some() && (!self.config.use_x_free || self.current_x_free().is_some());
        if !ready {
            return Ok(());
        }
        let Some(target) = self.pending.take() else { return Ok(()) };
        let (map, pose) = (self.map.as_ref().expect("ready"), self.pose.expect("ready"));
        self.requests += 1;
        let seed = mix_seed(self.config.seed.unwrap_or_else(|| ctx.node_seed()), &format!("request-{}", self.requests));
        let c = &self.config;
        let x_free = self.current_x_free().filter(|_| c.use_x_free);
        let result = fixed_distance_placement(
            map,
            x_free,
            &pose,
            target,
            c.r_star,
            c.tolerance,
            c.arm_lateral_offset_m,
            &c.planning,
            seed,
        );
        send_plan(
            ctx,
            self.requests,
            &c.planning,
            self.label(),
            Some(pose),
            target,
            result.as_ref().map_err(|e| e.to_failure()),
        )?;
        let outcome = match result {
            Ok(path) => {
                let in_free = x_free
                    .and_then(|g| crate::grid::FreeSpace::from_grid(g).ok())
                    .is_some_and(|fs| fs.contains(target[0], target[1]));
                PlacementOutcome::Placed(dataflow_api::messages::planning::Placed {
                    pose: path.goal,
                    kept: vec![],
                    dropped: vec![],
                    fallback: None,
                    affordance_point_in_x_free: in_free,
                })
            }
            Err(e) => PlacementOutcome::Failed(e.to_failure()),
        };
        let placement = BasePlacement {
            optimisation: self.requests,
            method: PlacementMethod::FixedDistance,
            label: self.label(),
            affordance_point: Some(target),
            rounds_done: 0,
            outcome,
        };
        ctx.send(&fixed_distance_port::PLACEMENT, &placement)?;
        Ok(())
    }
}

impl Operator for FixedDistancePlacement {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        use fixed_distance_port as port;
        match msg.input {
            port::MAP => {
                self.map = Some(msg.decode()?);
                self.map_published_ns = msg.header.publish_time_ns;
            }
            port::X_FREE => {
                self.x_free = Some(msg.decode()?);
                self.x_free_published_ns = msg.header.publish_time_ns;
            }
            port::BASE_POSE => self.pose = Some(msg.decode()?),
            port::TARGET => match read_point(&msg, self.config.target_input)? {
                Ok((_, p, _)) => self.pending = Some(p),
                Err(failure) => {
                    self.requests += 1;
                    self.send_failure(None, failure, ctx)?;
                }
            },
            other => return Err(OperatorError::failed(format!("unexpected input `{other}`"))),
        }
        self.try_plan(ctx)?;
        Ok(Flow::Continue)
    }

    fn on_upstream_closed(&mut self, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if let Some(target) = self.pending.take() {
            self.requests += 1;
            let detail = self.missing_inputs();
            self.send_failure(Some(target), missing(detail), ctx)?;
        }
        Ok(Flow::Finish)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::grid_from;
    use dataflow_api::message::{Encode, KindInfo};
    use dataflow_api::messages::planning::RoundRecord;
    use dataflow_api::messages::sim::TaskStep;
    use dataflow_api::operator::testing::{Captured, received};
    use dataflow_api::{OperatorDescriptor, Registry};

    /// What the runtime builds from a node's config (`dataflow run` and `dataflow check` alike).
    fn build<T: BuiltinOperator>(config: &serde_json::Value) -> Result<Box<dyn Operator>, ConfigError> {
        (OperatorDescriptor::of::<T>().build)(config)
    }

    /// The ports `dataflow check` derives from a node's config (parsed and validated).
    fn ports<T: BuiltinOperator>(config: &serde_json::Value) -> Result<Ports, ConfigError> {
        (OperatorDescriptor::of::<T>().ports)(config)
    }

    fn feed<M: Encode>(op: &mut dyn Operator, input: &str, msg: &M, out: &mut Captured) -> Flow {
        let body = msg.encode_body().unwrap().to_vec();
        let kind: &KindInfo = &M::KIND;
        let mut ctx = Context::new("planner-under-test", 7, out);
        op.on_input(received(input, kind, &body), &mut ctx).unwrap()
    }

    /// `feed` with a frame publish stamp (what the runtime writes in every frame's header).
    fn feed_at<M: Encode>(
        op: &mut dyn Operator,
        input: &str,
        msg: &M,
        publish_time_ns: u64,
        out: &mut Captured,
    ) -> Flow {
        let body = msg.encode_body().unwrap().to_vec();
        let kind: &KindInfo = &M::KIND;
        let header = dataflow_api::frame::FrameHeader { kind: kind.id, flags: 0, seq: 0, publish_time_ns };
        let mut ctx = Context::new("planner-under-test", 7, out);
        op.on_input(Received { input, header, body: &body }, &mut ctx).unwrap()
    }

    fn open_x_free() -> OccupancyGrid {
        grid_from(80, 80, 0.05, [-2.0, -2.0], |x, y| x.hypot(y) > 0.3)
    }

    fn choice(step: u32, p: Option<[f64; 3]>) -> PointChoice {
        PointChoice {
            step,
            index: p.map(|_| 4),
            point_in_world: p,
            failure: p.is_none().then(|| "the VLM gave no keypoint".into()),
            simulated: true,
        }
    }

    /// Answers every ranking request with the candidates closest to +y.
    fn answer(req: &RankingRequest) -> Ranking {
        let mut c = req.candidates.clone();
        c.sort_by(|a, b| b.y.total_cmp(&a.y));
        Ranking {
            step: req.step,
            round: req.round,
            final_round: req.final_round,
            k: req.k,
            indices: c.iter().take(req.k as usize).map(|c| c.index).collect(),
            failure: None,
            simulated: true,
        }
    }

    /// The sampler wired to the vlm-ranker's `Ranking` output.
    fn sampler_op() -> Box<dyn Operator> {
        build::<CoarseToFineSampler>(&serde_json::json!({"wiring": {"ranking_input": "vlm_ranking"}})).unwrap()
    }

    #[test]
    fn by_default_the_sampler_takes_candidate_rankings_by_optimisation_id() {
        let mut op = build::<CoarseToFineSampler>(&serde_json::Value::Null).unwrap();
        let mut out = Captured::default();
        feed(op.as_mut(), "x_free", &open_x_free(), &mut out);
        feed(op.as_mut(), "affordance_point", &choice(0, Some([0.0, 0.0, 0.8])), &mut out);
        let set = out.decoded::<CandidateSet>("candidates")[0].clone();
        let stale =
            CandidateRanking { optimisation: set.optimisation + 5, round: 1, ranked: vec![1, 2, 3], backend: None };
        feed(op.as_mut(), "ranking", &stale, &mut out);
        assert_eq!(
            out.decoded::<CandidateSet>("candidates").len(),
            1,
            "an answer to another optimisation is not this round's"
        );
        let ok = CandidateRanking {
            optimisation: set.optimisation,
            round: 1,
            ranked: vec![3, 1, 2],
            backend: Some("simulated".into()),
        };
        feed(op.as_mut(), "ranking", &ok, &mut out);
        let second = out.decoded::<CandidateSet>("candidates")[1].clone();
        assert_eq!(second.round, 2);
        let empty = CandidateRanking { optimisation: set.optimisation, round: 2, ranked: vec![], backend: None };
        feed(op.as_mut(), "ranking", &empty, &mut out);
        let failed = &out.decoded::<BasePlacement>("placement")[0];
        assert!(
            matches!(&failed.outcome, PlacementOutcome::Failed(f) if f.kind == PlanningFailureKind::VlmFailure),
            "{failed:?}"
        );
    }

    #[test]
    fn the_sampler_operator_runs_the_loop_with_the_vlm_ranker_and_finishes() {
        let mut op = sampler_op();
        let mut out = Captured::default();
        assert_eq!(feed(op.as_mut(), "affordance_point", &choice(2, Some([0.0, 0.0, 0.8])), &mut out), Flow::Continue);
        assert!(out.sent.is_empty(), "waits for X_free");
        feed(op.as_mut(), "x_free", &open_x_free(), &mut out);
        {
            let mut ctx = Context::new("planner-under-test", 7, &mut out);
            assert_eq!(op.on_upstream_closed(&mut ctx).unwrap(), Flow::Continue, "an optimisation is in flight");
        }
        let mut flow = Flow::Continue;
        for round in 1..=4 {
            let requests: Vec<RankingRequest> = out.decoded("ranking_request");
            let req = requests.last().unwrap().clone();
            assert_eq!((req.step, req.round, req.k), (2, round, if round == 4 { 5 } else { 3 }));
            assert!(req.candidates.iter().all(|c| c.visible_in == vec![ImageRole::ObstacleMapPlus]));
            flow = feed(op.as_mut(), "ranking", &answer(&req), &mut out);
        }
        assert_eq!(flow, Flow::Finish, "done and upstream closed");
        assert_eq!(out.decoded::<CandidateSet>("candidates").len(), 4);
        let records: Vec<RoundRecord> = out.decoded("rounds");
        assert_eq!(records.len(), 4);
        assert_eq!(records[0].backend.as_deref(), Some("simulated"));
        let placements: Vec<BasePlacement> = out.decoded("placement");
        let PlacementOutcome::Placed(p) = &placements[0].outcome else { panic!("{:?}", placements[0]) };
        assert!(p.pose.y > 0.3, "the +y preference wins: {:?}", p.pose);
    }

    #[test]
    fn bad_answers_and_missing_inputs_become_typed_failures() {
        // A VLM answer with fewer than K indices.
        let mut op = sampler_op();
        let mut out = Captured::default();
        feed(op.as_mut(), "x_free", &open_x_free(), &mut out);
        feed(op.as_mut(), "affordance_point", &choice(0, Some([0.0, 0.0, 0.8])), &mut out);
        let req = out.decoded::<RankingRequest>("ranking_request")[0].clone();
        let mut short = answer(&req);
        short.indices.truncate(2);
        feed(op.as_mut(), "ranking", &short, &mut out);
        let failed = &out.decoded::<BasePlacement>("placement")[0];
        assert!(
            matches!(&failed.outcome, PlacementOutcome::Failed(f) if f.kind == PlanningFailureKind::RankingTooShort),
            "{failed:?}"
        );
        // A late answer to the failed optimisation is ignored.
        feed(op.as_mut(), "ranking", &answer(&req), &mut out);
        assert_eq!(out.decoded::<BasePlacement>("placement").len(), 1);

        // A VLM failure, a failed point choice, no free cell near g.
        let mut out = Captured::default();
        feed(op.as_mut(), "affordance_point", &choice(1, Some([0.0, 0.0, 0.8])), &mut out);
        let req = out.decoded::<RankingRequest>("ranking_request")[0].clone();
        let mut vlm_failed = answer(&req);
        vlm_failed.indices.clear();
        vlm_failed.failure = Some("HTTP 500 after 3 retries".into());
        feed(op.as_mut(), "ranking", &vlm_failed, &mut out);
        feed(op.as_mut(), "affordance_point", &choice(2, None), &mut out);
        feed(op.as_mut(), "affordance_point", &choice(3, Some([40.0, 0.0, 0.8])), &mut out);
        let kinds: Vec<PlanningFailureKind> = out
            .decoded::<BasePlacement>("placement")
            .iter()
            .map(|p| match &p.outcome {
                PlacementOutcome::Failed(f) => f.kind,
                other => panic!("{other:?}"),
            })
            .collect();
        assert_eq!(
            kinds,
            [
                PlanningFailureKind::VlmFailure,
                PlanningFailureKind::MissingInput,
                PlanningFailureKind::NoFreeCellWithinRadius
            ]
        );

        // g arrives, X_free never does.
        let mut op = sampler_op();
        let mut out = Captured::default();
        feed(op.as_mut(), "affordance_point", &choice(0, Some([0.0, 0.0, 0.8])), &mut out);
        let mut ctx = Context::new("planner-under-test", 7, &mut out);
        assert_eq!(op.on_upstream_closed(&mut ctx).unwrap(), Flow::Finish);
        let failed = &out.decoded::<BasePlacement>("placement")[0];
        assert!(
            matches!(&failed.outcome, PlacementOutcome::Failed(f) if f.kind == PlanningFailureKind::MissingInput && f.detail.contains("X_free"))
        );
    }

    #[test]
    fn the_same_run_seed_gives_the_same_messages() {
        let run = || {
            let mut op = sampler_op();
            let mut out = Captured::default();
            feed(op.as_mut(), "x_free", &open_x_free(), &mut out);
            feed(op.as_mut(), "affordance_point", &choice(0, Some([0.0, 0.0, 0.8])), &mut out);
            for _ in 0..4 {
                let req = out.decoded::<RankingRequest>("ranking_request").last().unwrap().clone();
                feed(op.as_mut(), "ranking", &answer(&req), &mut out);
            }
            out.sent
        };
        assert_eq!(run(), run());
    }

    fn task(name: &str, trial: u32) -> Task {
        Task { task: name.into(), trial, seed: 1, instruction: String::new(), steps: vec![] }
    }

    /// The candidates of round 1 of (task, trial, step), after `before` (other problems run
    /// to completion first in the same operator instance).
    fn round_one_after(
        config: &serde_json::Value,
        before: &[(&str, u32, u32)],
        problem: (&str, u32, u32),
    ) -> Vec<(u32, f64, f64)> {
        let mut op = if config.get("pivot").is_some() {
            build::<PivotSampler>(config).unwrap()
        } else {
            build::<CoarseToFineSampler>(config).unwrap()
        };
        let mut out = Captured::default();
        feed(op.as_mut(), "x_free", &open_x_free(), &mut out);
        for &(name, trial, step) in before {
            feed(op.as_mut(), "task", &task(name, trial), &mut out);
            feed(op.as_mut(), "affordance_point", &choice(step, Some([0.0, 0.0, 0.8])), &mut out);
            while out.decoded::<BasePlacement>("placement").is_empty() {
                let req = out.decoded::<RankingRequest>("ranking_request").last().unwrap().clone();
                feed(op.as_mut(), "ranking", &answer(&req), &mut out);
            }
            out = Captured::default();
        }
        let (name, trial, step) = problem;
        feed(op.as_mut(), "task", &task(name, trial), &mut out);
        feed(op.as_mut(), "affordance_point", &choice(step, Some([0.0, 0.0, 0.8])), &mut out);
        let set = out.decoded::<CandidateSet>("candidates")[0].clone();
        set.candidates.iter().map(|c| (c.index, c.x, c.y)).collect()
    }

    #[test]
    fn an_optimisation_draws_the_same_candidates_whatever_ran_before_it() {
        for config in [
            serde_json::json!({"wiring": {"ranking_input": "vlm_ranking"}}),
            serde_json::json!({"pivot": {"images": "map_and_affordance_rgb"}, "wiring": {"ranking_input": "vlm_ranking"}}),
        ] {
            let alone = round_one_after(&config, &[], ("move_pot", 2, 1));
            let after_others = round_one_after(&config, &[("throw_can", 0, 0), ("move_pot", 2, 0)], ("move_pot", 2, 1));
            assert_eq!(alone, after_others, "{config}: the episodes before do not change the stream");
            // The identity does decide it: another trial, task or step draws other candidates.
            for other in [("move_pot", 3, 1), ("throw_can", 2, 1), ("move_pot", 2, 0)] {
                assert_ne!(alone, round_one_after(&config, &[], other), "{config}: {other:?}");
            }
        }
        let base = 7;
        assert_eq!(optimisation_seed(base, Some(("a", 1)), 2), optimisation_seed(base, Some(("a", 1)), 2));
        assert_ne!(optimisation_seed(base, Some(("a", 1)), 2), optimisation_seed(base, None, 2));
        assert_ne!(optimisation_seed(base, Some(("a", 1)), 2), optimisation_seed(base + 1, Some(("a", 1)), 2));
    }

    #[test]
    fn pivot_rgb_needs_the_camera_and_marks_off_screen_candidates() {
        let config = serde_json::json!({"pivot": {"images": "rgb"}, "wiring": {"point_input": "points"}});
        let ports = ports::<PivotSampler>(&config).unwrap();
        assert!(ports.inputs.iter().any(|p| p.name == "camera"));
        let mut op = build::<PivotSampler>(&config).unwrap();
        let mut out = Captured::default();
        feed(op.as_mut(), "x_free", &open_x_free(), &mut out);
        feed(
            op.as_mut(),
            "affordance_point",
            &Points { frame: PointFrame::World, invalid_count: 0, points: vec![[0.0, 0.0, 0.5]] },
            &mut out,
        );
        assert!(out.sent.is_empty(), "waits for the camera");
        // A camera at (-2, 0, 1) looking along +x (optical z = world x, optical x = -world y,
        // optical y = -world z): candidates behind it (x < -2) are off-screen.
        let world_from_base = dataflow_api::messages::sensor::Pose3::from_planar(-2.0, 0.0, 0.0);
        let base_from_camera = dataflow_api::messages::sensor::Pose3 {
            translation: [0.0, 0.0, 1.0],
            rotation_xyzw: [-0.5, 0.5, -0.5, 0.5],
        };
        let camera = CameraInfo {
            width: 640,
            height: 480,
            fx: 300.0,
            fy: 300.0,
            cx: 320.0,
            cy: 240.0,
            depth_min: 0.1,
            depth_max: 10.0,
            base_from_camera,
            world_from_base,
        };
        feed(op.as_mut(), "camera", &camera, &mut out);
        let req = out.decoded::<RankingRequest>("ranking_request")[0].clone();
        assert_eq!(req.candidates.len(), 10);
        let mut seen = 0;
        for c in &req.candidates {
            // Independently: optical (x, y, z) = (-world y, 1 - world z, world x + 2).
            let z = c.x + 2.0;
            let (u, v) = (300.0 * -c.y / z + 320.0, 300.0 * 1.0 / z + 240.0);
            let visible = z > 0.0 && (0.0..640.0).contains(&u) && (0.0..480.0).contains(&v);
            assert_eq!(c.visible_in == vec![ImageRole::PlainRgb], visible, "{c:?}");
            seen += visible as usize;
        }
        assert!(seen > 0 && seen < req.candidates.len(), "both cases exercised: {seen} visible");
        let set = out.decoded::<CandidateSet>("candidates")[0].clone();
        assert_eq!((set.images, set.method), (PromptImages::Rgb, PlacementMethod::Pivot));
    }

    #[test]
    fn coarse_navigation_and_fixed_distance_operators_plan_or_fail_typed() {
        let map = grid_from(120, 120, 0.05, [0.0, 0.0], |x, y| {
            (0.1..5.9).contains(&x) && (0.1..5.9).contains(&y) && !((x - 3.0).abs() < 0.5 && (y - 4.0).abs() < 0.3)
        });
        let task = Task {
            task: "open_dishwasher".into(),
            trial: 0,
            seed: 1,
            instruction: "open the dishwasher".into(),
            steps: vec![TaskStep {
                object: "dishwasher".into(),
                sub_instruction: "pull the handle".into(),
                position: [3.0, 4.0],
            }],
        };
        let mut nav = build::<CoarseNavigation>(&serde_json::Value::Null).unwrap();
        let mut out = Captured::default();
        feed(nav.as_mut(), "task", &task, &mut out);
        feed(nav.as_mut(), "map", &map, &mut out);
        assert!(out.sent.is_empty(), "waits for the base pose");
        feed(nav.as_mut(), "base_pose", &Pose2 { x: 1.0, y: 1.0, yaw: 0.0 }, &mut out);
        let plan = &out.decoded::<NavigationPlan>("plan")[0];
        let NavigationOutcome::Reached(path) = &plan.outcome else { panic!("{plan:?}") };
        assert!((path.goal.x - 3.0).hypot(path.goal.y - 4.0) <= 1.5);
        assert_eq!(out.decoded::<Pose2>("goal"), vec![path.goal]);
        // Unreachable: the object walled in.
        let walled = grid_from(120, 120, 0.05, [0.0, 0.0], |x, y| ((x - 3.0).hypot(y - 4.0) - 1.8).abs() > 0.1);
        feed(nav.as_mut(), "map", &walled, &mut out);
        feed(nav.as_mut(), "task", &task, &mut out);
        let plans = out.decoded::<NavigationPlan>("plan");
        assert!(
            matches!(&plans[1].outcome, NavigationOutcome::Failed(f) if f.kind == PlanningFailureKind::GoalUnreachable),
            "{:?}",
            plans[1]
        );
        assert_eq!(out.decoded::<Pose2>("goal").len(), 1, "no goal for a failed plan");

        for planner in ["astar", "rrt_star"] {
            let config = serde_json::json!({"planning": {"planner": planner}});
            let mut fixed = build::<FixedDistancePlacement>(&config).unwrap();
            let mut out = Captured::default();
            feed(fixed.as_mut(), "map", &map, &mut out);
            feed(fixed.as_mut(), "x_free", &grid_from(120, 120, 0.05, [0.0, 0.0], |_, y| y < 3.6), &mut out);
            feed(fixed.as_mut(), "base_pose", &Pose2 { x: 1.0, y: 1.0, yaw: 0.0 }, &mut out);
            feed(
                fixed.as_mut(),
                "target",
                &Points { frame: PointFrame::World, invalid_count: 0, points: vec![[3.0, 3.7, 0.5]] },
                &mut out,
            );
            let placement = &out.decoded::<BasePlacement>("placement")[0];
            let PlacementOutcome::Placed(p) = &placement.outcome else { panic!("{planner}: {placement:?}") };
            assert!(((p.pose.x - 3.0).hypot(p.pose.y - 3.7) - 0.7).abs() < 0.1, "{planner}: {:?}", p.pose);
            assert_eq!(placement.label, format!("fixed_distance+{planner}"));
        }
    }

    /// A 6 m x 6 m room with a 1 m x 0.6 m object centred at (3, 4).
    fn room_with_object() -> OccupancyGrid {
        grid_from(120, 120, 0.05, [0.0, 0.0], |x, y| {
            (0.1..5.9).contains(&x) && (0.1..5.9).contains(&y) && !((x - 3.0).abs() < 0.5 && (y - 4.0).abs() < 0.3)
        })
    }

    fn placed_pose(out: &Captured, i: usize) -> Pose2 {
        let placement = &out.decoded::<BasePlacement>("placement")[i];
        match &placement.outcome {
            PlacementOutcome::Placed(p) => p.pose,
            other => panic!("{other:?}"),
        }
    }

    /// The Object Center wiring: X_free comes one node after the map it is derived from. An
    /// X_free published before the latest map (the previous scene's or step's) is not used;
    /// the placement waits for the one that follows the map, whatever order they arrive in.
    #[test]
    fn fixed_distance_uses_only_the_x_free_published_after_the_latest_map() {
        let target = Points { frame: PointFrame::World, invalid_count: 0, points: vec![[3.0, 3.7, 0.5]] };
        let below = grid_from(120, 120, 0.05, [0.0, 0.0], |_, y| y < 3.6);
        let right = grid_from(120, 120, 0.05, [0.0, 0.0], |x, _| x > 3.6);
        for planner in ["astar", "rrt_star"] {
            let mut fixed =
                build::<FixedDistancePlacement>(&serde_json::json!({"planning": {"planner": planner}})).unwrap();
            let mut out = Captured::default();
            // The previous observation: its map, its X_free (below the object), a placement.
            feed_at(fixed.as_mut(), "map", &room_with_object(), 100, &mut out);
            feed_at(fixed.as_mut(), "x_free", &below, 110, &mut out);
            feed_at(fixed.as_mut(), "base_pose", &Pose2 { x: 1.0, y: 1.0, yaw: 0.0 }, 100, &mut out);
            feed_at(fixed.as_mut(), "target", &target, 150, &mut out);
            assert!(placed_pose(&out, 0).y < 3.6, "{planner}: in the first X_free");
            // The next observation: a new map, then the target, before its X_free.
            feed_at(fixed.as_mut(), "map", &room_with_object(), 200, &mut out);
            feed_at(fixed.as_mut(), "target", &target, 250, &mut out);
            assert_eq!(
                out.decoded::<BasePlacement>("placement").len(),
                1,
                "{planner}: the old X_free is not used for the new map"
            );
            // Its X_free arrives: the placement is planned in it.
            feed_at(fixed.as_mut(), "x_free", &right, 210, &mut out);
            let pose = placed_pose(&out, 1);
            assert!(pose.x > 3.6 && ((pose.x - 3.0).hypot(pose.y - 3.7) - 0.7).abs() < 0.1, "{planner}: {pose:?}");
            // Arrival order does not matter, the stamps do: an X_free that overtook its map
            // (published after it, received before it) is used.
            feed_at(fixed.as_mut(), "x_free", &below, 310, &mut out);
            feed_at(fixed.as_mut(), "map", &room_with_object(), 300, &mut out);
            feed_at(fixed.as_mut(), "target", &target, 350, &mut out);
            assert!(placed_pose(&out, 2).y < 3.6, "{planner}: {:?}", placed_pose(&out, 2));
        }
        // The stream ends while only an older X_free is there: a failure that names it.
        let mut fixed = build::<FixedDistancePlacement>(&serde_json::Value::Null).unwrap();
        let mut out = Captured::default();
        feed_at(fixed.as_mut(), "x_free", &below, 10, &mut out);
        feed_at(fixed.as_mut(), "map", &room_with_object(), 20, &mut out);
        feed_at(fixed.as_mut(), "target", &target, 30, &mut out);
        let mut ctx = Context::new("planner-under-test", 7, &mut out);
        assert_eq!(fixed.on_upstream_closed(&mut ctx).unwrap(), Flow::Finish);
        let failed = &out.decoded::<BasePlacement>("placement")[0];
        let PlacementOutcome::Failed(f) = &failed.outcome else { panic!("{failed:?}") };
        assert_eq!(f.kind, PlanningFailureKind::MissingInput);
        assert!(
            f.detail.contains("the base pose") && f.detail.contains("the X_free of the latest map"),
            "{}",
            f.detail
        );
        // Without X_free (use_x_free: false) no X_free is waited for.
        let mut free_only = build::<FixedDistancePlacement>(&serde_json::json!({"use_x_free": false})).unwrap();
        let mut out = Captured::default();
        feed_at(free_only.as_mut(), "map", &room_with_object(), 20, &mut out);
        feed_at(free_only.as_mut(), "base_pose", &Pose2 { x: 1.0, y: 1.0, yaw: 0.0 }, 20, &mut out);
        feed_at(free_only.as_mut(), "target", &target, 30, &mut out);
        placed_pose(&out, 0);
    }

    /// The sampler plans in the X_free of the latest observation: an X_free published before
    /// the observation's map (input `map`) is the previous observation's, and a point that
    /// arrives with only that one waits for the new X_free (before, it started at once on the
    /// old one whenever local-map was slower than the VLM's answer).
    #[test]
    fn the_sampler_waits_for_the_x_free_of_the_latest_observation() {
        let below = grid_from(80, 80, 0.05, [-2.0, -2.0], |x, y| y < -0.5 && x.hypot(y) > 0.3);
        let above = grid_from(80, 80, 0.05, [-2.0, -2.0], |x, y| y > 0.5 && x.hypot(y) > 0.3);
        let map = open_x_free();
        let mut op = build::<CoarseToFineSampler>(&serde_json::Value::Null).unwrap();
        let mut out = Captured::default();
        feed_at(op.as_mut(), "map", &map, 100, &mut out);
        feed_at(op.as_mut(), "x_free", &below, 110, &mut out);
        // The next observation's map, then its point, before its X_free.
        feed_at(op.as_mut(), "map", &map, 200, &mut out);
        feed_at(op.as_mut(), "affordance_point", &choice(0, Some([0.0, 0.0, 0.8])), 250, &mut out);
        assert!(out.sent.is_empty(), "no optimisation on the previous observation's X_free: {:?}", out.sent);
        feed_at(op.as_mut(), "x_free", &above, 210, &mut out);
        let set = &out.decoded::<CandidateSet>("candidates")[0];
        assert!(set.candidates.iter().all(|c| c.y > 0.5), "candidates in the new X_free: {set:?}");

        // The stream ends while only the older X_free is there: a failure that names it.
        let mut op = build::<CoarseToFineSampler>(&serde_json::Value::Null).unwrap();
        let mut out = Captured::default();
        feed_at(op.as_mut(), "x_free", &below, 10, &mut out);
        feed_at(op.as_mut(), "map", &map, 20, &mut out);
        feed_at(op.as_mut(), "affordance_point", &choice(0, Some([0.0, 0.0, 0.8])), 30, &mut out);
        let mut ctx = Context::new("planner-under-test", 7, &mut out);
        assert_eq!(op.on_upstream_closed(&mut ctx).unwrap(), Flow::Finish);
        let failed = &out.decoded::<BasePlacement>("placement")[0];
        let PlacementOutcome::Failed(f) = &failed.outcome else { panic!("{failed:?}") };
        assert_eq!(f.kind, PlanningFailureKind::MissingInput);
        assert!(f.detail.contains("the X_free of the latest observation"), "{}", f.detail);
    }

    /// Object Center's X_free (0.4 m clearance) can leave no cell at r* = 0.7 m from the centre
    /// of a large object: the failure says so with the counts and the distance at which X_free
    /// begins, so a trial lost to it is readable in the report.
    #[test]
    fn no_x_free_cell_at_r_star_is_a_failure_that_says_how_far_x_free_is() {
        let target = Points { frame: PointFrame::World, invalid_count: 0, points: vec![[3.0, 4.0, 0.5]] };
        // X_free only farther than 1.0 m from the object's centre.
        let far = grid_from(120, 120, 0.05, [0.0, 0.0], |x, y| (x - 3.0).hypot(y - 4.0) > 1.0);
        let mut fixed = build::<FixedDistancePlacement>(&serde_json::Value::Null).unwrap();
        let mut out = Captured::default();
        feed(fixed.as_mut(), "map", &room_with_object(), &mut out);
        feed(fixed.as_mut(), "x_free", &far, &mut out);
        feed(fixed.as_mut(), "base_pose", &Pose2 { x: 1.0, y: 1.0, yaw: 0.0 }, &mut out);
        feed(fixed.as_mut(), "target", &target, &mut out);
        let failed = &out.decoded::<BasePlacement>("placement")[0];
        let PlacementOutcome::Failed(f) = &failed.outcome else { panic!("{failed:?}") };
        assert_eq!(f.kind, PlanningFailureKind::NoGoalCell);
        assert!(f.detail.contains("(0 are)") && f.detail.contains("in X_free"), "{}", f.detail);
        // The nearest usable X_free cells are just beyond 1.0 m (cell centres, 0.05 m cells).
        let at: f64 = f
            .detail
            .split("nearest to that ring are ")
            .nth(1)
            .and_then(|t| t.split(' ').next())
            .and_then(|t| t.parse().ok())
            .unwrap_or_else(|| panic!("{}", f.detail));
        assert!((1.0..1.06).contains(&at), "{at}: {}", f.detail);
        let plans = out.decoded::<NavigationPlan>("plan");
        assert!(matches!(&plans[0].outcome, NavigationOutcome::Failed(p) if p.kind == PlanningFailureKind::NoGoalCell));
        // No X_free cell at all.
        let none = grid_from(120, 120, 0.05, [0.0, 0.0], |_, _| false);
        feed(fixed.as_mut(), "x_free", &none, &mut out);
        feed(fixed.as_mut(), "target", &target, &mut out);
        let failed = &out.decoded::<BasePlacement>("placement")[1];
        let PlacementOutcome::Failed(f) = &failed.outcome else { panic!("{failed:?}") };
        assert!(f.detail.contains("no cell of the map is both traversable and in X_free"), "{}", f.detail);
    }

    /// Issue 13: the reachability inputs are ports only when the option is on; off, the ports
    /// are the paper's method's.
    #[test]
    fn the_reachability_inputs_are_ports_only_when_the_option_is_on() {
        let names = |v: serde_json::Value| {
            ports::<CoarseToFineSampler>(&v).unwrap().inputs.iter().map(|p| p.name.clone()).collect::<Vec<_>>()
        };
        assert_eq!(names(serde_json::Value::Null), ["task", "affordance_point", "x_free", "map", "ranking"]);
        assert_eq!(
            names(serde_json::json!({"sampler": {"semantic": false}})),
            ["task", "affordance_point", "x_free", "map", "ranking"]
        );
        for geometric in ["reachability", "distance_times_reachability"] {
            let on = names(serde_json::json!({"sampler": {"geometric": geometric}, "reach": {"threads": 1}}));
            assert_eq!(
                on,
                ["task", "affordance_point", "x_free", "map", "ranking", "obstacles", "ground_truth"],
                "{geometric}"
            );
        }
        assert!(
            ports::<CoarseToFineSampler>(&serde_json::json!({"reach": {"no_such": 1}})).is_err(),
            "the term's config is checked too"
        );
    }

    #[test]
    fn registration_ports_and_config_errors() {
        let mut registry = Registry::new();
        crate::register(&mut registry);
        let names: Vec<&str> = registry.names().collect();
        assert_eq!(names, ["coarse-navigation", "coarse-to-fine-sampler", "fixed-distance-placement", "pivot-sampler"]);
        for name in names {
            let d = registry.get(name).unwrap();
            let ports = (d.ports)(&serde_json::Value::Null).unwrap();
            assert!(!ports.inputs.is_empty() && !ports.outputs.is_empty());
            assert!((d.build)(&serde_json::json!({"no_such_field": 1})).is_err(), "{name}: unknown fields are errors");
        }
        let ablation = serde_json::json!({"sampler": {"alpha": {"fixed": 0.5}}});
        assert!(build::<CoarseToFineSampler>(&ablation).is_ok());
        let bad = serde_json::json!({"sampler": {"r_max": -1.0}});
        assert_eq!(build::<CoarseToFineSampler>(&bad).err().unwrap().path, "sampler.r_max");
    }

    /// Each case: a node config and the path of the field `dataflow check` must blame.
    type ConfigCase = (serde_json::Value, String);

    /// Every rule of a config (its own and its nested cores') is raised by the ports
    /// `dataflow check` derives, at the field's path, and construction refuses it the same way.
    fn assert_config_errors<T: BuiltinOperator>(cases: &[ConfigCase]) {
        for (config, path) in cases {
            let err = ports::<T>(config).expect_err(&format!("{}: {config} is refused", T::NAME));
            assert_eq!(err.path, *path, "{}: {config}: {err}", T::NAME);
            let err = build::<T>(config).err().unwrap_or_else(|| panic!("{}: {config} builds", T::NAME));
            assert_eq!(err.path, *path, "{}: {config}: {err}", T::NAME);
        }
    }

    /// (name, kind name) of each input and output.
    fn port_list(ports: &Ports) -> [Vec<(String, &'static str)>; 2] {
        let list = |specs: &[dataflow_api::PortSpec]| {
            specs.iter().map(|p| (p.name.clone(), p.kind.map_or("any", |k| k.name))).collect::<Vec<_>>()
        };
        [list(&ports.inputs), list(&ports.outputs)]
    }

    /// A missing config (`null`) and an empty one give the ports the operator always had.
    fn assert_default_ports<T: BuiltinOperator>(inputs: &[(&str, &str)], outputs: &[(&str, &str)]) {
        let expected = [inputs, outputs].map(|l| l.iter().map(|&(n, k)| (n.to_string(), k)).collect::<Vec<_>>());
        for config in [serde_json::Value::Null, serde_json::json!({})] {
            assert_eq!(port_list(&ports::<T>(&config).unwrap()), expected, "{}: {config}", T::NAME);
        }
    }

    #[test]
    fn sampler_config_errors_name_their_field() {
        use serde_json::json;
        let sampler = |fields: serde_json::Value| json!({ "sampler": fields });
        let mut cases = vec![
            (sampler(json!({"r_star": -1.0})), "sampler.r_star".into()),
            (sampler(json!({"alpha": {"fixed": 1.5}})), "sampler.alpha.fixed".into()),
            (
                sampler(json!({"alpha": {"sigmoid": {"alpha_max": -0.1, "gamma": 2.0}}})),
                "sampler.alpha.sigmoid.alpha_max".into(),
            ),
            (sampler(json!({"final_top": 2, "final_drop": 2})), "sampler.final_top".into()),
            (sampler(json!({"reach_floor": 0.0})), "sampler.reach_floor".into()),
            (sampler(json!({"reach_floor": 1.5})), "sampler.reach_floor".into()),
            (json!({"sampler": {"geometric": "reachability"}, "reach": {"max_turns": 0}}), "reach.max_turns".into()),
            (
                json!({"sampler": {"geometric": "distance_times_reachability"}, "reach": {"quantum_m": 0.0}}),
                "reach.quantum_m".into(),
            ),
        ];
        for field in ["r_max", "sigma_sample", "sigma_g", "sigma_s0", "sigma_s_decay", "delta"] {
            cases.push((sampler(json!({ field: 0.0 })), format!("sampler.{field}")));
            cases.push((sampler(json!({ field: -1.0 })), format!("sampler.{field}")));
        }
        for field in ["candidates", "max_draws", "shown", "rounds", "top_k"] {
            cases.push((sampler(json!({ field: 0 })), format!("sampler.{field}")));
        }
        assert_config_errors::<CoarseToFineSampler>(&cases);
        // JSON has no infinity: the sigmoid's gamma is checked on the typed config.
        let infinite_gamma = SamplerConfig {
            alpha: crate::sampler::AlphaSchedule::Sigmoid { alpha_max: 0.6, gamma: f64::INFINITY },
            ..SamplerConfig::default()
        };
        assert_eq!(infinite_gamma.validate().unwrap_err().path, "alpha.sigmoid.gamma");
        // The term's config is not read (nor checked) when w_geo is the paper's distance window.
        ports::<CoarseToFineSampler>(&json!({"reach": {"max_turns": 0}})).unwrap();
        // Only construction can find that the URDF is not there: at the field naming it.
        let absent =
            json!({"sampler": {"geometric": "reachability"}, "reach": {"urdf_path": "/nonexistent/tiago.urdf"}});
        ports::<CoarseToFineSampler>(&absent).unwrap();
        assert_eq!(build::<CoarseToFineSampler>(&absent).err().unwrap().path, "reach.urdf_path");
    }

    #[test]
    fn sampler_default_ports_are_unchanged() {
        assert_default_ports::<CoarseToFineSampler>(
            &[
                ("task", "Task"),
                ("affordance_point", "PointChoice"),
                ("x_free", "OccupancyGrid"),
                ("map", "OccupancyGrid"),
                ("ranking", "CandidateRanking"),
            ],
            &[
                ("candidates", "CandidateSet"),
                ("ranking_request", "RankingRequest"),
                ("placement", "BasePlacement"),
                ("rounds", "RoundRecord"),
            ],
        );
        let wired = serde_json::json!({"wiring": {"point_input": "points", "ranking_input": "vlm_ranking"}});
        let [inputs, _] = port_list(&ports::<CoarseToFineSampler>(&wired).unwrap());
        assert_eq!(inputs[1], ("affordance_point".to_string(), "Points"));
        assert_eq!(inputs[4], ("ranking".to_string(), "Ranking"));
    }

    #[test]
    fn pivot_config_errors_name_their_field() {
        use serde_json::json;
        let mut cases = vec![];
        for field in ["rounds", "candidates", "top_k", "max_draws"] {
            cases.push((json!({"pivot": { field: 0 }}), format!("pivot.{field}")));
        }
        for field in ["initial_std", "min_std", "max_radius"] {
            cases.push((json!({"pivot": { field: 0.0 }}), format!("pivot.{field}")));
            cases.push((json!({"pivot": { field: -1.0 }}), format!("pivot.{field}")));
        }
        assert_config_errors::<PivotSampler>(&cases);
    }

    #[test]
    fn pivot_default_ports_are_unchanged() {
        // PIVOT(I) by default: the camera tells which candidates the RGB image shows.
        assert_default_ports::<PivotSampler>(
            &[
                ("task", "Task"),
                ("affordance_point", "PointChoice"),
                ("x_free", "OccupancyGrid"),
                ("map", "OccupancyGrid"),
                ("ranking", "CandidateRanking"),
                ("camera", "CameraInfo"),
            ],
            &[
                ("candidates", "CandidateSet"),
                ("ranking_request", "RankingRequest"),
                ("placement", "BasePlacement"),
                ("rounds", "RoundRecord"),
            ],
        );
    }

    /// The planner's settings are nested in both navigation operators' configs.
    fn planning_cases() -> Vec<ConfigCase> {
        use serde_json::json;
        vec![
            (json!({"planning": {"robot_radius": -0.1}}), "planning.robot_radius".into()),
            (json!({"planning": {"rrt_star": {"max_iterations": 0}}}), "planning.rrt_star.max_iterations".into()),
            (json!({"planning": {"rrt_star": {"step": 0.0}}}), "planning.rrt_star.step".into()),
            (json!({"planning": {"rrt_star": {"goal_bias": 1.5}}}), "planning.rrt_star.goal_bias".into()),
            (json!({"planning": {"rrt_star": {"gamma_factor": -1.0}}}), "planning.rrt_star.gamma_factor".into()),
        ]
    }

    #[test]
    fn coarse_navigation_config_errors_name_their_field() {
        use serde_json::json;
        let mut cases = vec![
            (json!({"reach_m": 0.0}), "reach_m".into()),
            (json!({"reach_m": -1.5}), "reach_m".into()),
            (json!({"min_distance_m": -0.1}), "min_distance_m".into()),
            (json!({"min_distance_m": 1.5}), "min_distance_m".into()),
            (json!({"reach_m": 1.0, "min_distance_m": 1.2}), "min_distance_m".into()),
        ];
        cases.extend(planning_cases());
        assert_config_errors::<CoarseNavigation>(&cases);
    }

    #[test]
    fn coarse_navigation_default_ports_are_unchanged() {
        assert_default_ports::<CoarseNavigation>(
            &[("map", "OccupancyGrid"), ("base_pose", "Pose2"), ("task", "Task")],
            &[("plan", "NavigationPlan"), ("goal", "Pose2")],
        );
        let points = serde_json::json!({"target_input": "points"});
        let [inputs, _] = port_list(&ports::<CoarseNavigation>(&points).unwrap());
        assert_eq!(inputs[2], ("target".to_string(), "Points"));
    }

    #[test]
    fn fixed_distance_config_errors_name_their_field() {
        use serde_json::json;
        let mut cases = vec![
            (json!({"r_star": 0.0}), "r_star".into()),
            (json!({"r_star": -0.7}), "r_star".into()),
            (json!({"tolerance": 0.0}), "tolerance".into()),
            (json!({"tolerance": -0.05}), "tolerance".into()),
        ];
        cases.extend(planning_cases());
        assert_config_errors::<FixedDistancePlacement>(&cases);
    }

    #[test]
    fn fixed_distance_default_ports_are_unchanged() {
        assert_default_ports::<FixedDistancePlacement>(
            &[("map", "OccupancyGrid"), ("base_pose", "Pose2"), ("target", "Points"), ("x_free", "OccupancyGrid")],
            &[("placement", "BasePlacement"), ("plan", "NavigationPlan"), ("goal", "Pose2")],
        );
        let choice = serde_json::json!({"target_input": "point_choice", "use_x_free": false});
        let [inputs, _] = port_list(&ports::<FixedDistancePlacement>(&choice).unwrap());
        assert_eq!(inputs.len(), 3);
        assert_eq!(inputs[2], ("target".to_string(), "PointChoice"));
    }
}
