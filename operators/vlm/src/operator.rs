//! Operator `vlm-ranker`: a thin wrapper that joins requests with their images, asks the
//! backend (concurrently where [`crate::decision`] says), and publishes every query, answer and
//! result. The ports are documented in the crate docs.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;
use std::sync::Arc;

use dataflow_api::messages::planning::{CandidateRanking, CandidateSet, PromptImages};
use dataflow_api::messages::sensor::{CameraInfo, EncodedImage, ImageFormat};
use dataflow_api::messages::sim::{GroundTruth, StepTruth, Task};
use dataflow_api::messages::vlm::{
    CandidatePoint, DecisionSummary, DirectionDecision, DirectionOutcome, DirectionRequest, ImageRole, InstructionStep,
    ParsedInstruction, PointChoice, PointRequest, Ranking, RankingRequest, VlmAnswer, VlmQuery,
};
use dataflow_api::{
    BuiltinOperator, ConfigError, Context, Flow, Operator, OperatorError, Output, Ports, Received, Validate,
};
use serde::{Deserialize, Serialize};

use crate::backend::openai::{OpenAiClient, OpenAiConfig};
use crate::backend::replay::ReplayVlm;
use crate::backend::simulated::{SimulatedVlm, SimulatedVlmParams};
use crate::backend::{VlmBackend, VlmError};
use crate::decision::{self, Asked, StepContext};
use crate::instruction::{self, InstructionParser};
use crate::prompts::Templates;
use crate::vote;

/// Which VLM answers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BackendKind {
    /// The simulated VLM (noise model over ground truth); needs the `ground_truth` input.
    #[default]
    Simulated,
    /// An OpenAI-compatible server (`openai:` settings).
    Openai,
    /// Answers from a recording (`replay.recording`) or an answer cache (`replay.cache`).
    Replay,
}

/// Settings of the `replay` backend: one of the two.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// A recording (MCAP) whose `VlmQuery` / `VlmAnswer` messages answer, matched by query.
    pub recording: Option<PathBuf>,
    /// An answer cache (`cache:` of an earlier run, [`crate::backend::cache`]); the requests
    /// are keyed with the `openai:` settings, as when it was written.
    pub cache: Option<PathBuf>,
}

/// Which message asks for a ranking (the sampler's `RankingKind` is what it reads the answer
/// from; the ranker sends `Ranking` for either request).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RankingRequestKind {
    /// The sampler's `CandidateSet` on input `candidate_set`, answered with a
    /// `CandidateRanking` on output `candidate_ranking` (and a `Ranking` on `ranking`). The
    /// step is the one of the latest direction / point request.
    #[default]
    CandidateSet,
    /// Our `RankingRequest` on input `ranking_request` (it names its step), answered on `ranking`.
    RankingRequest,
}

/// Which queries the node serves (a baseline graph may use only some).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct QuerySet {
    pub direction: bool,
    pub affordance_point: bool,
    pub ranking: bool,
}

impl Default for QuerySet {
    fn default() -> Self {
        QuerySet { direction: true, affordance_point: true, ranking: true }
    }
}

/// Config of `vlm-ranker` (`config:` in YAML). Defaults: the paper's method with the simulated
/// VLM and the scene's own instruction decomposition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VlmRankerConfig {
    pub backend: BackendKind,
    /// Noise model of the simulated VLM (its defaults are documented on the type).
    pub simulated: SimulatedVlmParams,
    /// Server, model and request settings of the `openai` backend (also used by the
    /// `openai` instruction parser).
    pub openai: OpenAiConfig,
    pub replay: ReplayConfig,
    /// With backend `openai`: an answer cache file (JSON lines; created if missing) keyed by the
    /// exact request: a request answered before is not sent again. Never holds the API key.
    pub cache: Option<PathBuf>,
    pub instruction_parser: InstructionParser,
    /// Direction votes per step (the paper: 3, majority vote).
    pub direction_votes: u32,
    pub queries: QuerySet,
    pub ranking_input: RankingRequestKind,
    /// Images of a ranking query, in the order they are shown. The method (and PIVOT(M+,
    /// I_aff)): `[affordance_rgb, obstacle_map_plus]`; PIVOT(I) / no projection: `[plain_rgb]`.
    pub ranking_images: Vec<ImageRole>,
    /// Ask the affordance-point query at the same time as the direction votes (waits until both
    /// requests are in). Only takes effect when both queries are enabled.
    pub concurrent_direction_and_point: bool,
    /// A directory with replacement prompt templates (the five file names of `prompts/`).
    pub prompt_dir: Option<PathBuf>,
}

impl Default for VlmRankerConfig {
    fn default() -> Self {
        VlmRankerConfig {
            backend: BackendKind::Simulated,
            simulated: SimulatedVlmParams::default(),
            openai: OpenAiConfig::default(),
            replay: ReplayConfig::default(),
            cache: None,
            instruction_parser: InstructionParser::Scene,
            direction_votes: 3,
            queries: QuerySet::default(),
            ranking_input: RankingRequestKind::CandidateSet,
            ranking_images: vec![ImageRole::AffordanceRgb, ImageRole::ObstacleMapPlus],
            concurrent_direction_and_point: true,
            prompt_dir: None,
        }
    }
}

