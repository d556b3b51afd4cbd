//! `manipulation-oracle`: the ceiling of the manipulation stack, and the validator measured
//! against the simulator's judge (issue 12).
//!
//! It drives the simulator bridge as the episode executor does (reset, move_base, execute),
//! but instead of a method it *searches* the base: for each step of a trial, base poses on a
//! grid around the step's target (`search.spacing_m` apart, inside X_free: `search.clearance_m`
//! from every obstacle of the map, within `search.radius_m` of the target), each facing the
//! target with the arm turned by every `search.yaw_offsets_deg`, are validated with the IK
//! validator (in this process, on the same request the executor would send); the accepted ones
//! are ranked by how many accepted neighbours they have (a placement that survives small
//! errors first), and the best `search.executions` of them, at least `search.separation_m`
//! apart, are executed in the simulator, each from a fresh reset with the earlier steps
//! replayed. A trial is feasible when every step has a base that the simulator judges a
//! success; its report says which, and for an infeasible step what refused every base.
//!
//! With `agreement.cases_per_step > 0` it also measures the validator against the judge: at
//! each step it draws random bases near the target (inside X_free, `agreement.min_radius_m` to
//! `agreement.max_radius_m` from it, facing it with a random turn) and a random grasp, asks the
//! validator, and executes in the simulator whatever the verdict: the validated trajectory when
//! it accepts, the motion by IK alone when it refuses; the scene's reference base is one more
//! case. Each case is a line of the report file with both verdicts.
//!
//! Everything is seeded by (seed, task, trial, step): a run gives the same report on any
//! machine. The searches are bounded by counts (grid points, draws, attempts), never by time.

use std::collections::{BTreeMap, VecDeque};
use std::path::PathBuf;

use dataflow_api::message::Decode;
use dataflow_api::messages::kinematics::{HeldObject, ValidationRequest, ValidationResult};
use dataflow_api::messages::sensor::{OccupancyGrid, Pose2};
use dataflow_api::messages::sim::{ArmTrajectory, GroundTruth, Outcome, SimCommand, Task};
use dataflow_api::operator::mix_seed;
use dataflow_api::{
    BuiltinOperator, ConfigError, Context, Flow, Operator, OperatorError, Output, Ports, Received, Validate,
};
use dataflow_episode::core::Episode;
use dataflow_kinematics::error::ModelError;
use dataflow_kinematics::validator::{Validator, ValidatorConfig};
use dataflow_perception::local_map::{IN_X_FREE, LocalMapConfig, free_space};
use serde::{Deserialize, Serialize};

/// How bases are searched and tried.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SearchConfig {
    /// Grid spacing of base positions, metres. Default 0.05 (the map's cells).
    pub spacing_m: f64,
    /// Base positions within this distance of the target, metres. Default 1.2 (the sampler's
    /// r_max: nothing farther is ever proposed).
    pub radius_m: f64,
    /// X_free's clearance from obstacles, metres (the paper's 0.4).
    pub clearance_m: f64,
    /// Turns of the base from facing the target with the arm, degrees.
    pub yaw_offsets_deg: Vec<f64>,
    /// The arm's lateral offset from the base axis, metres (TIAGo++'s left shoulder).
    pub arm_lateral_offset_m: f64,
    /// Accepted bases executed in the simulator per step, best first.
    pub executions: u32,
    /// Executed bases are at least this far apart, metres.
    pub separation_m: f64,
    /// Validate every other position and turn first (twice the spacing, half the turns), and
    /// the rest only if none of those succeeds in the simulator. Default true.
    pub coarse_first: bool,
}

impl Default for SearchConfig {
    fn default() -> Self {
        SearchConfig {
            spacing_m: 0.05,
            radius_m: 1.2,
            clearance_m: 0.4,
            yaw_offsets_deg: vec![-45.0, -30.0, -15.0, 0.0, 15.0, 30.0, 45.0],
            arm_lateral_offset_m: dataflow_planner::sampler::TIAGO_LEFT_ARM_OFFSET_M,
            executions: 5,
            separation_m: 0.15,
            coarse_first: true,
        }
    }
}

/// The validator-vs-simulator cases.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AgreementConfig {
    /// Random cases with a motion per step (0: none).
    pub cases_per_step: u32,
    /// Draws per step at most (a draw without an IK motion is not a case).
    pub max_draws_per_step: u32,
    pub min_radius_m: f64,
    pub max_radius_m: f64,
    /// The base turns by a uniform angle in +- this from facing the target with the arm, degrees.
    pub max_turn_deg: f64,
    /// Also the scene's reference base of each step.
    pub reference_base: bool,
}

impl Default for AgreementConfig {
    fn default() -> Self {
        AgreementConfig {
            cases_per_step: 0,
            max_draws_per_step: 60,
            min_radius_m: 0.3,
            max_radius_m: 1.0,
            max_turn_deg: 30.0,
            reference_base: true,
        }
    }
}

/// Config of `manipulation-oracle`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OracleConfig {
    /// The trials. Default: trial 0 of each task.
    pub episodes: Vec<Episode>,
    /// Every trial report (and agreement case) as a JSON line, flushed as it is known.
    pub report_file: Option<PathBuf>,
    pub search: SearchConfig,
    pub agreement: AgreementConfig,
    /// The IK validator, as the graphs' `ik` node uses it.
    pub validator: ValidatorConfig,
    /// Seed of the agreement draws (mixed with task, trial and step).
    pub seed: u64,
}

