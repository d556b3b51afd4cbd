//! The thin `episode-executor` operator around [`crate::core::EpisodeExecutor`].
//!
//! It is the driver of the graph's big cycle (bridge -> method -> executor -> bridge): it
//! sends the first `reset` in `on_start` and returns `Flow::Finish` once the bridge has
//! answered `shutdown`. Besides commanding the bridge it is the method's gate and relay:
//!
//! * **Gate.** The bridge republishes its sensors after every command; the method must run once
//!   per step, on the observation after coarse navigation (and the `segmentation` operator
//!   fails the graph on a frame where the target is not visible). So the sensors go to the
//!   executor, which forwards that one observation (outputs `occupancy`, `base_pose`,
//!   `camera_info`, `depth`, `rgb`, `segmentation`, in that order, trigger last) after
//!   checking that the target is in view.
//! * **Relay.** `direction` (to the renderer), `affordance_point` and `ranking` (to the
//!   sampler) pass through the executor: when it finishes, these edges end, which ends the
//!   renderer <-> ranker <-> sampler loop (inside the big cycle no node of it would ever see
//!   its upstream close).
//!
//! The ports, each with what it carries and why: [`input`] and [`output`].

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;

use dataflow_api::message::{Message, View};
use dataflow_api::messages::executor::TrialReport;
use dataflow_api::messages::kinematics::{ValidationRequest, ValidationResult};
use dataflow_api::messages::planning::{BasePlacement, CandidateRanking, NavigationPlan};
use dataflow_api::messages::sensor::{
    CameraInfo, DepthImage, EncodedImage, Image, OccupancyGrid, PointFrame, Points, Pose2, Segmentation,
    SegmentationView,
};
use dataflow_api::messages::sim::{GroundTruth, Outcome, SimCommand, Task};
use dataflow_api::messages::vlm::{DirectionDecision, PointChoice};
use dataflow_api::{
    BuiltinOperator, ConfigError, Context, Flow, Operator, OperatorError, Output, Ports, Received, Validate,
};
use serde::{Deserialize, Serialize};

use crate::core::{Action, Episode, EpisodeExecutor, Event, Reply, default_episodes};

/// Config of `episode-executor`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExecutorConfig {
    /// The trials to run, in order. Default: trial 0 of each of the five tasks.
    pub episodes: Vec<Episode>,
    /// Folder for the Affordance RGB / Obstacle Map+ PNGs of each step (relative to the graph
    /// file's folder, the nodes' working directory); `null`: none are written. Default `out`.
    pub output_dir: Option<PathBuf>,
    /// The method runs only if the step's object covers at least this many pixels of the
    /// observation after coarse navigation; else the trial fails with that reason. Default 50.
    pub min_target_pixels: u64,
    /// How often a coarse-navigation request is re-sent when the plan started from a stale
    /// pose. Default 2.
    pub navigation_retries: u32,
    /// Pause (ms) between forwarding an observation's frames and its trigger (the segmentation
    /// frame; the navigation target). The consumers keep the latest message of each input and
    /// read their inputs in port order, with no frame id to match a trigger to its frames; a
    /// trigger that arrives in the same polling round as the frames can run on the previous
    /// frames (seen: the keypoint clusterer with the previous RGB). The pause lets them read
    /// the frames first. Default 50.
    pub trigger_delay_ms: u64,
    /// Each step starts with coarse navigation (A* to within 1.5 m of the object, facing it):
    /// the paper's setup for every method except Object Center + A*/RRT*. Default true.
    pub coarse_navigation: bool,
    /// Hold the VLM's affordance point until the arrow renderer has drawn the step's direction
    /// (see the crate README: round 1's Obstacle Map+ must have the fan). Graphs whose VLM asks
    /// no direction (Affordance Point + A*/RRT*, PIVOT(I)) set false. Default true.
    pub await_direction: bool,
    /// A file that gets every `TrialReport` as one JSON line, written and flushed as each
    /// trial ends (truncated at start; relative to the graph file's folder). Default none.
    pub report_file: Option<PathBuf>,
    /// Only these trials' images go to `output_dir` (a benchmark keeps the figures of one
    /// trial per task, not thousands of PNGs). Default none: every trial's.
    pub image_trials: Option<Vec<u32>>,
}

impl Default for ExecutorConfig {
    fn default() -> Self {
        ExecutorConfig {
            episodes: default_episodes(),
            output_dir: Some(PathBuf::from("out")),
            min_target_pixels: 50,
            navigation_retries: 2,
            trigger_delay_ms: 50,
            coarse_navigation: true,
            await_direction: true,
            report_file: None,
            image_trials: None,
        }
    }
}

impl Validate for ExecutorConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        // With no episode the node would only shut the bridge down: a graph that runs nothing.
        if self.episodes.is_empty() {
            return Err(ConfigError::at("episodes", "is empty: list at least one `{task, trial}` to run"));
        }
        for (i, episode) in self.episodes.iter().enumerate() {
            episode.validate().map_err(|e| e.within(&format!("episodes[{i}]")))?;
        }
        Ok(())
    }
}