/// Input ports; which of them a node has depends on its config (see the crate docs).
pub mod input {
    pub const TASK: &str = "task";
    /// Read by the simulated backend only; the others drop its frames unread.
    pub const GROUND_TRUTH: &str = "ground_truth";
    pub const DIRECTION_REQUEST: &str = "direction_request";
    /// The 12-arrow image (PNG), one per direction request.
    pub const DIRECTION_IMAGE: &str = "direction_image";
    pub const POINT_REQUEST: &str = "point_request";
    /// The annotated keypoint image (PNG), one per point request.
    pub const KEYPOINT_IMAGE: &str = "keypoint_image";
    /// Our RankingRequest (`ranking_input: ranking_request`).
    pub const RANKING_REQUEST: &str = "ranking_request";
    /// The sampler's CandidateSet (`ranking_input: candidate_set`).
    pub const CANDIDATE_SET: &str = "candidate_set";
    /// Tells which candidates of a CandidateSet project into the plain RGB image.
    pub const CAMERA_INFO: &str = "camera_info";
    /// Ranking images (PNG), one port per [`ImageRole`](super::ImageRole) in `ranking_images`.
    pub const AFFORDANCE_RGB: &str = "affordance_rgb";
    pub const OBSTACLE_MAP: &str = "obstacle_map";
    pub const RANKING_RGB: &str = "ranking_rgb";
}

/// Output ports.
pub mod output {
    use super::{
        CandidateRanking, DecisionSummary, DirectionDecision, Output, ParsedInstruction, PointChoice, Ranking,
        VlmAnswer, VlmQuery,
    };

    /// The task's ordered (object, sub-instruction) steps.
    pub const STEPS: Output<ParsedInstruction> = Output::new("steps");
    /// Every query, with its prompt and images (for the recording).
    pub const QUERIES: Output<VlmQuery> = Output::new("queries");
    /// Every answer (each direction vote separately), failures included.
    pub const ANSWERS: Output<VlmAnswer> = Output::new("answers");
    pub const DIRECTION: Output<DirectionDecision> = Output::new("direction");
    pub const AFFORDANCE_POINT: Output<PointChoice> = Output::new("affordance_point");
    pub const RANKING: Output<Ranking> = Output::new("ranking");
    /// The answer to a CandidateSet, for the sampler.
    pub const CANDIDATE_RANKING: Output<CandidateRanking> = Output::new("candidate_ranking");
    /// One summary per step, after its final round or when it is skipped.
    pub const DECISIONS: Output<DecisionSummary> = Output::new("decisions");
}

/// The input port that carries ranking images of `role`; `None` for a role that is no
/// ranking image.
fn ranking_image_port(role: ImageRole) -> Option<&'static str> {
    match role {
        ImageRole::AffordanceRgb => Some(input::AFFORDANCE_RGB),
        ImageRole::ObstacleMapPlus => Some(input::OBSTACLE_MAP),
        ImageRole::PlainRgb => Some(input::RANKING_RGB),
        _ => None,
    }
}

impl VlmRankerConfig {
    /// Every rule but those of the settings that build the backend (`openai` for backend
    /// `openai`, `replay.recording`): what a ranker given its backend needs.
    fn validate_given_a_backend(&self) -> Result<(), ConfigError> {
        self.simulated.validate().map_err(|e| e.within("simulated"))?;
        if self.instruction_parser == InstructionParser::Openai {
            self.openai.validate().map_err(|e| e.within("openai"))?;
        }
        if self.direction_votes == 0 {
            return Err(ConfigError::at("direction_votes", "must be >= 1, got 0"));
        }
        if self.queries.ranking {
            if self.ranking_images.is_empty() {
                return Err(ConfigError::at("ranking_images", "is empty; a ranking query shows at least one image"));
            }
            for (i, role) in self.ranking_images.iter().enumerate() {
                if ranking_image_port(*role).is_none() {
                    return Err(ConfigError::at(
                        format!("ranking_images[{i}]"),
                        format!("{role:?} is not a ranking image (use affordance_rgb, obstacle_map_plus, plain_rgb)"),
                    ));
                }
                if self.ranking_images[..i].contains(role) {
                    return Err(ConfigError::at(format!("ranking_images[{i}]"), format!("names {role:?} twice")));
                }
            }
        }
        if !(self.queries.direction || self.queries.affordance_point || self.queries.ranking) {
            return Err(ConfigError::at("queries", "enables no query"));
        }
        Ok(())
    }
}

impl Validate for VlmRankerConfig {
    /// The `openai` settings are checked only where they are used (backend or instruction
    /// parser `openai`), so that a graph can carry them unused with another backend. The API
    /// key is the environment's, not the config's: it is read when the node starts.
    fn validate(&self) -> Result<(), ConfigError> {
        self.validate_given_a_backend()?;
        match self.backend {
            BackendKind::Openai => self.openai.validate().map_err(|e| e.within("openai")),
            BackendKind::Replay => match (&self.replay.recording, &self.replay.cache) {
                (None, None) => Err(ConfigError::at(
                    "replay.recording",
                    "backend `replay` needs a recording (`replay.recording`) or an answer cache (`replay.cache`) to answer from",
                )),
                (Some(_), Some(_)) => {
                    Err(ConfigError::at("replay.cache", "give a recording or an answer cache, not both"))
                }
                _ => Ok(()),
            },
            BackendKind::Simulated if self.cache.is_some() => Err(ConfigError::at(
                "cache",
                "the answer cache is for backend `openai` (the simulated VLM costs nothing)",
            )),
            BackendKind::Simulated => Ok(()),
        }
    }
}