impl Default for OracleConfig {
    fn default() -> Self {
        OracleConfig {
            episodes: dataflow_episode::core::default_episodes(),
            report_file: None,
            search: SearchConfig::default(),
            agreement: AgreementConfig::default(),
            validator: ValidatorConfig::default(),
            seed: 0,
        }
    }
}

impl Validate for SearchConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        positive("spacing_m", self.spacing_m)?;
        positive("radius_m", self.radius_m)?;
        non_negative("clearance_m", self.clearance_m)?;
        non_negative("separation_m", self.separation_m)?;
        if self.yaw_offsets_deg.is_empty() {
            return Err(ConfigError::at("yaw_offsets_deg", "must not be empty"));
        }
        if let Some(i) = self.yaw_offsets_deg.iter().position(|y| !y.is_finite()) {
            return Err(ConfigError::at(
                format!("yaw_offsets_deg[{i}]"),
                format!("must be finite, got {}", self.yaw_offsets_deg[i]),
            ));
        }
        if self.executions == 0 {
            return Err(ConfigError::at("executions", "must be >= 1, got 0"));
        }
        Ok(())
    }
}

impl Validate for AgreementConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        non_negative("min_radius_m", self.min_radius_m)?;
        if !(self.max_radius_m.is_finite() && self.min_radius_m < self.max_radius_m) {
            return Err(ConfigError::at(
                "max_radius_m",
                format!("must be finite and > min_radius_m ({}), got {}", self.min_radius_m, self.max_radius_m),
            ));
        }
        if !self.max_turn_deg.is_finite() {
            return Err(ConfigError::at("max_turn_deg", format!("must be finite, got {}", self.max_turn_deg)));
        }
        Ok(())
    }
}

impl Validate for OracleConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        self.search.validate().map_err(|e| e.within("search"))?;
        self.agreement.validate().map_err(|e| e.within("agreement"))?;
        self.validator.validate().map_err(|e| e.within("validator"))
    }
}

/// The config rule "finite and > 0" for the field at `path`.
fn positive(path: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ConfigError::at(path, format!("must be finite and > 0, got {value}")))
    }
}

/// The config rule "finite and >= 0" for the field at `path`.
fn non_negative(path: &str, value: f64) -> Result<(), ConfigError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::at(path, format!("must be finite and >= 0, got {value}")))
    }
}

/// One base the oracle executed, and what the simulator said.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Execution {
    pub base: Pose2,
    /// How many of its grid neighbours the validator accepted too (the ranking).
    pub accepted_neighbours: u32,
    /// "success", or the judge's failure kind ("arm_collision", "unreachable", "base_collision" ...).
    pub outcome: String,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub detail: String,
}

/// The search of one step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OracleStep {
    pub step: u32,
    pub object: String,
    /// Base poses validated (positions in X_free times yaws).
    pub validated: u32,
    /// Of those, accepted by the validator.
    pub accepted: u32,
    /// Validator failures by kind over the refused ones.
    pub refused: BTreeMap<String, u32>,
    pub executed: Vec<Execution>,
    /// The base the simulator judged a success (the trial goes on from it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub solution: Option<Pose2>,
}

/// The oracle's report of one trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OracleTrial {
    pub task: String,
    pub trial: u32,
    /// Every step has a base the simulator judged a success.
    pub feasible: bool,
    pub steps: Vec<OracleStep>,
    /// Why not, for an infeasible trial.
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub reason: String,
}

/// One validator-vs-simulator case.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgreementCase {
    pub task: String,
    pub trial: u32,
    pub step: u32,
    pub base: Pose2,
    /// Grasp index of G_t (None for a place step).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp: Option<u32>,
    /// The scene's reference base (else a random one).
    pub reference: bool,
    /// The validator's verdict at this base (restricted to the case's grasp).
    pub validator_accepts: bool,
    /// It refused for a self-collision of the robot, which the simulator does not model (the
    /// case does not count in the confusion matrix).
    #[serde(default)]
    pub validator_self_collision: bool,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub validator_contact: String,
    /// The simulator: "no_collision" (executed without contact), "collision" (arm_collision),
    /// "base_refused" (move_base refused: the case does not count).
    pub simulator: String,
    /// Whether the step's success test passed too.
    pub simulator_success: bool,
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub simulator_detail: String,
}

/// A line of the report file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "record", rename_all = "snake_case")]
pub enum OracleRecord {
    Trial(OracleTrial),
    Case(AgreementCase),
}

/// A simulator reply: the outcome with the frames that came with it.
#[derive(Debug, Clone)]
pub struct SimReply {
    pub outcome: Outcome,
    pub grid: Option<OccupancyGrid>,
    pub base_pose: Option<Pose2>,
    pub task: Option<Task>,
    pub truth: Option<GroundTruth>,
}

/// What the oracle must do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    Command(SimCommand),
    Record(OracleRecord),
    Log(String),
    Finish,
}

/// A step solved: where, how, and what the arm is left with.
#[derive(Debug, Clone)]
struct Solved {
    base: Pose2,
    trajectory: ArmTrajectory,
    held_after: Option<HeldObject>,
}

/// What the commands in flight are for.
#[derive(Debug, Clone)]
enum Purpose {
    /// Reset (and replay) to reach step `step`'s state, then search it.
    Search,
    /// Execute a ranked candidate of the current step.
    Candidate(usize),
    /// Execute an agreement case of the current step.
    Case(usize),
    Shutdown,
}