/// Input names (`match msg.input` in `on_input`). A gated sensor's input and output have the
/// same name: downstream the method's operators read the executor's outputs as they would the
/// bridge's.
pub mod input {
    /// The bridge's answer to a `sim_command` (Outcome); handled once the frames that come
    /// with it are in too.
    pub const OUTCOME: &str = "outcome";
    /// The trial's Task, after a `reset`.
    pub const TASK: &str = "task";
    /// The trial's GroundTruth, after a `reset`.
    pub const GROUND_TRUTH: &str = "ground_truth";
    pub const OCCUPANCY: &str = "occupancy";
    pub const BASE_POSE: &str = "base_pose";
    pub const CAMERA_INFO: &str = "camera_info";
    pub const DEPTH: &str = "depth";
    pub const RGB: &str = "rgb";
    /// Also tells whether the step's object is in view (pixels per object).
    pub const SEGMENTATION: &str = "segmentation";
    /// The bridge's sensors the executor gates, in forwarding order (trigger last): a reply
    /// to a command that moved the robot is complete once each has come.
    pub const SENSORS: [&str; 6] = [OCCUPANCY, BASE_POSE, CAMERA_INFO, DEPTH, RGB, SEGMENTATION];
    /// Coarse navigation's NavigationPlan.
    pub const PLAN: &str = "plan";
    /// The VLM's DirectionDecision, relayed to the renderer.
    pub const DIRECTION: &str = "direction";
    /// The VLM's PointChoice, relayed to the sampler.
    pub const AFFORDANCE_POINT: &str = "affordance_point";
    /// The VLM ranker's CandidateRanking, relayed to the sampler on `ranking`.
    pub const CANDIDATE_RANKING: &str = "candidate_ranking";
    /// The method's BasePlacement.
    pub const PLACEMENT: &str = "placement";
    /// The IK validator's ValidationResult (echoes the request id).
    pub const VALIDATION: &str = "validation";
    /// The 12-arrow direction query (EncodedImage PNG), saved to `output_dir` as
    /// `<task>_trial<n>_step<k>_direction_rgb.png`; so are the three below.
    pub const DIRECTION_RGB: &str = "direction_rgb";
    /// The arrow renderer's Affordance RGB; its arrival also releases the held points.
    pub const AFFORDANCE_RGB: &str = "affordance_rgb";
    /// The arrow renderer's Obstacle Map+ per round (`..._obstacle_map_plus_round<r>.png`).
    pub const OBSTACLE_MAP_PLUS: &str = "obstacle_map_plus";
    /// The `round-heatmap` operator's candidate distribution per round (`..._heatmap_round<r>.png`).
    pub const HEATMAP: &str = "heatmap";
}

/// Output ports.
pub mod output {
    use super::{
        CameraInfo, CandidateRanking, DepthImage, DirectionDecision, Image, OccupancyGrid, Output, PointChoice, Points,
        Pose2, Segmentation, SimCommand, TrialReport, ValidationRequest, input,
    };

    pub const SIM_COMMAND: Output<SimCommand> = Output::new("sim_command");
    // The gated observation (see the module docs), sent in this order.
    pub const OCCUPANCY: Output<OccupancyGrid> = Output::new(input::OCCUPANCY);
    pub const BASE_POSE: Output<Pose2> = Output::new(input::BASE_POSE);
    pub const CAMERA_INFO: Output<CameraInfo> = Output::new(input::CAMERA_INFO);
    pub const DEPTH: Output<DepthImage> = Output::new(input::DEPTH);
    pub const RGB: Output<Image> = Output::new(input::RGB);
    pub const SEGMENTATION: Output<Segmentation> = Output::new(input::SEGMENTATION);
    /// Coarse navigation's map: the latest observation's.
    pub const NAV_MAP: Output<OccupancyGrid> = Output::new("nav_map");
    /// Coarse navigation's start: the latest observation's base pose.
    pub const NAV_POSE: Output<Pose2> = Output::new("nav_pose");
    /// Coarse navigation's target p_t (the step's object position); its trigger, sent last.
    pub const NAV_TARGET: Output<Points> = Output::new("nav_target");
    /// The step's object position, with every observation sent to the method (after its
    /// frames): the Object Center baselines' target and trigger.
    pub const OBJECT_CENTER: Output<Points> = Output::new("object_center");
    /// The IK validator's `occupancy`: the observation's map, sent with every observation that
    /// goes to the method, so before the step's request.
    pub const VALIDATOR_MAP: Output<OccupancyGrid> = Output::new("validator_map");
    /// The IK validator's `request`: the step, its objects, the judge's settings, the reported
    /// base pose, where the arm starts and what the hand holds. The result, on `validation`,
    /// echoes its id and its trajectory goes to the bridge unchanged.
    pub const VALIDATOR_REQUEST: Output<ValidationRequest> = Output::new("validator_request");
    /// The relayed `direction` (to the renderer).
    pub const DIRECTION: Output<DirectionDecision> = Output::new("direction");
    /// The relayed `affordance_point` (to the sampler), held until the renderer has drawn
    /// the step's direction when `await_direction`.
    pub const AFFORDANCE_POINT: Output<PointChoice> = Output::new("affordance_point");
    /// The relayed `candidate_ranking` (to the sampler).
    pub const RANKING: Output<CandidateRanking> = Output::new("ranking");
    /// One TrialReport per trial; its `line` is also printed on stdout.
    pub const REPORT: Output<TrialReport> = Output::new("report");
}

impl BuiltinOperator for ExecutorOp {
    const NAME: &'static str = "episode-executor";
    const SUMMARY: &'static str = "drives the simulator through trials: coarse navigation, the method's base placement, IK validation, execution; one line per trial";
    type Config = ExecutorConfig;

    fn ports(config: &ExecutorConfig) -> Ports {
        // Required: the bridge's outputs, the placement and the validation; the plan with
        // coarse navigation; the direction and the point when the point waits for the
        // direction's drawing. The ranking is only relayed and the images only saved.
        Ports::new()
            .input::<Outcome>(input::OUTCOME)
            .input::<Task>(input::TASK)
            .input::<GroundTruth>(input::GROUND_TRUTH)
            .input::<OccupancyGrid>(input::OCCUPANCY)
            .input::<Pose2>(input::BASE_POSE)
            .input::<CameraInfo>(input::CAMERA_INFO)
            .input::<DepthImage>(input::DEPTH)
            .input::<Image>(input::RGB)
            .input::<Segmentation>(input::SEGMENTATION)
            .input_if::<NavigationPlan>(input::PLAN, config.coarse_navigation)
            .input_if::<DirectionDecision>(input::DIRECTION, config.await_direction)
            .input_if::<PointChoice>(input::AFFORDANCE_POINT, config.await_direction)
            .optional_input::<CandidateRanking>(input::CANDIDATE_RANKING)
            .input::<BasePlacement>(input::PLACEMENT)
            .input::<ValidationResult>(input::VALIDATION)
            .optional_input::<EncodedImage>(input::DIRECTION_RGB)
            .optional_input::<EncodedImage>(input::AFFORDANCE_RGB)
            .optional_input::<EncodedImage>(input::OBSTACLE_MAP_PLUS)
            .optional_input::<EncodedImage>(input::HEATMAP)
            .output(&output::SIM_COMMAND)
            .output(&output::OCCUPANCY)
            .output(&output::BASE_POSE)
            .output(&output::CAMERA_INFO)
            .output(&output::DEPTH)
            .output(&output::RGB)
            .output(&output::SEGMENTATION)
            .output(&output::NAV_MAP)
            .output(&output::NAV_POSE)
            .output(&output::NAV_TARGET)
            .output(&output::OBJECT_CENTER)
            .output(&output::VALIDATOR_MAP)
            .output(&output::VALIDATOR_REQUEST)
            .output(&output::DIRECTION)
            .output(&output::AFFORDANCE_POINT)
            .output(&output::RANKING)
            .output(&output::REPORT)
    }