/// Builds the configured backend. `seed` seeds the simulated VLM (the node seed).
pub fn build_backend(config: &VlmRankerConfig, seed: u64) -> Result<Arc<dyn VlmBackend>, VlmError> {
    Ok(match config.backend {
        BackendKind::Simulated => Arc::new(SimulatedVlm::new(config.simulated.clone(), seed)?),
        BackendKind::Openai => {
            let client: Arc<dyn VlmBackend> = Arc::new(OpenAiClient::new(config.openai.clone())?);
            match &config.cache {
                Some(path) => Arc::new(crate::backend::cache::CachedVlm::new(
                    path,
                    client,
                    config.openai.model.clone(),
                    config.openai.request_parameters(),
                )?),
                None => client,
            }
        }
        BackendKind::Replay => match (&config.replay.recording, &config.replay.cache) {
            (_, Some(cache)) => Arc::new(crate::backend::cache::CachedVlm::replay(
                cache,
                config.openai.model.clone(),
                config.openai.request_parameters(),
            )?),
            (Some(path), None) => {
                let messages =
                    dataflow_recording::read_messages(path).map_err(|e| VlmError::ReplayRecording(e.to_string()))?;
                let frames = messages.iter().filter_map(|m| m.kind_id.map(|k| (k, m.body.as_slice())));
                Arc::new(ReplayVlm::from_frames(frames)?)
            }
            (None, None) => {
                return Err(VlmError::Config("backend `replay` needs `replay.recording` or `replay.cache`".into()));
            }
        },
    })
}

/// What the node has decided so far for one step.
#[derive(Debug, Default)]
struct StepState {
    direction: Option<DirectionDecision>,
    point: Option<PointChoice>,
    rankings: Vec<Ranking>,
    calls_total: u32,
    calls_on_critical_path: u32,
    skipped: Option<String>,
    last_round: Option<u32>,
    /// The backend named by the answers (a replay reproduces the recorded name).
    answered_by: Option<String>,
    simulated: Option<bool>,
}

/// A ranking to ask, from either request message.
#[derive(Debug, Clone)]
struct PendingRanking {
    step: u32,
    round: u32,
    final_round: bool,
    k: u32,
    candidates: Vec<CandidatePoint>,
    /// The sampler's optimisation id, when the request was a CandidateSet.
    optimisation: Option<u64>,
    /// CandidateSet only: whether the candidates' RGB visibility still needs the camera.
    needs_camera: bool,
}

impl From<RankingRequest> for PendingRanking {
    fn from(r: RankingRequest) -> Self {
        PendingRanking {
            step: r.step,
            round: r.round,
            final_round: r.final_round,
            k: r.k,
            candidates: r.candidates,
            optimisation: None,
            needs_camera: false,
        }
    }
}

/// Whether a floor point (world x, y, z = 0) projects inside the camera image. Occlusion is
/// not checked: the point is drawn on the image if it falls inside it.
fn floor_point_in_image(camera: &CameraInfo, x: f64, y: f64) -> bool {
    let camera_from_world = camera.world_from_camera().inverse();
    camera.project(camera_from_world.transform_point([x, y, 0.0])).is_some_and(|uv| camera.in_image(uv))
}

/// The `vlm-ranker` operator.
pub struct VlmRanker {
    config: VlmRankerConfig,
    templates: Templates,
    /// Built in `on_start` (the simulated VLM needs the node seed) unless given.
    backend: Option<Arc<dyn VlmBackend>>,
    llm: Option<Arc<dyn VlmBackend>>,
    task: Option<Task>,
    steps: Vec<InstructionStep>,
    truth: Option<GroundTruth>,
    direction_requests: VecDeque<DirectionRequest>,
    direction_images: VecDeque<Vec<u8>>,
    point_requests: VecDeque<PointRequest>,
    keypoint_images: VecDeque<Vec<u8>>,
    ranking_requests: VecDeque<PendingRanking>,
    camera: Option<CameraInfo>,
    /// The step of the latest direction / point request (the step a CandidateSet is for).
    current_step: u32,
    /// Queued ranking images per port name.
    ranking_images: BTreeMap<&'static str, VecDeque<Vec<u8>>>,
    /// The Affordance RGB in use for the current optimisation, and whether no ranking has
    /// used it yet (a new optimisation needs one that is fresh).
    current_affordance_rgb: Option<Vec<u8>>,
    affordance_rgb_fresh: bool,
    states: BTreeMap<u32, StepState>,
    /// Directions and points already decided in this trial, by step: a repeated request for a
    /// decided step (a re-rendered footprint) gets the same decision again, not a new query
    /// with a colliding id.
    decided_directions: BTreeMap<u32, DirectionDecision>,
    decided_points: BTreeMap<u32, PointChoice>,
    /// Every log line (also written to stderr), for tests.
    pub log_lines: Vec<String>,
}