/// A ranked, validated base of the current step.
#[derive(Debug, Clone)]
struct Candidate {
    base: Pose2,
    neighbours: u32,
    result: ValidationResult,
}

/// The search of the current step.
#[derive(Debug, Clone)]
struct SearchState {
    grid: OccupancyGrid,
    target: [f64; 2],
    /// (i, j) on the spacing lattice around the target, and x, y.
    positions: Vec<(i64, i64, f64, f64)>,
    /// Accepted bases by (i, j, yaw index).
    accepted: BTreeMap<(i64, i64, usize), ValidationResult>,
    pass: u8,
    executed_in_pass: u32,
}

/// A case to execute: its record so far and its motion.
#[derive(Debug, Clone)]
struct Case {
    record: AgreementCase,
    trajectory: ArmTrajectory,
}

/// The pure state machine.
pub struct OracleCore {
    config: OracleConfig,
    validator: Validator,
    next_episode: usize,
    request_id: u64,
    /// Commands still to send for the current purpose, and the purpose.
    script: VecDeque<SimCommand>,
    purpose: Purpose,
    /// How many of the script's first commands are the reset and the replay of solved steps
    /// (they must go as they went before); the rest is the purpose's own.
    replay_left: usize,
    episode: Option<Episode>,
    task: Option<Task>,
    truth: Option<GroundTruth>,
    step: usize,
    solved: Vec<Solved>,
    report: Vec<OracleStep>,
    candidates: Vec<Candidate>,
    tried: Vec<Pose2>,
    cases: Vec<Case>,
    /// The last reply's map and base (the state a search starts from).
    grid: Option<OccupancyGrid>,
    search_state: Option<SearchState>,
    done: bool,
}

impl OracleCore {
    pub fn new(config: OracleConfig, validator: Validator) -> OracleCore {
        OracleCore {
            config,
            validator,
            next_episode: 0,
            request_id: 0,
            script: VecDeque::new(),
            purpose: Purpose::Shutdown,
            replay_left: 0,
            episode: None,
            task: None,
            truth: None,
            step: 0,
            solved: Vec::new(),
            report: Vec::new(),
            candidates: Vec::new(),
            tried: Vec::new(),
            cases: Vec::new(),
            grid: None,
            search_state: None,
            done: false,
        }
    }

    pub fn is_done(&self) -> bool {
        self.done
    }

    fn id(&mut self) -> u64 {
        self.request_id += 1;
        self.request_id
    }

    /// Starts a script: reset, the solved steps replayed, then `tail`.
    fn run_script(&mut self, purpose: Purpose, tail: Vec<SimCommand>, with_reset: bool, out: &mut Vec<Action>) {
        self.script.clear();
        if with_reset {
            let e = self.episode.clone().expect("a trial runs");
            let id = self.id();
            self.script.push_back(SimCommand::Reset { request_id: id, task: e.task, trial: e.trial });
            for (k, s) in self.solved.clone().iter().enumerate() {
                let (a, b) = (self.id(), self.id());
                self.script.push_back(SimCommand::MoveBase { request_id: a, pose: s.base });
                self.script.push_back(SimCommand::Execute {
                    request_id: b,
                    step: k as u32,
                    trajectory: s.trajectory.clone(),
                });
            }
        }
        self.replay_left = self.script.len();
        for c in tail {
            let id = self.id();
            self.script.push_back(renumber(c, id));
        }
        self.purpose = purpose;
        self.send_next(out);
    }

    fn send_next(&mut self, out: &mut Vec<Action>) {
        if let Some(c) = self.script.front() {
            out.push(Action::Command(c.clone()));
        }
    }

    pub fn start(&mut self) -> Vec<Action> {
        let mut out = Vec::new();
        self.next_trial(&mut out);
        out
    }

    fn next_trial(&mut self, out: &mut Vec<Action>) {
        self.solved.clear();
        self.report.clear();
        self.step = 0;
        self.task = None;
        self.truth = None;
        match self.config.episodes.get(self.next_episode).cloned() {
            Some(e) => {
                self.next_episode += 1;
                self.episode = Some(e);
                self.run_script(Purpose::Search, vec![], true, out);
            }
            None => {
                self.episode = None;
                let id = self.id();
                self.script = VecDeque::from([SimCommand::Shutdown { request_id: id }]);
                self.replay_left = 0;
                self.purpose = Purpose::Shutdown;
                self.send_next(out);
            }
        }
    }

    fn finish_trial(&mut self, reason: Option<String>, out: &mut Vec<Action>) {
        let e = self.episode.clone().expect("a trial runs");
        let feasible = reason.is_none();
        out.push(Action::Record(OracleRecord::Trial(OracleTrial {
            task: e.task,
            trial: e.trial,
            feasible,
            steps: self.report.clone(),
            reason: reason.unwrap_or_default(),
        })));
        self.next_trial(out);
    }