    fn new(config: ExecutorConfig) -> Result<Self, ConfigError> {
        let core = EpisodeExecutor::new(config.episodes, config.min_target_pixels, config.navigation_retries);
        Ok(ExecutorOp {
            core: if config.coarse_navigation { core } else { core.without_coarse_navigation() },
            output_dir: config.output_dir,
            frames: BTreeMap::new(),
            fresh: BTreeSet::new(),
            task: None,
            truth: None,
            pending_outcome: None,
            saved_maps: BTreeMap::new(),
            trigger_delay: std::time::Duration::from_millis(config.trigger_delay_ms),
            points_ready: BTreeSet::new(),
            awaiting_affordance_rgb: None,
            held_points: Vec::new(),
            await_direction: config.await_direction,
            report_file: None,
            report_path: config.report_file,
            image_trials: config.image_trials,
            last_placing: None,
        })
    }
}

/// The `episode-executor` operator.
pub struct ExecutorOp {
    core: EpisodeExecutor,
    output_dir: Option<PathBuf>,
    /// The latest body of each sensor input.
    frames: BTreeMap<&'static str, Vec<u8>>,
    /// Sensor inputs (and `task` / `ground_truth`) received since the last command.
    fresh: BTreeSet<String>,
    task: Option<Task>,
    truth: Option<GroundTruth>,
    /// An outcome waiting for the rest of its reply.
    pending_outcome: Option<Outcome>,
    /// Per-round images (Obstacle Map+, heat map) saved per step and image (for their names).
    saved_maps: BTreeMap<String, u32>,
    trigger_delay: std::time::Duration,
    /// Steps (task, trial, step) whose affordance points may go to the sampler.
    points_ready: BTreeSet<(String, u32, u32)>,
    /// The step whose direction went to the renderer, until its Affordance RGB comes back.
    awaiting_affordance_rgb: Option<(String, u32, u32)>,
    /// Affordance points held back until the renderer has drawn their step's direction: it
    /// draws a round's Obstacle Map+ with whatever direction it has when the candidates come,
    /// so the direction must be in before the sampler's first candidates (which follow the
    /// point). The Affordance RGB it sends for the direction is the sign that it is.
    held_points: Vec<PointChoice>,
    await_direction: bool,
    /// `report_file` from the config, and the file once the node has started.
    report_path: Option<PathBuf>,
    report_file: Option<std::fs::File>,
    image_trials: Option<Vec<u32>>,
    /// The step placed last (images may come after its placement).
    last_placing: Option<crate::core::StepLabel>,
}

fn failed(e: impl std::fmt::Display) -> OperatorError {
    OperatorError::failed(e.to_string())
}

impl ExecutorOp {
    fn write_report(&mut self, report: &TrialReport) -> Result<(), OperatorError> {
        use std::io::Write;
        let (Some(path), Some(file)) = (&self.report_path, &mut self.report_file) else { return Ok(()) };
        let mut line = serde_json::to_vec(report).map_err(failed)?;
        line.push(b'\n');
        file.write_all(&line).and_then(|_| file.flush()).map_err(|e| failed(format!("writing {}: {e}", path.display())))
    }

    /// Keeps a gated sensor's latest frame as received (checked to be an `M`), and hands the
    /// pending outcome over if that completes its reply.
    fn keep_frame<M: Message>(
        &mut self,
        input: &'static str,
        msg: &Received<'_>,
        ctx: &mut Context<'_>,
    ) -> Result<Flow, OperatorError> {
        dataflow_api::message::expect_kind(&M::KIND, msg.header.kind)
            .map_err(|source| OperatorError::Decode { input: msg.input.to_string(), source })?;
        let buf = self.frames.entry(input).or_default();
        buf.clear();
        buf.extend_from_slice(msg.body);
        self.fresh.insert(input.to_string());
        self.try_reply(ctx)
    }

    /// Sends the latest frame of a gated sensor input, its bytes unchanged, on `output`.
    fn forward<M: Message>(&self, input: &str, output: &Output<M>, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let body =
            self.frames.get(input).ok_or_else(|| failed(format!("no `{input}` frame received yet to forward")))?;
        ctx.send_with(output, body.len(), &mut |buf| buf.copy_from_slice(body))?;
        Ok(())
    }

    fn decoded<M: dataflow_api::message::Decode>(&self, input: &str) -> Result<Option<M>, OperatorError> {
        self.frames.get(input).map(|b| M::decode_body(b).map_err(|e| failed(format!("`{input}`: {e}")))).transpose()
    }

    fn run(&mut self, event: Event, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        let actions = self.core.handle(event);
        if let Some(label) = self.core.placing() {
            self.last_placing = Some(label);
        }
        let mut flow = Flow::Continue;
        for action in actions {
            match action {
                Action::Command(cmd) => {
                    self.fresh.clear();
                    self.pending_outcome = None;
                    ctx.send(&output::SIM_COMMAND, &cmd)?;
                }
                Action::Navigate { target } => {
                    self.forward(input::OCCUPANCY, &output::NAV_MAP, ctx)?;
                    self.forward(input::BASE_POSE, &output::NAV_POSE, ctx)?;
                    std::thread::sleep(self.trigger_delay);
                    let points = Points {
                        frame: PointFrame::World,
                        invalid_count: 0,
                        points: vec![[target[0] as f32, target[1] as f32, 0.0]],
                    };
                    ctx.send(&output::NAV_TARGET, &points)?;
                }
                Action::RunMethod { object_center } => {
                    self.forward(input::OCCUPANCY, &output::VALIDATOR_MAP, ctx)?;
                    // In `input::SENSORS` order, the segmentation (the trigger) last.
                    self.forward(input::OCCUPANCY, &output::OCCUPANCY, ctx)?;
                    self.forward(input::BASE_POSE, &output::BASE_POSE, ctx)?;
                    self.forward(input::CAMERA_INFO, &output::CAMERA_INFO, ctx)?;
                    self.forward(input::DEPTH, &output::DEPTH, ctx)?;
                    self.forward(input::RGB, &output::RGB, ctx)?;
                    std::thread::sleep(self.trigger_delay);
                    self.forward(input::SEGMENTATION, &output::SEGMENTATION, ctx)?;
                    // After the frames: it is the Object Center baselines' trigger.
                    let center = Points {
                        frame: PointFrame::World,
                        invalid_count: 0,
                        points: vec![[object_center[0] as f32, object_center[1] as f32, 0.0]],
                    };
                    ctx.send(&output::OBJECT_CENTER, &center)?;
                }
                Action::Validate { request } => ctx.send(&output::VALIDATOR_REQUEST, request.as_ref())?,
                Action::Report(report) => {
                    println!("{}", report.line);
                    self.write_report(&report)?;
                    ctx.send(&output::REPORT, &report)?;
                }
                Action::Finish => flow = Flow::Finish,
                Action::Log(line) => eprintln!("{line}"),
            }
        }
        Ok(flow)
    }