impl std::fmt::Debug for VlmRanker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VlmRanker").field("backend", &self.config.backend).finish_non_exhaustive()
    }
}

fn png_of(img: EncodedImage, input: &str) -> Result<Vec<u8>, OperatorError> {
    if img.format != ImageFormat::Png {
        return Err(OperatorError::failed(format!(
            "input `{input}`: the VLM takes PNG images, got {}",
            img.format.name()
        )));
    }
    Ok(img.data)
}

fn failed(e: VlmError) -> OperatorError {
    OperatorError::failed(e.to_string())
}

impl VlmRanker {
    /// A ranker with a given backend (replay from a recording the runtime has opened, tests):
    /// the config's settings for building one (`openai` for backend `openai`,
    /// `replay.recording`) are not used, so not required.
    pub fn with_backend(config: VlmRankerConfig, backend: Arc<dyn VlmBackend>) -> Result<Self, ConfigError> {
        config.validate_given_a_backend()?;
        let mut r = Self::from_valid(config)?;
        r.backend = Some(backend);
        Ok(r)
    }

    /// The ranker of a config whose rules hold (all but the backend's own, when the backend is
    /// given); fails only on what it reads (`prompt_dir`).
    fn from_valid(config: VlmRankerConfig) -> Result<Self, ConfigError> {
        let templates = match &config.prompt_dir {
            Some(dir) => Templates::from_dir(dir).map_err(|e| ConfigError::at("prompt_dir", e.to_string()))?,
            None => Templates::default(),
        };
        let ranking_images = config
            .ranking_images
            .iter()
            .map(|r| (ranking_image_port(*r).expect("validated"), VecDeque::new()))
            .collect();
        Ok(VlmRanker {
            config,
            templates,
            backend: None,
            llm: None,
            task: None,
            steps: vec![],
            truth: None,
            direction_requests: VecDeque::new(),
            direction_images: VecDeque::new(),
            point_requests: VecDeque::new(),
            keypoint_images: VecDeque::new(),
            ranking_requests: VecDeque::new(),
            camera: None,
            current_step: 0,
            ranking_images,
            current_affordance_rgb: None,
            affordance_rgb_fresh: false,
            states: BTreeMap::new(),
            decided_directions: BTreeMap::new(),
            decided_points: BTreeMap::new(),
            log_lines: vec![],
        })
    }

    fn log(&mut self, line: String) {
        eprintln!("[vlm-ranker] {line}");
        self.log_lines.push(line);
    }

    fn backend(&self) -> Result<Arc<dyn VlmBackend>, OperatorError> {
        self.backend.clone().ok_or_else(|| OperatorError::failed("vlm-ranker: backend not started"))
    }

    fn step_context(&self, step: u32) -> Option<StepContext> {
        let task = self.task.as_ref()?;
        let s = self.steps.get(step as usize)?;
        Some(StepContext {
            task: task.task.clone(),
            trial: task.trial,
            step,
            object: s.object.clone(),
            sub_instruction: s.sub_instruction.clone(),
        })
    }

    /// The step's ground truth, if it belongs to the current trial.
    fn step_truth(&self, step: u32) -> Option<StepTruth> {
        let (task, truth) = (self.task.as_ref()?, self.truth.as_ref()?);
        if truth.task != task.task || truth.trial != task.trial {
            return None;
        }
        truth.steps.get(step as usize).cloned()
    }

    /// Whether a step's queries can be asked now: the task is known (and for the simulated
    /// backend, the truth of the trial). Requests for an unknown step are an error.
    fn step_ready(&self, step: u32) -> Result<bool, OperatorError> {
        let Some(task) = &self.task else { return Ok(false) };
        if step as usize >= self.steps.len() {
            return Err(OperatorError::failed(format!(
                "request for step {step}, but task `{}` has {} steps",
                task.task,
                self.steps.len()
            )));
        }
        let needs_truth = self.backend.as_ref().is_some_and(|b| b.name() == "simulated");
        Ok(!needs_truth || self.step_truth(step).is_some())
    }

    fn publish(&mut self, asked: &Asked, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        if asked.query.id.kind != dataflow_api::messages::vlm::QueryKind::Instruction {
            let state = self.states.entry(asked.query.id.step).or_default();
            state.answered_by = Some(asked.answer.backend.clone());
            state.simulated = Some(asked.answer.simulated);
        }
        ctx.send(&output::QUERIES, &asked.query)?;
        ctx.send(&output::ANSWERS, &asked.answer)?;
        if let Some(f) = &asked.failure {
            self.log(format!("query {} failed: {}", asked.query.id, f.error));
        }
        Ok(())
    }