    /// Handles a reply to the command at the front of the script.
    pub fn on_reply(&mut self, reply: SimReply) -> Vec<Action> {
        let mut out = Vec::new();
        let Some(front) = self.script.front() else {
            out.push(Action::Log(format!("outcome {} with no command in flight: ignored", reply.outcome.request_id)));
            return out;
        };
        if request_id(front) != reply.outcome.request_id {
            out.push(Action::Log(format!(
                "outcome {} is not the one awaited ({}): ignored",
                reply.outcome.request_id,
                request_id(front)
            )));
            return out;
        }
        let command = self.script.pop_front().expect("front");
        if reply.grid.is_some() {
            self.grid = reply.grid.clone();
        }
        if let Some(t) = reply.task.clone() {
            self.task = Some(t);
        }
        if let Some(t) = reply.truth.clone() {
            self.truth = Some(t);
        }
        let last = self.script.is_empty();
        let replaying = self.replay_left > 0;
        self.replay_left = self.replay_left.saturating_sub(1);
        if matches!(self.purpose, Purpose::Shutdown) {
            self.done = true;
            out.push(Action::Finish);
            return out;
        }
        // The reset and the replayed steps must go as they went the first time.
        if replaying {
            let o = &reply.outcome;
            let bad = match &command {
                SimCommand::Reset { .. } => (!o.ok).then(|| format!("reset refused: {}", failure(o))),
                SimCommand::MoveBase { .. } => {
                    (!o.ok).then(|| format!("replaying a base move was refused: {}", failure(o)))
                }
                SimCommand::Execute { step, .. } => (o.success != Some(true))
                    .then(|| format!("replaying step {step} did not reproduce its success: {}", failure(o))),
                _ => None,
            };
            if let Some(why) = bad {
                return self.abort(why, out);
            }
        }
        let purpose = self.purpose.clone();
        match purpose {
            Purpose::Search if last => self.search(&mut out),
            Purpose::Candidate(i) | Purpose::Case(i)
                if matches!(command, SimCommand::MoveBase { .. }) && !reply.outcome.ok =>
            {
                // The base itself collides: the candidate (or case) ends here.
                let detail = failure(&reply.outcome);
                self.script.clear();
                match purpose {
                    Purpose::Candidate(_) => self.candidate_done(i, "base_collision".into(), detail, false, &mut out),
                    _ => self.case_done(i, "base_refused".into(), false, detail, &mut out),
                }
            }
            Purpose::Candidate(i) if last => {
                let o = &reply.outcome;
                let success = o.ok && o.success == Some(true);
                let kind = if success {
                    "success".to_string()
                } else {
                    o.failure.as_ref().map_or("failed".into(), |f| f.kind.clone())
                };
                self.candidate_done(i, kind, if success { String::new() } else { failure(o) }, success, &mut out)
            }
            Purpose::Case(i) if last => {
                let o = &reply.outcome;
                let collided = o.failure.as_ref().is_some_and(|f| f.kind == "arm_collision");
                let verdict = if collided { "collision" } else { "no_collision" };
                let detail = if o.success == Some(true) { String::new() } else { failure(o) };
                self.case_done(i, verdict.into(), o.ok && o.success == Some(true), detail, &mut out)
            }
            _ => self.send_next(&mut out),
        }
        out
    }

    fn abort(&mut self, reason: String, mut out: Vec<Action>) -> Vec<Action> {
        self.script.clear();
        self.finish_trial(Some(reason), &mut out);
        out
    }

    /// The request the executor would send for `base` at the current step.
    fn request(&mut self, base: Pose2) -> ValidationRequest {
        let id = self.id();
        let truth = self.truth.as_ref().expect("truth after reset");
        let prev = self.solved.last();
        ValidationRequest {
            request: id,
            base_pose: base,
            step_index: self.step as u32,
            step: truth.steps[self.step].clone(),
            objects: truth.objects.clone(),
            judge: truth.judge,
            start_configuration: prev.and_then(|s| s.trajectory.waypoints.last()).map(|w| w.positions.clone()),
            held: prev.and_then(|s| s.held_after.clone()),
        }
    }

    /// Where the step acts, world xy (the grasp, or the release point).
    fn target(&self) -> [f64; 2] {
        let s = &self.truth.as_ref().expect("truth").steps[self.step];
        [s.affordance_point[0], s.affordance_point[1]]
    }

    fn seed(&self, what: &str) -> u64 {
        let e = self.episode.as_ref().expect("trial");
        mix_seed(self.config.seed, &format!("{what}/{}/{}/{}", e.task, e.trial, self.step))
    }

    /// Searches the current step from the state just reached: X_free, the base positions, the
    /// agreement cases, then the first pass of validations.
    fn search(&mut self, out: &mut Vec<Action>) {
        let Some(truth) = self.truth.clone() else {
            return self.finish_trial(Some("the reset sent no ground truth".into()), out);
        };
        if self.step >= truth.steps.len() {
            return self.finish_trial(None, out);
        }
        let Some(grid) = self.grid.clone() else {
            return self.finish_trial(Some("the simulator sent no occupancy grid".into()), out);
        };
        let s = self.config.search.clone();
        let x_free = match free_space(
            &grid,
            None,
            &LocalMapConfig { clearance_m: s.clearance_m, footprint_is_obstacle: false, ..LocalMapConfig::default() },
        ) {
            Ok(f) => f.grid,
            Err(e) => return self.finish_trial(Some(format!("X_free: {e}")), out),
        };
        let target = self.target();
        let frame = dataflow_api::geometry::GridFrame::of(&x_free);
        // Base positions on the spacing grid around the target, in X_free.
        let n = (s.radius_m / s.spacing_m).floor() as i64;
        let mut positions = Vec::new();
        for j in -n..=n {
            for i in -n..=n {
                let (x, y) = (target[0] + i as f64 * s.spacing_m, target[1] + j as f64 * s.spacing_m);
                if (x - target[0]).hypot(y - target[1]) > s.radius_m {
                    continue;
                }
                if frame.cell_of(x, y).is_some_and(|c| x_free.cells[frame.index(c)] == IN_X_FREE) {
                    positions.push((i, j, x, y));
                }
            }
        }
        let object = truth.steps[self.step].object.clone();
        self.report.push(OracleStep {
            step: self.step as u32,
            object,
            validated: 0,
            accepted: 0,
            refused: BTreeMap::new(),
            executed: Vec::new(),
            solution: None,
        });
        self.tried.clear();
        self.cases = self.draw_cases(&grid, &x_free, target);
        self.search_state =
            Some(SearchState { grid, target, positions, accepted: BTreeMap::new(), pass: 0, executed_in_pass: 0 });
        self.validate_pass();
        if self.cases.is_empty() {
            self.try_next_candidate(true, out);
        } else {
            self.run_case(0, true, out);
        }
    }