    /// Whether this outcome comes with a fresh set of frames (the bridge republishes its
    /// sensors after every command it carries out, and the task and truth after a reset).
    fn expected_frames(outcome: &Outcome) -> Vec<&'static str> {
        let unparsed = outcome
            .failure
            .as_ref()
            .is_some_and(|f| f.kind == "bad_command" || f.kind == "no_trial" || f.kind == "unknown_task");
        let mut names: Vec<&'static str> = match outcome.command.as_str() {
            "move_base" | "execute" | "observe" if !unparsed => input::SENSORS.to_vec(),
            "reset" if outcome.ok => input::SENSORS.to_vec(),
            _ => vec![],
        };
        if outcome.command == "reset" && outcome.ok {
            names.extend([input::TASK, input::GROUND_TRUTH]);
        }
        names
    }

    /// Hands the pending outcome to the core once its whole reply is in.
    fn try_reply(&mut self, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        let Some(outcome) = &self.pending_outcome else { return Ok(Flow::Continue) };
        if !Self::expected_frames(outcome).iter().all(|n| self.fresh.contains(*n)) {
            return Ok(Flow::Continue);
        }
        let outcome = self.pending_outcome.take().expect("checked above");
        let with_frames = !Self::expected_frames(&outcome).is_empty();
        let mut reply = Reply { outcome: Some(outcome), ..Reply::default() };
        if with_frames {
            reply.base_pose = self.decoded::<Pose2>(input::BASE_POSE)?;
            if let Some(body) = self.frames.get(input::SEGMENTATION) {
                let seg =
                    SegmentationView::view_body(body).map_err(|e| failed(format!("`{}`: {e}", input::SEGMENTATION)))?;
                reply.visible_pixels = pixels_per_object(&seg);
            }
            if self.fresh.contains(input::TASK) {
                reply.task = self.task.clone();
                reply.truth = self.truth.clone();
            }
        }
        self.run(Event::Sim(reply), ctx)
    }

    /// Lets the points of a step go to the sampler (those held and those still to come).
    fn release_points(&mut self, key: (String, u32, u32), ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let (ready, held): (Vec<PointChoice>, Vec<PointChoice>) =
            std::mem::take(&mut self.held_points).into_iter().partition(|p| self.step_key(p.step) == key);
        self.held_points = held;
        self.points_ready.insert(key);
        for p in ready {
            ctx.send(&output::AFFORDANCE_POINT, &p)?;
            self.run(Event::Point(p), ctx)?;
        }
        Ok(())
    }

    /// (task, trial, step) of a VLM decision: the current trial's.
    fn step_key(&self, step: u32) -> (String, u32, u32) {
        let (task, trial) = self.task.as_ref().map_or((String::new(), 0), |t| (t.task.clone(), t.trial));
        (task, trial, step)
    }

    fn save_png(&mut self, what: &str, msg: &Received<'_>) -> Result<(), OperatorError> {
        let image: EncodedImage = msg.decode()?;
        // Images of a step may arrive after its placement (the final round's heat map is drawn
        // by another node): they belong to the step placed last.
        let (Some(dir), Some(label)) = (&self.output_dir, self.core.placing().or_else(|| self.last_placing.clone()))
        else {
            return Ok(());
        };
        if self.image_trials.as_ref().is_some_and(|t| !t.contains(&label.trial)) {
            return Ok(());
        }
        let stem = format!("{}_trial{}_step{}", label.task, label.trial, label.step);
        let name = if what == input::OBSTACLE_MAP_PLUS || what == input::HEATMAP {
            let n = self.saved_maps.entry(format!("{stem}_{what}")).or_insert(0);
            *n += 1;
            format!("{stem}_{what}_round{n}.png")
        } else {
            format!("{stem}_{what}.png")
        };
        std::fs::create_dir_all(dir).map_err(|e| failed(format!("creating {}: {e}", dir.display())))?;
        let path = dir.join(name);
        std::fs::write(&path, &image.data).map_err(|e| failed(format!("writing {}: {e}", path.display())))?;
        Ok(())
    }
}

/// Pixels per object name in a segmentation frame.
pub fn pixels_per_object(seg: &SegmentationView<'_>) -> BTreeMap<String, u64> {
    let mut by_id: BTreeMap<u32, u64> = BTreeMap::new();
    for b in seg.id_bytes.chunks_exact(4) {
        *by_id.entry(u32::from_le_bytes([b[0], b[1], b[2], b[3]])).or_insert(0) += 1;
    }
    seg.names.iter().map(|(name, id)| (name.clone(), by_id.get(id).copied().unwrap_or(0))).collect()
}