    fn on_task(&mut self, task: Task, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let pending = self.direction_requests.len() + self.point_requests.len() + self.ranking_requests.len();
        if pending > 0 {
            self.log(format!(
                "new task `{}` trial {}: dropping {pending} unanswered requests of the previous one",
                task.task, task.trial
            ));
        }
        self.direction_requests.clear();
        self.direction_images.clear();
        self.point_requests.clear();
        self.keypoint_images.clear();
        self.ranking_requests.clear();
        self.ranking_images.values_mut().for_each(VecDeque::clear);
        self.current_affordance_rgb = None;
        self.affordance_rgb_fresh = false;
        self.current_step = 0;
        self.states.clear();
        self.decided_directions.clear();
        self.decided_points.clear();
        let parsed = match self.config.instruction_parser {
            InstructionParser::Scene => instruction::parse_scene(&task).map_err(failed)?,
            InstructionParser::Openai => {
                let llm =
                    self.llm.clone().ok_or_else(|| OperatorError::failed("vlm-ranker: instruction LLM not started"))?;
                let (asked, parsed) =
                    instruction::parse_with_llm(llm.as_ref(), &task, &self.templates).map_err(failed)?;
                self.publish(&asked, ctx)?;
                parsed
            }
        };
        self.steps = parsed.steps.clone();
        ctx.send(&output::STEPS, &parsed)?;
        self.task = Some(task);
        Ok(())
    }

    /// Asks whatever has become answerable.
    fn pump(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        loop {
            let progressed = self.pump_direction_and_point(ctx)? | self.pump_ranking(ctx)?;
            if !progressed {
                return Ok(());
            }
        }
    }

    /// Answers repeated requests for already decided steps from the earlier decision.
    fn answer_repeats(&mut self, ctx: &mut Context<'_>) -> Result<bool, OperatorError> {
        let mut progressed = false;
        while let (Some(r), false) = (self.direction_requests.front(), self.direction_images.is_empty()) {
            let Some(d) = self.decided_directions.get(&r.step).cloned() else { break };
            self.direction_requests.pop_front();
            self.direction_images.pop_front();
            self.log(format!("direction of step {} was already decided; sent the same decision again", d.step));
            ctx.send(&output::DIRECTION, &d)?;
            progressed = true;
        }
        while let (Some(r), false) = (self.point_requests.front(), self.keypoint_images.is_empty()) {
            let Some(p) = self.decided_points.get(&r.step).cloned() else { break };
            self.point_requests.pop_front();
            self.keypoint_images.pop_front();
            self.log(format!("affordance point of step {} was already decided; sent the same choice again", p.step));
            ctx.send(&output::AFFORDANCE_POINT, &p)?;
            progressed = true;
        }
        Ok(progressed)
    }