    /// Validates the bases of the current pass and ranks every base accepted so far. With
    /// `coarse_first`, pass 0 takes every other position and yaw (twice the spacing, half the
    /// turns) and pass 1, run only if no base of pass 0 succeeds, the rest.
    fn validate_pass(&mut self) {
        let s = self.config.search.clone();
        let mut st = self.search_state.take().expect("a search runs");
        let mid = (s.yaw_offsets_deg.len() / 2) as i64;
        let coarse = |i: i64, j: i64, k: usize| i % 2 == 0 && j % 2 == 0 && (k as i64 - mid) % 2 == 0;
        let in_pass = |i: i64, j: i64, k: usize| match (s.coarse_first, st.pass) {
            (false, _) => true,
            (true, 0) => coarse(i, j, k),
            (true, _) => !coarse(i, j, k),
        };
        let report = self.report.len() - 1;
        for &(i, j, x, y) in &st.positions {
            let Ok(facing) = dataflow_planner::sampler::facing_with_arm([x, y], st.target, s.arm_lateral_offset_m)
            else {
                continue;
            };
            for (k, off) in s.yaw_offsets_deg.iter().enumerate() {
                if !in_pass(i, j, k) {
                    continue;
                }
                let base = Pose2 { x, y, yaw: dataflow_api::geometry::wrap_angle(facing.yaw + off.to_radians()) };
                let req = self.request(base);
                let r = self.validator.validate(&req, Some(&st.grid));
                self.report[report].validated += 1;
                if r.ok {
                    self.report[report].accepted += 1;
                    st.accepted.insert((i, j, k), r);
                } else {
                    let kind = r
                        .failure
                        .as_ref()
                        .and_then(|f| serde_json::to_value(f.kind).ok())
                        .and_then(|v| v.as_str().map(String::from))
                        .unwrap_or_default();
                    *self.report[report].refused.entry(kind).or_default() += 1;
                }
            }
        }
        // Rank: accepted neighbours (one lattice step of this pass in x, y and yaw) first, then
        // grid order (deterministic).
        let d = if s.coarse_first && st.pass == 0 { 2 } else { 1 };
        let mut ranked: Vec<Candidate> = st
            .accepted
            .iter()
            .map(|(&(i, j, k), r)| {
                let mut neighbours = 0;
                for di in [-d, 0, d] {
                    for dj in [-d, 0, d] {
                        for dk in [-d, 0, d] {
                            let kk = k as i64 + dk;
                            if (di, dj, dk) != (0, 0, 0)
                                && kk >= 0
                                && st.accepted.contains_key(&(i + di, j + dj, kk as usize))
                            {
                                neighbours += 1;
                            }
                        }
                    }
                }
                Candidate { base: r.base_pose, neighbours, result: r.clone() }
            })
            .collect();
        ranked.sort_by_key(|c| std::cmp::Reverse(c.neighbours));
        self.candidates = ranked;
        st.executed_in_pass = 0;
        self.search_state = Some(st);
    }

    /// The agreement cases of the current step (the reference base, then random bases).
    fn draw_cases(&mut self, grid: &OccupancyGrid, x_free: &OccupancyGrid, target: [f64; 2]) -> Vec<Case> {
        let a = self.config.agreement.clone();
        if a.cases_per_step == 0 {
            return Vec::new();
        }
        let e = self.episode.clone().expect("trial");
        let step = self.truth.as_ref().expect("truth").steps[self.step].clone();
        let frame = dataflow_api::geometry::GridFrame::of(x_free);
        let mut cases = Vec::new();
        if a.reference_base
            && let Some(r) = step.reference_base
            && let Some(c) = self.case(grid, &e, r, None, true)
        {
            cases.push(c);
        }
        let mut rng = dataflow_api::rng::SplitMix64::new(self.seed("agreement"));
        let mut made = 0;
        for _ in 0..a.max_draws_per_step {
            if made >= a.cases_per_step {
                break;
            }
            let r = rng.range(a.min_radius_m, a.max_radius_m);
            let angle = rng.range(-std::f64::consts::PI, std::f64::consts::PI);
            let turn = rng.range(-a.max_turn_deg, a.max_turn_deg).to_radians();
            let grasp = (!step.grasps.is_empty()).then(|| rng.below(step.grasps.len()) as u32);
            let (x, y) = (target[0] + r * angle.cos(), target[1] + r * angle.sin());
            if frame.cell_of(x, y).is_none_or(|c| x_free.cells[frame.index(c)] != IN_X_FREE) {
                continue;
            }
            let Ok(facing) =
                dataflow_planner::sampler::facing_with_arm([x, y], target, self.config.search.arm_lateral_offset_m)
            else {
                continue;
            };
            let base = Pose2 { x, y, yaw: dataflow_api::geometry::wrap_angle(facing.yaw + turn) };
            if let Some(c) = self.case(grid, &e, base, grasp, false) {
                cases.push(c);
                made += 1;
            }
        }
        cases
    }