impl Operator for ExecutorOp {
    fn on_start(&mut self, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if let Some(path) = &self.report_path {
            if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| failed(format!("creating {}: {e}", dir.display())))?;
            }
            let file =
                std::fs::File::create(path).map_err(|e| failed(format!("report_file {}: {e}", path.display())))?;
            self.report_file = Some(file);
        }
        self.run(Event::Start, ctx)
    }

    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            input::OUTCOME => {
                self.pending_outcome = Some(msg.decode()?);
                self.try_reply(ctx)
            }
            input::TASK => {
                self.task = Some(msg.decode()?);
                self.fresh.insert(input::TASK.into());
                self.try_reply(ctx)
            }
            input::GROUND_TRUTH => {
                self.truth = Some(msg.decode()?);
                self.fresh.insert(input::GROUND_TRUTH.into());
                self.try_reply(ctx)
            }
            input::OCCUPANCY => self.keep_frame::<OccupancyGrid>(input::OCCUPANCY, &msg, ctx),
            input::BASE_POSE => self.keep_frame::<Pose2>(input::BASE_POSE, &msg, ctx),
            input::CAMERA_INFO => self.keep_frame::<CameraInfo>(input::CAMERA_INFO, &msg, ctx),
            input::DEPTH => self.keep_frame::<DepthImage>(input::DEPTH, &msg, ctx),
            input::RGB => self.keep_frame::<Image>(input::RGB, &msg, ctx),
            input::SEGMENTATION => self.keep_frame::<Segmentation>(input::SEGMENTATION, &msg, ctx),
            input::PLAN => self.run(Event::Navigation(msg.decode()?), ctx),
            input::DIRECTION => {
                let d: DirectionDecision = msg.decode()?;
                ctx.send(&output::DIRECTION, &d)?;
                let key = self.step_key(d.step);
                // With an arrow the renderer answers with the Affordance RGB; without one it
                // draws nothing more, and the points may go at once.
                let no_arrow = d.skip_trial || d.arrow.is_none() || !self.await_direction;
                let flow = self.run(Event::Direction(d), ctx)?;
                if no_arrow {
                    self.release_points(key, ctx)?;
                } else {
                    self.awaiting_affordance_rgb = Some(key);
                }
                Ok(flow)
            }
            input::AFFORDANCE_POINT => {
                let p: PointChoice = msg.decode()?;
                if self.await_direction && !self.points_ready.contains(&self.step_key(p.step)) {
                    self.held_points.push(p);
                    return Ok(Flow::Continue);
                }
                ctx.send(&output::AFFORDANCE_POINT, &p)?;
                self.run(Event::Point(p), ctx)
            }
            input::CANDIDATE_RANKING => {
                let r: CandidateRanking = msg.decode()?;
                ctx.send(&output::RANKING, &r)?;
                Ok(Flow::Continue)
            }
            input::PLACEMENT => self.run(Event::Placement(msg.decode()?), ctx),
            input::VALIDATION => self.run(Event::Validation(msg.decode()?), ctx),
            input::DIRECTION_RGB | input::AFFORDANCE_RGB | input::OBSTACLE_MAP_PLUS | input::HEATMAP => {
                let what = msg.input.to_string();
                self.save_png(&what, &msg)?;
                if what == input::AFFORDANCE_RGB
                    && let Some(key) = self.awaiting_affordance_rgb.take()
                {
                    self.release_points(key, ctx)?;
                }
                Ok(Flow::Continue)
            }
            other => Err(failed(format!("{} has no input `{other}`", Self::NAME))),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dataflow_api::message::{Decode, Encode};
    use dataflow_api::messages::sensor::{ImageFormat, PixelEncoding};
    use dataflow_api::messages::sim::{StepTruth, TaskStep};
    use dataflow_api::messages::vlm::DirectionOutcome;
    use dataflow_api::operator::testing::{Captured, received};
    use dataflow_api::{KindInfo, OperatorDescriptor, PortSpec, Registry};

    fn feed_body(op: &mut ExecutorOp, out: &mut Captured, input: &str, kind: &KindInfo, body: &[u8]) -> Flow {
        let mut ctx = Context::new("executor", 1, out);
        op.on_input(received(input, kind, body), &mut ctx).unwrap()
    }

    fn feed<M: Encode>(op: &mut ExecutorOp, out: &mut Captured, input: &str, msg: &M) -> Flow {
        let body = msg.encode_body().unwrap().to_vec();
        feed_body(op, out, input, &M::KIND, &body)
    }

    fn sent(out: &Captured) -> Vec<&str> {
        out.sent.iter().map(|(o, _, _)| o.as_str()).collect()
    }

    /// One frame set, as the bridge publishes it after a command; the target has `pixels` px.
    fn frames(op: &mut ExecutorOp, out: &mut Captured, pixels: usize) {
        let grid = OccupancyGrid {
            width: 4,
            height: 4,
            resolution: 0.05,
            origin_x: 0.0,
            origin_y: 0.0,
            cells: vec![0; 16],
            heights: None,
        };
        feed(op, out, "occupancy", &grid);
        feed(op, out, "base_pose", &Pose2 { x: 0.0, y: 0.0, yaw: 0.0 });
        feed_body(op, out, "camera_info", &<CameraInfo as Message>::KIND, b"{}");
        feed(op, out, "depth", &DepthImage { width: 10, height: 10, data: vec![1.0; 100] });
        feed(op, out, "rgb", &Image { width: 10, height: 10, encoding: PixelEncoding::Rgb8, data: vec![0; 300] });
        let ids = (0..100).map(|i| if i < pixels { 7 } else { 0 }).collect();
        // Every object of the tests' tasks is the same segment.
        let names = ["cabinet", "mug", "shelf"].map(|n| (n.to_string(), 7)).into();
        feed(op, out, "segmentation", &Segmentation { width: 10, height: 10, ids, names });
    }

    fn op_config() -> ExecutorConfig {
        let episodes = vec![Episode { task: "open_cabinet".into(), trial: 0 }];
        ExecutorConfig {
            episodes,
            output_dir: None,
            min_target_pixels: 5,
            navigation_retries: 1,
            trigger_delay_ms: 0,
            ..ExecutorConfig::default()
        }
    }

    fn op() -> ExecutorOp {
        ExecutorOp::new(op_config()).unwrap()
    }

    fn task() -> Task {
        Task {
            task: "open_cabinet".into(),
            trial: 0,
            seed: 1,
            instruction: "open the cabinet".into(),
            steps: vec![TaskStep { object: "cabinet".into(), sub_instruction: "open it".into(), position: [1.0, 2.0] }],
        }
    }

    fn truth() -> GroundTruth {
        let pose =
            dataflow_api::messages::sensor::Pose3 { translation: [1.0, 2.0, 0.8], rotation_xyzw: [0.0, 0.0, 0.0, 1.0] };
        let step = StepTruth {
            object: "cabinet".into(),
            part: "handle".into(),
            primitive: "open_revolute".into(),
            approach_yaw: 0.0,
            affordance_point: [1.0, 2.0, 0.8],
            object_pose: pose,
            grasps: vec![pose],
            motion: vec![pose],
            free_axis_rotation: false,
            free_yaw: false,
            held: None,
            release: vec![],
            reference_base: None,
        };
        GroundTruth {
            task: "open_cabinet".into(),
            trial: 0,
            steps: vec![step],
            objects: vec![],
            judge: dataflow_api::messages::sim::JudgeSettings { contact_tolerance_m: 0.005, joint_step: 0.03 },
        }
    }

    fn outcome(id: u64, command: &str) -> Outcome {
        Outcome {
            request_id: id,
            command: command.into(),
            ok: true,
            success: None,
            failure: None,
            measured: BTreeMap::new(),
        }
    }

    #[test]
    fn a_reply_is_handled_once_all_its_frames_are_in_and_the_method_sees_only_the_gated_observation() {
        let (mut op, mut out) = (op(), Captured::default());
        op.on_start(&mut Context::new("executor", 1, &mut out)).unwrap();
        assert_eq!(sent(&out), ["sim_command"]);
        // The outcome overtakes its frames: nothing happens until the reply is complete.
        feed(&mut op, &mut out, "outcome", &outcome(1, "reset"));
        feed(&mut op, &mut out, "task", &task());
        frames(&mut op, &mut out, 50);
        assert_eq!(sent(&out).len(), 1, "waiting for the ground truth: {:?}", sent(&out));
        feed(&mut op, &mut out, "ground_truth", &truth());
        assert_eq!(sent(&out)[1..], ["nav_map", "nav_pose", "nav_target"]);
        let target: Points = Points::decode_body(&out.sent[3].2).unwrap();
        assert_eq!(target.points, vec![[1.0, 2.0, 0.0]]);
        // The reset's frames did not reach the method.
        assert!(!sent(&out).contains(&"segmentation"));

        let plan = reached_plan();
        feed(&mut op, &mut out, "plan", &plan);
        let cmds: Vec<SimCommand> = out.decoded("sim_command");
        assert!(matches!(cmds[1], SimCommand::MoveBase { request_id: 2, .. }));
        out.sent.clear();
        frames(&mut op, &mut out, 50);
        feed(&mut op, &mut out, "outcome", &outcome(2, "move_base"));
        // The observation after navigation goes to the method, its trigger last.
        assert_eq!(
            sent(&out),
            ["validator_map", "occupancy", "base_pose", "camera_info", "depth", "rgb", "segmentation", "object_center"]
        );

        // The point waits until the renderer has drawn the direction.
        out.sent.clear();
        let point = PointChoice {
            step: 0,
            index: Some(2),
            point_in_world: Some([1.0, 2.0, 0.8]),
            failure: None,
            simulated: true,
        };
        feed(&mut op, &mut out, "affordance_point", &point);
        let direction = DirectionDecision {
            step: 0,
            votes: vec![Some(3); 3],
            outcome: DirectionOutcome::Majority,
            arrow: Some(3),
            world_yaw: Some(0.0),
            skip_trial: false,
            simulated: true,
        };
        feed(&mut op, &mut out, "direction", &direction);
        assert_eq!(sent(&out), ["direction"]);
        let png = EncodedImage { format: ImageFormat::Png, data: b"\x89PNG\r\n\x1a\n".to_vec() };
        feed(&mut op, &mut out, "affordance_rgb", &png);
        assert_eq!(sent(&out), ["direction", "affordance_point"]);
        assert_eq!(out.decoded::<PointChoice>("affordance_point"), vec![point]);
    }

    /// Coarse navigation's answer to request 1: reached, goal (0.5, 1.0, 1.0 rad).
    fn reached_plan() -> NavigationPlan {
        use dataflow_api::messages::planning::{NavigationOutcome, PathPlanner, PlannedPath};
        NavigationPlan {
            request: 1,
            planner: PathPlanner::Astar,
            label: "coarse_navigation".into(),
            start: Some(Pose2 { x: 0.0, y: 0.0, yaw: 0.0 }),
            target: [1.0, 2.0],
            outcome: NavigationOutcome::Reached(PlannedPath {
                goal: Pose2 { x: 0.5, y: 1.0, yaw: 1.0 },
                waypoints: vec![],
                length_m: 1.0,
                effort: 1,
            }),
        }
    }

    #[test]
    fn a_target_out_of_view_fails_the_trial_without_running_the_method() {
        let report_file = std::env::temp_dir().join(format!("executor-reports-{}/r.jsonl", std::process::id()));
        let mut op = ExecutorOp::new(ExecutorConfig { report_file: Some(report_file.clone()), ..op_config() }).unwrap();
        let mut out = Captured::default();
        op.on_start(&mut Context::new("executor", 1, &mut out)).unwrap();
        feed(&mut op, &mut out, "task", &task());
        feed(&mut op, &mut out, "ground_truth", &truth());
        frames(&mut op, &mut out, 50);
        feed(&mut op, &mut out, "outcome", &outcome(1, "reset"));
        let plan = reached_plan();
        feed(&mut op, &mut out, "plan", &plan);
        out.sent.clear();
        frames(&mut op, &mut out, 2);
        feed(&mut op, &mut out, "outcome", &outcome(2, "move_base"));
        assert!(!sent(&out).contains(&"segmentation"), "{:?}", sent(&out));
        let reports: Vec<TrialReport> = out.decoded("report");
        assert!(
            reports[0].reason.contains("not in view after coarse navigation (2 px < 5 px)"),
            "{}",
            reports[0].reason
        );
        // The same report, as one JSON line of the report file, written as the trial ended.
        let lines: Vec<TrialReport> =
            std::fs::read_to_string(&report_file).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect();
        assert_eq!(lines, reports);
        // Then the shutdown; its outcome ends the node.
        assert!(matches!(out.decoded::<SimCommand>("sim_command")[..], [SimCommand::Shutdown { request_id: 3 }]));
        assert_eq!(feed(&mut op, &mut out, "outcome", &outcome(3, "shutdown")), Flow::Finish);
    }

    /// The request id of the last command sent to the bridge.
    fn last_command(out: &Captured) -> u64 {
        match out.decoded::<SimCommand>("sim_command").last() {
            Some(
                SimCommand::Reset { request_id, .. }
                | SimCommand::MoveBase { request_id, .. }
                | SimCommand::Execute { request_id, .. },
            ) => *request_id,
            other => panic!("no reset / move_base / execute sent: {other:?}"),
        }
    }

    /// Mug on shelf: pick the mug at (1, 2), place it on the shelf at (3, 2).
    fn pick_place() -> (Task, GroundTruth) {
        use dataflow_api::messages::sensor::Pose3;
        use dataflow_api::messages::sim::ObjectGeometry;
        let pose = Pose3 { translation: [1.0, 2.0, 0.8], rotation_xyzw: [0.0, 0.0, 0.0, 1.0] };
        let step = |object: &str, position| TaskStep {
            object: object.into(),
            sub_instruction: format!("the {object}"),
            position,
        };
        let task = Task {
            task: "mug_on_shelf".into(),
            trial: 0,
            seed: 1,
            instruction: "put the mug on the shelf".into(),
            steps: vec![step("mug", [1.0, 2.0]), step("shelf", [3.0, 2.0])],
        };
        let pick = StepTruth { object: "mug".into(), primitive: "pick".into(), ..truth().steps[0].clone() };
        let place = StepTruth {
            object: "shelf".into(),
            primitive: "place".into(),
            grasps: vec![],
            motion: vec![],
            free_yaw: true,
            held: Some("mug".into()),
            release: vec![pose, pose],
            ..pick.clone()
        };
        let mug = ObjectGeometry { name: "mug".into(), pose, movable: true, parts: vec![], articulation: None };
        (task, GroundTruth { task: "mug_on_shelf".into(), steps: vec![pick, place], objects: vec![mug], ..truth() })
    }

    /// Two steps through the operator's ports: each request goes out on `validator_request`
    /// after the step's `validator_map`; the result's trajectory goes to the bridge unchanged;
    /// the place step's request starts at the pick trajectory's last waypoint, holding what
    /// the pick's result said; a result of another request changes nothing.
    #[test]
    fn validation_requests_carry_the_arm_from_step_to_step() {
        use dataflow_api::messages::kinematics::HeldObject;
        use dataflow_api::messages::planning::{Placed, PlacementMethod, PlacementOutcome};
        use dataflow_api::messages::sim::{ArmTrajectory, ArmWaypoint};
        let config =
            ExecutorConfig { episodes: vec![Episode { task: "mug_on_shelf".into(), trial: 0 }], ..op_config() };
        let (mut op, mut out) = (ExecutorOp::new(config).unwrap(), Captured::default());
        let (task, truth) = pick_place();
        op.on_start(&mut Context::new("executor", 1, &mut out)).unwrap();
        feed(&mut op, &mut out, "task", &task);
        feed(&mut op, &mut out, "ground_truth", &truth);
        frames(&mut op, &mut out, 50);
        feed(&mut op, &mut out, "outcome", &outcome(1, "reset"));
        let held = HeldObject { object: "mug".into(), tool_from_object: truth.steps[0].object_pose };
        let here = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
        let mut requests = Vec::new();
        for (step, end) in [(0u32, 0.25), (1, 0.75)] {
            let target = task.steps[step as usize].position;
            feed(&mut op, &mut out, "plan", &NavigationPlan { target, ..reached_plan() });
            frames(&mut op, &mut out, 50);
            let id = last_command(&out);
            feed(&mut op, &mut out, "outcome", &outcome(id, "move_base"));
            let placed = Placed {
                pose: here,
                kept: vec![1],
                dropped: vec![],
                fallback: None,
                affordance_point_in_x_free: false,
            };
            let placement = BasePlacement {
                optimisation: 1,
                method: PlacementMethod::CoarseToFine,
                label: "ours".into(),
                affordance_point: None,
                rounds_done: 4,
                outcome: PlacementOutcome::Placed(placed),
            };
            feed(&mut op, &mut out, "placement", &placement);
            let id = last_command(&out);
            out.sent.clear();
            frames(&mut op, &mut out, 50);
            feed(&mut op, &mut out, "outcome", &outcome(id, "move_base"));
            let sent_now: Vec<&str> = sent(&out).into_iter().filter(|o| !input::SENSORS.contains(o)).collect();
            assert_eq!(sent_now, ["validator_request"]);
            let request: ValidationRequest = out.decoded("validator_request").remove(0);
            assert_eq!(
                (request.step_index, &request.step, &request.objects, request.base_pose),
                (step, &truth.steps[step as usize], &truth.objects, here)
            );
            let waypoint = |p: f64| ArmWaypoint { positions: vec![p; 3], gripper: None, attach: None, detach: false };
            let trajectory = ArmTrajectory {
                joint_names: vec!["torso".into(), "a1".into(), "a2".into()],
                waypoints: vec![waypoint(0.1), waypoint(end)],
            };
            let result = ValidationResult {
                request: request.request,
                base_pose: here,
                step,
                ok: true,
                trajectory: Some(trajectory.clone()),
                grasp_index: (step == 0).then_some(0),
                yaw_offset_rad: 0.0,
                held_after: (step == 0).then(|| held.clone()),
                failure: None,
                checked_configurations: 4,
            };
            out.sent.clear();
            feed(&mut op, &mut out, "validation", &ValidationResult { request: request.request + 1, ..result.clone() });
            assert!(out.sent.is_empty(), "a stale result is ignored: {:?}", sent(&out));
            feed(&mut op, &mut out, "validation", &result);
            assert!(
                matches!(&out.decoded::<SimCommand>("sim_command")[..], [SimCommand::Execute { step: s, trajectory: t, .. }] if *s == step && *t == trajectory)
            );
            requests.push(request);
            frames(&mut op, &mut out, 50);
            let id = last_command(&out);
            feed(&mut op, &mut out, "outcome", &Outcome { success: Some(true), ..outcome(id, "execute") });
        }
        assert_eq!((&requests[0].start_configuration, &requests[0].held), (&None, &None));
        assert_eq!((&requests[1].start_configuration, &requests[1].held), (&Some(vec![0.25; 3]), &Some(held)));
        let reports: Vec<TrialReport> = out.decoded("report");
        assert!(reports[0].success, "{}", reports[0].line);
    }

    #[test]
    fn config_is_typed_and_has_the_paper_defaults() {
        let d = OperatorDescriptor::of::<ExecutorOp>();
        assert!((d.build)(&serde_json::Value::Null).is_ok());
        for unknown in
            [serde_json::json!({"episodez": []}), serde_json::json!({"episodes": [{"task": "a", "trail": 0}]})]
        {
            let e = (d.ports)(&unknown).unwrap_err();
            assert!(e.message.starts_with("unknown field"), "unknown keys are errors: {e}");
        }
        assert_eq!(ExecutorConfig::default().episodes.len(), 5);
        // No `config:` (null) and an empty mapping both mean the defaults.
        for missing in [serde_json::Value::Null, serde_json::json!({})] {
            let c: ExecutorConfig = dataflow_api::operator::validated_config(&missing).unwrap();
            assert_eq!(c, ExecutorConfig::default(), "{missing}");
        }
        let mut registry = Registry::new();
        crate::register(&mut registry);
        assert_eq!(registry.names().collect::<Vec<_>>(), ["episode-executor"]);
    }

    /// The ports as the operator declared them before its outputs were typed constants, spelt
    /// out port by port: graphs and recordings name these.
    fn ports_as_declared_before() -> Ports {
        use dataflow_api::messages::sensor::{DEPTH, ENCODED_IMAGE, IMAGE, OCCUPANCY_GRID, POINTS, SEGMENTATION};
        let sensors = [
            PortSpec::new("occupancy", &OCCUPANCY_GRID),
            PortSpec::new("base_pose", &<Pose2 as Message>::KIND),
            PortSpec::new("camera_info", &<CameraInfo as Message>::KIND),
            PortSpec::new("depth", &DEPTH),
            PortSpec::new("rgb", &IMAGE),
            PortSpec::new("segmentation", &SEGMENTATION),
        ];
        let mut inputs = vec![
            PortSpec::new("outcome", &<Outcome as Message>::KIND),
            PortSpec::new("task", &<Task as Message>::KIND),
            PortSpec::new("ground_truth", &<GroundTruth as Message>::KIND),
        ];
        inputs.extend(sensors.clone());
        inputs.extend([
            PortSpec::new("plan", &<NavigationPlan as Message>::KIND),
            PortSpec::new("direction", &<DirectionDecision as Message>::KIND),
            PortSpec::new("affordance_point", &<PointChoice as Message>::KIND),
            PortSpec::new("candidate_ranking", &<CandidateRanking as Message>::KIND),
            PortSpec::new("placement", &<BasePlacement as Message>::KIND),
            PortSpec::new("validation", &<ValidationResult as Message>::KIND),
            PortSpec::new("direction_rgb", &ENCODED_IMAGE),
            PortSpec::new("affordance_rgb", &ENCODED_IMAGE),
            PortSpec::new("obstacle_map_plus", &ENCODED_IMAGE),
            PortSpec::new("heatmap", &ENCODED_IMAGE),
        ]);
        let mut outputs = vec![PortSpec::new("sim_command", &<SimCommand as Message>::KIND)];
        outputs.extend(sensors);
        outputs.extend([
            PortSpec::new("nav_map", &OCCUPANCY_GRID),
            PortSpec::new("nav_pose", &<Pose2 as Message>::KIND),
            PortSpec::new("nav_target", &POINTS),
            PortSpec::new("object_center", &POINTS),
            PortSpec::new("validator_map", &OCCUPANCY_GRID),
            PortSpec::new("validator_request", &<ValidationRequest as Message>::KIND),
            PortSpec::new("direction", &<DirectionDecision as Message>::KIND),
            PortSpec::new("affordance_point", &<PointChoice as Message>::KIND),
            PortSpec::new("ranking", &<CandidateRanking as Message>::KIND),
            PortSpec::new("report", &<TrialReport as Message>::KIND),
        ]);
        Ports { inputs, outputs }
    }

    #[test]
    fn the_ports_are_those_declared_before_for_any_valid_config() {
        let ports = OperatorDescriptor::of::<ExecutorOp>().ports;
        let other = serde_json::json!({
            "episodes": [{"task": "throw_can", "trial": 3}],
            "output_dir": null,
            "coarse_navigation": false,
            "await_direction": false,
        });
        let required = |p: &Ports| p.inputs.iter().filter(|i| !i.optional).map(|i| i.name.clone()).collect::<Vec<_>>();
        let all_required = |mut p: Ports| {
            p.inputs.iter_mut().for_each(|i| i.optional = false);
            p
        };
        for config in [serde_json::Value::Null, serde_json::json!({}), other.clone()] {
            assert_eq!(all_required(ports(&config).unwrap()), ports_as_declared_before(), "{config}");
        }
        // What `check` requires: the bridge's outputs, placement and validation; the plan with
        // coarse navigation; the direction and the point when the point waits for it.
        let sensors_and_method = ["outcome", "task", "ground_truth", "occupancy", "base_pose", "camera_info", "depth"];
        let defaults = required(&ports(&serde_json::Value::Null).unwrap());
        assert_eq!(&defaults[..7], sensors_and_method);
        assert_eq!(
            &defaults[7..],
            ["rgb", "segmentation", "plan", "direction", "affordance_point", "placement", "validation"]
        );
        assert_eq!(&required(&ports(&other).unwrap())[7..], ["rgb", "segmentation", "placement", "validation"]);
        // A gated sensor goes out as it came in: same name, same kind, in forwarding order.
        let declared = ports(&serde_json::Value::Null).unwrap();
        let names = |specs: &[PortSpec]| specs.iter().map(|p| p.name.clone()).collect::<Vec<_>>();
        assert_eq!(names(&declared.inputs[3..9]), input::SENSORS);
        assert_eq!(declared.inputs[3..9], declared.outputs[1..7]);
    }

    /// Every config error `dataflow check` can report, at its path; `build` refuses the same.
    #[test]
    fn config_errors_name_the_offending_field() {
        let cases = [
            (serde_json::json!({"episodes": []}), "episodes", "is empty"),
            (serde_json::json!({"episodes": [{"task": "", "trial": 0}]}), "episodes[0].task", "task name is empty"),
            (
                serde_json::json!({"episodes": [{"task": "move_pot", "trial": 0}, {"task": "", "trial": 1}]}),
                "episodes[1].task",
                "task name is empty",
            ),
            (serde_json::json!({"min_target_pixels": -1}), "min_target_pixels", "invalid value"),
        ];
        let d = OperatorDescriptor::of::<ExecutorOp>();
        for (config, path, message) in cases {
            let e = (d.ports)(&config).unwrap_err();
            assert_eq!(e.path, path, "{config}: {e}");
            assert!(e.message.contains(message), "{config}: {e}");
            assert_eq!((d.build)(&config).err(), Some(e), "{config}");
        }
    }
}