    fn pump_direction_and_point(&mut self, ctx: &mut Context<'_>) -> Result<bool, OperatorError> {
        if self.answer_repeats(ctx)? {
            return Ok(true);
        }
        let dir_ready = match (self.direction_requests.front(), self.direction_images.is_empty()) {
            (Some(r), false) => self.step_ready(r.step)?,
            _ => false,
        };
        let point_ready = match (self.point_requests.front(), self.keypoint_images.is_empty()) {
            (Some(r), false) => self.step_ready(r.step)?,
            _ => false,
        };
        let together = self.config.concurrent_direction_and_point
            && self.config.queries.direction
            && self.config.queries.affordance_point;
        let (take_dir, take_point) =
            if together { (dir_ready && point_ready, dir_ready && point_ready) } else { (dir_ready, point_ready) };
        if !take_dir && !take_point {
            return Ok(false);
        }
        let backend = self.backend()?;
        let mut queries = Vec::new();
        let mut dir_step = None;
        let mut point_req = None;
        if take_dir {
            let req = self.direction_requests.pop_front().expect("ready");
            let png = self.direction_images.pop_front().expect("ready");
            let sc = self.step_context(req.step).expect("step checked");
            // One query, base64-encoded once, asked as each vote.
            let first = decision::direction_query(&sc, 1, &req.arrows, &png, &self.templates).map_err(failed)?;
            for vote in 2..=self.config.direction_votes {
                let mut q = first.clone();
                q.id.vote = vote;
                queries.push(q);
            }
            queries.insert(0, first);
            dir_step = Some((req.step, req.arrows));
        }
        if take_point {
            let req = self.point_requests.pop_front().expect("ready");
            let png = self.keypoint_images.pop_front().expect("ready");
            let sc = self.step_context(req.step).expect("step checked");
            queries.push(decision::point_query(&sc, &req.keypoints, &png, &self.templates).map_err(failed)?);
            point_req = Some(req);
        }
        // One truth per step; the direction and point requests may be for different steps.
        let dir_truth = dir_step.as_ref().and_then(|(s, _)| self.step_truth(*s));
        let point_truth = point_req.as_ref().and_then(|r| self.step_truth(r.step));
        let asked = if dir_step.is_some()
            && point_req.is_some()
            && dir_step.as_ref().map(|d| d.0) != point_req.as_ref().map(|p| p.step)
        {
            // Different steps: still concurrent, each with its own truth.
            let point_q = queries.pop().expect("point query");
            let (dir_asked, point_asked) = std::thread::scope(|s| {
                let b = backend.as_ref();
                let pt = point_truth.as_ref();
                let h = s.spawn(move || decision::ask(b, point_q, pt));
                let d = decision::ask_concurrently(b, queries, dir_truth.as_ref());
                (d, h.join().unwrap_or_else(|e| std::panic::resume_unwind(e)))
            });
            let mut all = dir_asked;
            all.push(point_asked);
            all
        } else {
            let truth = dir_truth.or(point_truth);
            decision::ask_concurrently(backend.as_ref(), queries, truth.as_ref())
        };
        let critical = decision::critical_attempts(&asked);
        let mut batch_calls: BTreeMap<u32, u32> = BTreeMap::new();
        for a in &asked {
            *batch_calls.entry(a.query.id.step).or_default() += a.attempts();
        }
        for a in &asked {
            self.publish(a, ctx)?;
        }
        let simulated = asked.iter().any(|a| a.answer.simulated);
        let mut asked = asked.into_iter();
        let mut steps_touched = Vec::new();
        if let Some((step, arrows)) = dir_step {
            let votes: Vec<Asked> = asked.by_ref().take(self.config.direction_votes as usize).collect();
            let vote_values: Vec<Option<i32>> = votes.iter().map(|a| a.answer.direction).collect();
            let result = vote::majority(&vote_values);
            let world_yaw = result.arrow.and_then(|i| arrows.iter().find(|a| a.index == i)).map(|a| a.world_yaw);
            let decision = DirectionDecision {
                step,
                votes: vote_values.clone(),
                outcome: result.outcome,
                arrow: result.arrow,
                world_yaw,
                skip_trial: result.arrow.is_none(),
                simulated,
            };
            ctx.send(&output::DIRECTION, &decision)?;
            let state = self.states.entry(step).or_default();
            self.decided_directions.insert(step, decision.clone());
            state.direction = Some(decision);
            if result.arrow.is_none() {
                let why = match result.outcome {
                    DirectionOutcome::Uncertain => "the majority answered -1 (uncertain)",
                    _ => "the votes have no majority",
                };
                state.skipped =
                    Some(format!("no direction: {why} (votes {vote_values:?}); the trial is skipped, as in the paper"));
            }
            steps_touched.push(step);
        }
        if let Some(req) = point_req {
            let a = asked.next().expect("point answered");
            let index = a.answer.indices.first().copied();
            let point_in_world =
                index.and_then(|i| req.keypoints.iter().find(|k| k.index == i)).map(|k| [k.x, k.y, k.z.unwrap_or(0.0)]);
            // Without a direction the paper skips the trial: the point of that step carries the
            // skip as its failure, so the sampler does not optimise a skipped trial.
            let no_direction = self.decided_directions.get(&req.step).is_some_and(|d| d.skip_trial);
            let failure = a.answer.failure.clone().or_else(|| {
                no_direction.then(|| {
                    self.states.get(&req.step).and_then(|s| s.skipped.clone()).unwrap_or_else(|| "no direction".into())
                })
            });
            let choice = PointChoice { step: req.step, index, point_in_world, failure, simulated };
            ctx.send(&output::AFFORDANCE_POINT, &choice)?;
            let state = self.states.entry(req.step).or_default();
            if choice.failure.is_some() && state.skipped.is_none() {
                state.skipped = Some(format!("no affordance point: {}", choice.failure.clone().unwrap_or_default()));
            }
            self.decided_points.insert(req.step, choice.clone());
            state.point = Some(choice);
            steps_touched.push(req.step);
        }
        // Concurrent queries share one stretch of the critical path; each step is charged it.
        for (step, calls) in batch_calls {
            let state = self.states.entry(step).or_default();
            state.calls_total += calls;
            state.calls_on_critical_path += critical;
        }
        steps_touched.dedup();
        for step in steps_touched {
            if self.states.get(&step).is_some_and(|s| s.skipped.is_some()) {
                self.log(self.states[&step].skipped.clone().unwrap_or_default());
                self.send_summary(step, ctx)?;
            }
        }
        Ok(true)
    }