    /// A case: the validator's verdict at this base (restricted to the grasp) and the motion to
    /// execute: the validated trajectory when it accepts, else the motion by IK alone (the
    /// simulator then says whether the refusal was needed); None without any motion.
    fn case(
        &mut self,
        grid: &OccupancyGrid,
        e: &Episode,
        base: Pose2,
        grasp: Option<u32>,
        reference: bool,
    ) -> Option<Case> {
        let req = self.request(base);
        let verdict = self.validator.validate_grasp(&req, Some(grid), grasp);
        let (trajectory, grasp_used) = if verdict.ok {
            (verdict.trajectory.clone()?, verdict.grasp_index)
        } else {
            let planned = self.validator.plan_ignoring_collisions(&req, Some(grid), grasp);
            (planned.trajectory?, planned.grasp_index)
        };
        let failure = verdict.failure.as_ref();
        let record = AgreementCase {
            task: e.task.clone(),
            trial: e.trial,
            step: self.step as u32,
            base,
            grasp: grasp_used,
            reference,
            validator_accepts: verdict.ok,
            validator_self_collision: failure.is_some_and(|f| f.self_collision),
            validator_contact: failure
                .map(|f| format!("{}: {}", f.waypoint_label.clone().unwrap_or_default(), f.detail))
                .unwrap_or_default(),
            simulator: String::new(),
            simulator_success: false,
            simulator_detail: String::new(),
        };
        Some(Case { record, trajectory })
    }

    fn run_case(&mut self, i: usize, fresh: bool, out: &mut Vec<Action>) {
        let c = &self.cases[i];
        let tail = vec![
            SimCommand::MoveBase { request_id: 0, pose: c.record.base },
            SimCommand::Execute { request_id: 0, step: self.step as u32, trajectory: c.trajectory.clone() },
        ];
        self.run_script(Purpose::Case(i), tail, !fresh, out);
    }

    fn case_done(&mut self, i: usize, verdict: String, success: bool, detail: String, out: &mut Vec<Action>) {
        let mut record = self.cases[i].record.clone();
        record.simulator = verdict;
        record.simulator_success = success;
        record.simulator_detail = detail;
        out.push(Action::Record(OracleRecord::Case(record)));
        if i + 1 < self.cases.len() {
            self.run_case(i + 1, false, out);
        } else {
            self.try_next_candidate(false, out);
        }
    }

    /// Executes the best untried candidate (at least the separation from those tried).
    fn try_next_candidate(&mut self, fresh: bool, out: &mut Vec<Action>) {
        let s = &self.config.search;
        let next = self
            .candidates
            .iter()
            .position(|c| self.tried.iter().all(|t| (t.x - c.base.x).hypot(t.y - c.base.y) >= s.separation_m));
        let st = self.search_state.as_mut().expect("a search runs");
        if (next.is_none() || st.executed_in_pass >= s.executions) && s.coarse_first && st.pass == 0 {
            // Nothing of the coarse pass succeeded: validate the rest and go on.
            st.pass = 1;
            self.validate_pass();
            return self.try_next_candidate(fresh, out);
        }
        let next = self
            .candidates
            .iter()
            .position(|c| self.tried.iter().all(|t| (t.x - c.base.x).hypot(t.y - c.base.y) >= s.separation_m));
        let st = self.search_state.as_mut().expect("a search runs");
        match next {
            Some(i) if st.executed_in_pass < s.executions => {
                st.executed_in_pass += 1;
                let c = self.candidates[i].clone();
                self.tried.push(c.base);
                let trajectory = c.result.trajectory.clone().expect("accepted results carry a trajectory");
                let tail = vec![
                    SimCommand::MoveBase { request_id: 0, pose: c.base },
                    SimCommand::Execute { request_id: 0, step: self.step as u32, trajectory },
                ];
                self.run_script(Purpose::Candidate(i), tail, !fresh, out);
            }
            _ => {
                let r = self.report.last().expect("searched");
                let why = if r.accepted == 0 {
                    format!(
                        "step {}: the validator accepted none of {} bases ({})",
                        self.step,
                        r.validated,
                        fmt_counts(&r.refused)
                    )
                } else {
                    let kinds: Vec<&str> = r.executed.iter().map(|e| e.outcome.as_str()).collect();
                    format!(
                        "step {}: {} accepted bases, the simulator refused the {} executed ({})",
                        self.step,
                        r.accepted,
                        r.executed.len(),
                        kinds.join(", ")
                    )
                };
                self.finish_trial(Some(why), out)
            }
        }
    }

    fn candidate_done(&mut self, i: usize, outcome: String, detail: String, success: bool, out: &mut Vec<Action>) {
        let c = self.candidates[i].clone();
        let report = self.report.last_mut().expect("searched");
        report.executed.push(Execution { base: c.base, accepted_neighbours: c.neighbours, outcome, detail });
        if !success {
            return self.try_next_candidate(false, out);
        }
        report.solution = Some(c.base);
        self.solved.push(Solved {
            base: c.base,
            trajectory: c.result.trajectory.clone().expect("trajectory"),
            held_after: c.result.held_after.clone(),
        });
        self.step += 1;
        // The simulator now is in the state after this step: search the next one from here.
        self.search(out);
    }
}