    fn pump_ranking(&mut self, ctx: &mut Context<'_>) -> Result<bool, OperatorError> {
        let Some(req) = self.ranking_requests.front() else { return Ok(false) };
        if !self.step_ready(req.step)? || (req.needs_camera && self.camera.is_none()) {
            return Ok(false);
        }
        // A new optimisation (new step, or a round number that does not go forward) needs a
        // fresh Affordance RGB; later rounds reuse it unless a newer one is queued.
        let state_round = self.states.get(&req.step).and_then(|s| s.last_round);
        let fresh_needed = state_round.is_none_or(|r| req.round <= r);
        let mut images: Vec<(ImageRole, Vec<u8>)> = Vec::new();
        for role in self.config.ranking_images.clone() {
            let port = ranking_image_port(role).expect("validated");
            let queue = self.ranking_images.get_mut(port).expect("port queue");
            if role == ImageRole::AffordanceRgb {
                let newest = queue.pop_back();
                queue.clear();
                if let Some(newest) = newest {
                    self.current_affordance_rgb = Some(newest);
                    self.affordance_rgb_fresh = true;
                }
                match &self.current_affordance_rgb {
                    Some(img) if self.affordance_rgb_fresh || !fresh_needed => images.push((role, img.clone())),
                    _ => return Ok(false),
                }
            } else {
                match queue.front() {
                    Some(img) => images.push((role, img.clone())),
                    None => return Ok(false),
                }
            }
        }
        // Everything is here: consume the per-request images and the request.
        for role in &self.config.ranking_images {
            if *role != ImageRole::AffordanceRgb {
                self.ranking_images.get_mut(ranking_image_port(*role).expect("validated")).expect("queue").pop_front();
            }
        }
        let mut req = self.ranking_requests.pop_front().expect("front exists");
        if self.config.ranking_images.contains(&ImageRole::AffordanceRgb) {
            self.affordance_rgb_fresh = false;
        }
        if req.needs_camera {
            let camera = self.camera.as_ref().expect("checked");
            for c in &mut req.candidates {
                if floor_point_in_image(camera, c.x, c.y) {
                    c.visible_in = vec![ImageRole::PlainRgb];
                }
            }
        }
        let sc = self.step_context(req.step).expect("step checked");
        let image_refs: Vec<(ImageRole, &[u8])> = images.iter().map(|(r, b)| (*r, b.as_slice())).collect();
        let query = decision::ranking_query(&sc, req.round, req.k, &req.candidates, &image_refs, &self.templates)
            .map_err(failed)?;
        let backend = self.backend()?;
        let truth = self.step_truth(req.step);
        let asked = decision::ask(backend.as_ref(), query, truth.as_ref());
        self.publish(&asked, ctx)?;
        let ranking = Ranking {
            step: req.step,
            round: req.round,
            final_round: req.final_round,
            k: req.k,
            indices: asked.answer.indices.clone(),
            failure: asked.answer.failure.clone(),
            simulated: asked.answer.simulated,
        };
        ctx.send(&output::RANKING, &ranking)?;
        if let Some(optimisation) = req.optimisation {
            let answer = CandidateRanking {
                optimisation,
                round: req.round,
                ranked: ranking.indices.clone(),
                backend: Some(asked.answer.backend.clone()),
            };
            ctx.send(&output::CANDIDATE_RANKING, &answer)?;
        }
        let state = self.states.entry(req.step).or_default();
        state.calls_total += asked.attempts();
        state.calls_on_critical_path += asked.attempts();
        state.last_round = Some(req.round);
        if let Some(f) = &ranking.failure
            && state.skipped.is_none()
        {
            state.skipped = Some(format!("ranking of round {} failed: {f}", req.round));
        }
        state.rankings.push(ranking);
        if req.final_round {
            self.send_summary(req.step, ctx)?;
        }
        Ok(true)
    }

    /// A CandidateSet as a ranking request of the current step. Its candidates are drawn on
    /// the Obstacle Map+ (visible there) or on the RGB image (visible where they project inside
    /// it, decided once the camera info is in).
    fn pending_of_candidate_set(&self, set: CandidateSet) -> Result<PendingRanking, OperatorError> {
        let (role, needs_camera) = match set.images {
            PromptImages::MapAndAffordanceRgb => (ImageRole::ObstacleMapPlus, false),
            PromptImages::Rgb => (ImageRole::PlainRgb, true),
        };
        if !self.config.ranking_images.contains(&role) {
            return Err(OperatorError::failed(format!(
                "candidate set of optimisation {} wants {:?} images, but `ranking_images` is {:?}",
                set.optimisation, set.images, self.config.ranking_images
            )));
        }
        let visible_in = if needs_camera { vec![] } else { vec![role] };
        let candidates = set
            .candidates
            .iter()
            .map(|c| CandidatePoint { index: c.index, x: c.x, y: c.y, z: None, visible_in: visible_in.clone() })
            .collect();
        Ok(PendingRanking {
            step: self.current_step,
            round: set.round,
            final_round: set.final_round,
            k: set.ranking_size,
            candidates,
            optimisation: Some(set.optimisation),
            needs_camera,
        })
    }

    fn send_summary(&mut self, step: u32, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let backend = self.backend()?;
        let (task, trial) = self.task.as_ref().map(|t| (t.task.clone(), t.trial)).unwrap_or_default();
        let object = self.steps.get(step as usize).map(|s| s.object.clone()).unwrap_or_default();
        let state = self.states.remove(&step).unwrap_or_default();
        let summary = DecisionSummary {
            task,
            trial,
            step,
            object,
            backend: state.answered_by.unwrap_or_else(|| backend.name().to_string()),
            simulated: state.simulated.unwrap_or(backend.simulated()),
            direction: state.direction,
            point: state.point,
            rankings: state.rankings,
            calls_total: state.calls_total,
            calls_on_critical_path: state.calls_on_critical_path,
            skipped: state.skipped,
        };
        ctx.send(&output::DECISIONS, &summary)?;
        Ok(())
    }
}

impl BuiltinOperator for VlmRanker {
    const NAME: &'static str = "vlm-ranker";
    const SUMMARY: &'static str = "Asks a VLM (openai / simulated / replay) the approach direction (3-vote majority), the affordance point and the per-round top-K base candidates";
    type Config = VlmRankerConfig;