fn fmt_counts(m: &BTreeMap<String, u32>) -> String {
    m.iter().map(|(k, v)| format!("{k} {v}")).collect::<Vec<_>>().join(", ")
}

fn failure(o: &Outcome) -> String {
    o.failure
        .as_ref()
        .map(|f| format!("{}: {}", f.kind, f.detail))
        .unwrap_or_else(|| if o.ok { "step success test not passed".into() } else { "refused without a reason".into() })
}

fn request_id(c: &SimCommand) -> u64 {
    match c {
        SimCommand::Reset { request_id, .. }
        | SimCommand::MoveBase { request_id, .. }
        | SimCommand::Execute { request_id, .. }
        | SimCommand::Observe { request_id }
        | SimCommand::Shutdown { request_id } => *request_id,
    }
}

fn renumber(c: SimCommand, id: u64) -> SimCommand {
    match c {
        SimCommand::Reset { task, trial, .. } => SimCommand::Reset { request_id: id, task, trial },
        SimCommand::MoveBase { pose, .. } => SimCommand::MoveBase { request_id: id, pose },
        SimCommand::Execute { step, trajectory, .. } => SimCommand::Execute { request_id: id, step, trajectory },
        SimCommand::Observe { .. } => SimCommand::Observe { request_id: id },
        SimCommand::Shutdown { .. } => SimCommand::Shutdown { request_id: id },
    }
}

// ---------------------------------------------------------------- operator

/// Ports of `manipulation-oracle`: the simulator bridge's outputs it reads, and its command.
pub mod oracle_port {
    use super::{Output, SimCommand};

    /// Outcome of each command: the reply is complete once the outputs it implies have come too.
    pub const OUTCOME: &str = "outcome";
    /// Task, after a reset.
    pub const TASK: &str = "task";
    /// GroundTruth, after a reset.
    pub const GROUND_TRUTH: &str = "ground_truth";
    /// OccupancyGrid with heights, after every command that moved or observed.
    pub const OCCUPANCY: &str = "occupancy";
    /// Pose2 of the base, with each occupancy grid.
    pub const BASE_POSE: &str = "base_pose";
    /// SimCommand to the bridge.
    pub const SIM_COMMAND: Output<SimCommand> = Output::new("sim_command");
}

/// The `manipulation-oracle` operator: gathers each reply, runs the core, writes the report.
pub struct OracleOp {
    core: OracleCore,
    report: Option<std::fs::File>,
    report_path: Option<PathBuf>,
    pending: Option<Outcome>,
    fresh: BTreeMap<&'static str, Vec<u8>>,
}

fn failed(e: impl std::fmt::Display) -> OperatorError {
    OperatorError::failed(e.to_string())
}

impl OracleOp {
    fn run(&mut self, actions: Vec<Action>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        let mut flow = Flow::Continue;
        for a in actions {
            match a {
                Action::Command(c) => {
                    self.fresh.clear();
                    self.pending = None;
                    ctx.send(&oracle_port::SIM_COMMAND, &c)?;
                }
                Action::Record(r) => {
                    if let OracleRecord::Trial(t) = &r {
                        let line = t
                            .steps
                            .iter()
                            .map(|s| {
                                s.solution.map_or("-".into(), |b| {
                                    format!("({:.2}, {:.2}, {:.0} deg)", b.x, b.y, b.yaw.to_degrees())
                                })
                            })
                            .collect::<Vec<_>>()
                            .join(" | ");
                        println!(
                            "ORACLE {} trial {}: {} {line}{}",
                            t.task,
                            t.trial,
                            if t.feasible { "feasible" } else { "INFEASIBLE" },
                            if t.reason.is_empty() { String::new() } else { format!(" ({})", t.reason) }
                        );
                    }
                    if let (Some(f), Some(p)) = (&mut self.report, &self.report_path) {
                        use std::io::Write;
                        let mut line = serde_json::to_vec(&r).map_err(failed)?;
                        line.push(b'\n');
                        f.write_all(&line)
                            .and_then(|_| f.flush())
                            .map_err(|e| failed(format!("writing {}: {e}", p.display())))?;
                    }
                }
                Action::Log(l) => eprintln!("{l}"),
                Action::Finish => flow = Flow::Finish,
            }
        }
        Ok(flow)
    }

    fn expected(outcome: &Outcome) -> &'static [&'static str] {
        let unparsed = outcome
            .failure
            .as_ref()
            .is_some_and(|f| matches!(f.kind.as_str(), "bad_command" | "no_trial" | "unknown_task"));
        match outcome.command.as_str() {
            "reset" if outcome.ok => {
                &[oracle_port::TASK, oracle_port::GROUND_TRUTH, oracle_port::OCCUPANCY, oracle_port::BASE_POSE]
            }
            "move_base" | "execute" | "observe" if !unparsed => &[oracle_port::OCCUPANCY, oracle_port::BASE_POSE],
            _ => &[],
        }
    }

    fn try_reply(&mut self, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        let Some(outcome) = &self.pending else { return Ok(Flow::Continue) };
        if !Self::expected(outcome).iter().all(|n| self.fresh.contains_key(n)) {
            return Ok(Flow::Continue);
        }
        let outcome = self.pending.take().expect("checked");
        fn dec<M: Decode>(f: &BTreeMap<&'static str, Vec<u8>>, n: &str) -> Result<Option<M>, OperatorError> {
            f.get(n).map(|b| M::decode_body(b).map_err(|e| failed(format!("`{n}`: {e}")))).transpose()
        }
        let reply = SimReply {
            grid: dec(&self.fresh, oracle_port::OCCUPANCY)?,
            base_pose: dec(&self.fresh, oracle_port::BASE_POSE)?,
            task: dec(&self.fresh, oracle_port::TASK)?,
            truth: dec(&self.fresh, oracle_port::GROUND_TRUTH)?,
            outcome,
        };
        let actions = self.core.on_reply(reply);
        self.run(actions, ctx)
    }
}