    fn ports(config: &VlmRankerConfig) -> Ports {
        let image = |ports: Ports, name: &str| ports.input::<EncodedImage>(name);
        // `ground_truth` is a port of every backend so that one graph serves them all
        // (`--set vlm.backend=openai`); only the simulated VLM reads it (it needs it), the
        // others drop its frames unread (see `on_input`).
        let simulated = config.backend == BackendKind::Simulated;
        let mut ports = Ports::new().input::<Task>(input::TASK).input_if::<GroundTruth>(input::GROUND_TRUTH, simulated);
        if config.queries.direction {
            ports = image(ports.input::<DirectionRequest>(input::DIRECTION_REQUEST), input::DIRECTION_IMAGE);
        }
        if config.queries.affordance_point {
            ports = image(ports.input::<PointRequest>(input::POINT_REQUEST), input::KEYPOINT_IMAGE);
        }
        if config.queries.ranking {
            ports = match config.ranking_input {
                RankingRequestKind::CandidateSet => ports.input::<CandidateSet>(input::CANDIDATE_SET),
                RankingRequestKind::RankingRequest => ports.input::<RankingRequest>(input::RANKING_REQUEST),
            };
            for role in &config.ranking_images {
                ports = image(ports, ranking_image_port(*role).expect("validated"));
            }
            if config.ranking_input == RankingRequestKind::CandidateSet
                && config.ranking_images.contains(&ImageRole::PlainRgb)
            {
                // To tell which candidates of a CandidateSet are inside the RGB image.
                ports = ports.input::<CameraInfo>(input::CAMERA_INFO);
            }
        }
        ports
            .output(&output::STEPS)
            .output(&output::QUERIES)
            .output(&output::ANSWERS)
            .output(&output::DIRECTION)
            .output(&output::AFFORDANCE_POINT)
            .output(&output::RANKING)
            .output(&output::CANDIDATE_RANKING)
            .output(&output::DECISIONS)
    }

    /// A ranker whose backend is built in `on_start` from the config. The config is validated
    /// here too, for callers that did not parse it as a node's config (tests, benchmarks).
    fn new(config: VlmRankerConfig) -> Result<Self, ConfigError> {
        config.validate()?;
        Self::from_valid(config)
    }
}

impl Operator for VlmRanker {
    fn on_start(&mut self, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if self.backend.is_none() {
            self.backend = Some(build_backend(&self.config, ctx.node_seed()).map_err(failed)?);
        }
        if self.config.instruction_parser == InstructionParser::Openai && self.llm.is_none() {
            self.llm = Some(Arc::new(OpenAiClient::new(self.config.openai.clone()).map_err(failed)?));
        }
        let backend = self.backend()?;
        let line = match backend.name() {
            "simulated" => format!(
                "backend: SIMULATED VLM (a noise model over the simulator's ground truth, not a VLM); every answer is marked simulated; params {:?}",
                self.config.simulated
            ),
            "openai" => {
                format!("backend: openai, model `{}` at {}", self.config.openai.model, self.config.openai.base_url)
            }
            name => format!(
                "backend: {name} (recorded answers{})",
                if backend.simulated() { ", which were SIMULATED" } else { "" }
            ),
        };
        self.log(line);
        Ok(Flow::Continue)
    }

    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            input::TASK => {
                let task: Task = msg.decode()?;
                self.on_task(task, ctx)?;
            }
            input::GROUND_TRUTH if self.config.backend == BackendKind::Simulated => self.truth = Some(msg.decode()?),
            // A real (or replayed) VLM must not see the simulator's ground truth.
            input::GROUND_TRUTH => {}
            input::DIRECTION_REQUEST => {
                let r: DirectionRequest = msg.decode()?;
                self.current_step = r.step;
                self.direction_requests.push_back(r);
            }
            input::DIRECTION_IMAGE => self.direction_images.push_back(png_of(msg.decode()?, msg.input)?),
            input::POINT_REQUEST => {
                let r: PointRequest = msg.decode()?;
                self.current_step = r.step;
                self.point_requests.push_back(r);
            }
            input::KEYPOINT_IMAGE => self.keypoint_images.push_back(png_of(msg.decode()?, msg.input)?),
            input::RANKING_REQUEST => self.ranking_requests.push_back(msg.decode::<RankingRequest>()?.into()),
            input::CANDIDATE_SET => {
                let set: CandidateSet = msg.decode()?;
                let pending = self.pending_of_candidate_set(set)?;
                self.ranking_requests.push_back(pending);
            }
            input::CAMERA_INFO => self.camera = Some(msg.decode()?),
            port @ (input::AFFORDANCE_RGB | input::OBSTACLE_MAP | input::RANKING_RGB) => {
                let png = png_of(msg.decode()?, port)?;
                let queue = self.ranking_images.get_mut(port).ok_or_else(|| {
                    OperatorError::failed(format!("input `{port}` is not configured (see `ranking_images`)"))
                })?;
                queue.push_back(png);
            }
            other => return Err(OperatorError::failed(format!("{} has no input `{other}`", Self::NAME))),
        }
        self.pump(ctx)?;
        Ok(Flow::Continue)
    }

    /// A server in the sampler <-> VLM cycle: it never finishes by itself; it ends when its
    /// inputs end.
    fn on_upstream_closed(&mut self, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        let pending = self.direction_requests.len() + self.point_requests.len() + self.ranking_requests.len();
        if pending > 0 {
            self.log(format!("upstream closed with {pending} requests still waiting for their images or task"));
        }
        Ok(Flow::Continue)
    }
}