impl Operator for OracleOp {
    fn on_start(&mut self, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if let Some(p) = &self.report_path {
            if let Some(dir) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
                std::fs::create_dir_all(dir).map_err(|e| failed(format!("creating {}: {e}", dir.display())))?;
            }
            self.report = Some(std::fs::File::create(p).map_err(|e| failed(format!("creating {}: {e}", p.display())))?);
        }
        let actions = self.core.start();
        self.run(actions, ctx)
    }

    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        // The other parts of a reply are kept as bytes, decoded once the reply is complete.
        let part = match msg.input {
            oracle_port::OUTCOME => {
                self.pending = Some(msg.decode()?);
                return self.try_reply(ctx);
            }
            oracle_port::TASK => oracle_port::TASK,
            oracle_port::GROUND_TRUTH => oracle_port::GROUND_TRUTH,
            oracle_port::OCCUPANCY => oracle_port::OCCUPANCY,
            oracle_port::BASE_POSE => oracle_port::BASE_POSE,
            other => return Err(failed(format!("{} has no input `{other}`", Self::NAME))),
        };
        self.fresh.insert(part, msg.body.to_vec());
        self.try_reply(ctx)
    }

    fn on_upstream_closed(&mut self, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if self.core.is_done() {
            Ok(Flow::Finish)
        } else {
            Err(failed("the simulator's outputs ended before the oracle was done"))
        }
    }
}

impl BuiltinOperator for OracleOp {
    const NAME: &'static str = "manipulation-oracle";
    const SUMMARY: &'static str = "the manipulation stack's ceiling: searches base poses around each step's target, validates them, executes the best in the simulator (and measures the validator against the simulator's judge)";
    type Config = OracleConfig;

    fn ports(_config: &OracleConfig) -> Ports {
        Ports::new()
            .input::<Outcome>(oracle_port::OUTCOME)
            .input::<Task>(oracle_port::TASK)
            .input::<GroundTruth>(oracle_port::GROUND_TRUTH)
            .input::<OccupancyGrid>(oracle_port::OCCUPANCY)
            .input::<Pose2>(oracle_port::BASE_POSE)
            .output(&oracle_port::SIM_COMMAND)
    }

    fn new(config: OracleConfig) -> Result<Self, ConfigError> {
        let urdf_configured = config.validator.urdf_path.is_some();
        let validator = Validator::new(config.validator.clone()).map_err(|e| {
            // A URDF found through the environment ($TIAGO_URDF, the venv) is no field's fault.
            let of_the_field = urdf_configured || matches!(e, ModelError::Config(_));
            let e = e.into_config_error(urdf_configured);
            if of_the_field { e.within("validator") } else { e }
        })?;
        let report_path = config.report_file.clone();
        Ok(OracleOp {
            core: OracleCore::new(config, validator),
            report: None,
            report_path,
            pending: None,
            fresh: BTreeMap::new(),
        })
    }
}

/// Registers `manipulation-oracle`.
pub fn register(r: &mut dataflow_api::Registry) {
    r.add::<OracleOp>();
}

#[cfg(test)]
mod tests {
    use super::*;
    use dataflow_api::operator::validated_config;

    #[test]
    fn config_rules_name_the_offending_field() {
        let cases = [
            (serde_json::json!({"search": {"spacing_m": 0.0}}), "search.spacing_m"),
            (serde_json::json!({"search": {"radius_m": -1.0}}), "search.radius_m"),
            (serde_json::json!({"search": {"clearance_m": -0.1}}), "search.clearance_m"),
            (serde_json::json!({"search": {"separation_m": -0.1}}), "search.separation_m"),
            (serde_json::json!({"search": {"yaw_offsets_deg": []}}), "search.yaw_offsets_deg"),
            (serde_json::json!({"search": {"executions": 0}}), "search.executions"),
            (serde_json::json!({"agreement": {"min_radius_m": -0.5}}), "agreement.min_radius_m"),
            (serde_json::json!({"agreement": {"min_radius_m": 1.0, "max_radius_m": 1.0}}), "agreement.max_radius_m"),
            (serde_json::json!({"validator": {"max_joint_step": 0.0}}), "validator.max_joint_step"),
        ];
        for (value, path) in cases {
            let e = validated_config::<OracleConfig>(&value).expect_err(&value.to_string());
            assert_eq!(e.path, path, "{value}: {e}");
        }
        // JSON has no NaN or infinity: the finite rules are checked on a config built here.
        let mut c = OracleConfig::default();
        c.search.yaw_offsets_deg[1] = f64::INFINITY;
        assert_eq!(c.validate().unwrap_err().path, "search.yaw_offsets_deg[1]");
        let mut c = OracleConfig::default();
        c.agreement.max_turn_deg = f64::NAN;
        assert_eq!(c.validate().unwrap_err().path, "agreement.max_turn_deg");
        // No `config:` is the default config, which validates.
        assert_eq!(validated_config::<OracleConfig>(&serde_json::Value::Null).unwrap(), OracleConfig::default());
    }
}
