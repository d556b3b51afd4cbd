//! The pure state machine of the episode executor: no transport, no I/O. The operator
//! ([`crate::operator`]) turns messages into [`Event`]s and carries out the [`Action`]s.
//!
//! One trial: `reset` -> for each step of the task, in order: coarse navigation to p_t ->
//! `move_base` to its goal -> the method runs on the new observation (the operator forwards the
//! frames) -> `BasePlacement` -> `move_base` to it -> IK validation at the pose the simulator
//! reports -> `execute` -> the simulator's judgement. The first failure ends the trial with a
//! FAIL report naming the stage and the cause; a trial succeeds only if every step does.
//! After the last episode: `shutdown`, then [`Action::Finish`] once the bridge has answered.
//!
//! The IK validator is stateless: each [`ValidationRequest`] carries the step, the objects the
//! steps act on, the judge's settings, where the arm starts and what the hand holds. The core
//! keeps the last two across the steps of a trial: after a step executed successfully the arm
//! stands at the last waypoint of the trajectory it executed, and the hand holds what the
//! validation said it would hold (`held_after`: the object after a pick, nothing after a place
//! or an opening). At a trial's start both are `None` (the validator's tucked home, empty hand).

use std::collections::BTreeMap;

use dataflow_api::messages::executor::{StepReport, TrialReport};
use dataflow_api::messages::kinematics::{HeldObject, ValidationRequest, ValidationResult};
use dataflow_api::messages::planning::{BasePlacement, NavigationOutcome, NavigationPlan, PlacementOutcome};
use dataflow_api::messages::sensor::Pose2;
use dataflow_api::messages::sim::{ArmTrajectory, GroundTruth, Outcome, SimCommand, Task};
use dataflow_api::messages::vlm::{DirectionDecision, PointChoice};
use dataflow_api::{ConfigError, Validate};
use serde::{Deserialize, Serialize};

/// One trial to run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Episode {
    pub task: String,
    pub trial: u32,
}

impl Validate for Episode {
    fn validate(&self) -> Result<(), ConfigError> {
        // Which tasks exist is the simulator's to say (it answers `unknown_task`), but an empty
        // name is never one.
        if self.task.is_empty() {
            return Err(ConfigError::at("task", "the task name is empty"));
        }
        Ok(())
    }
}

/// The paper's five tasks, in the order of its Table 1.
pub const TASKS: [&str; 5] = ["throw_can", "move_pot", "mug_on_shelf", "open_cabinet", "open_dishwasher"];

/// Trial 0 of each of the five tasks.
pub fn default_episodes() -> Vec<Episode> {
    TASKS.iter().map(|t| Episode { task: t.to_string(), trial: 0 }).collect()
}

/// A simulator reply: its outcome and what came with it (the operator waits for every frame
/// of the reply before it hands the outcome over).
#[derive(Debug, Clone, Default)]
pub struct Reply {
    pub outcome: Option<Outcome>,
    /// The base pose the bridge published with the reply.
    pub base_pose: Option<Pose2>,
    /// With a `reset`: the trial's task and ground truth.
    pub task: Option<Task>,
    pub truth: Option<GroundTruth>,
    /// Pixels per object name in the reply's segmentation (to tell whether the target is in view).
    pub visible_pixels: BTreeMap<String, u64>,
}

/// What the executor reacts to.
#[derive(Debug, Clone)]
pub enum Event {
    Start,
    Sim(Reply),
    Navigation(NavigationPlan),
    Direction(DirectionDecision),
    Point(PointChoice),
    Placement(BasePlacement),
    Validation(ValidationResult),
}

/// What the operator must do.
#[derive(Debug, Clone, PartialEq)]
pub enum Action {
    /// Send a command to the simulator bridge.
    Command(SimCommand),
    /// Ask coarse navigation for a path from the latest observation's pose to `target` (p_t).
    Navigate { target: [f64; 2] },
    /// Forward the latest observation to the method's operators, and give the IK validator its
    /// obstacle map (sent now, well before the request, so it is there first).
    /// `object_center` is the step's object position (the Object Center baselines' target).
    RunMethod { object_center: [f64; 2] },
    /// Ask the IK validator whether the arm can do the step from the reported base pose
    /// (boxed: the step's truth and objects are large beside the other actions).
    Validate { request: Box<ValidationRequest> },
    /// A trial ended: print `report.line` and publish the report.
    Report(TrialReport),
    /// Every episode is done and the bridge has stopped.
    Finish,
    /// Something worth a line on stderr (ignored stale messages and the like).
    Log(String),
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    Idle,
    Resetting,
    Navigating {
        target: [f64; 2],
        attempts: u32,
    },
    MovingToGoal,
    Placing,
    MovingToPlacement {
        pose: Pose2,
    },
    /// Waiting for the answer to validation request `request` about base pose `pose`.
    Validating {
        request: u64,
        pose: Pose2,
    },
    /// Waiting for the simulator's judgement of a validated trajectory; on success the arm ends
    /// at `end_configuration` (its last waypoint) holding `held_after`.
    Executing {
        end_configuration: Vec<f64>,
        held_after: Option<HeldObject>,
    },
    ShuttingDown,
    Done,
}

/// The executor's state.
#[derive(Debug)]
pub struct EpisodeExecutor {
    episodes: Vec<Episode>,
    next_episode: usize,
    /// Minimum pixels of the step's object in view for the method to run (fewer: FAIL).
    min_target_pixels: u64,
    /// Coarse-navigation requests re-sent when a plan starts from a stale pose.
    navigation_retries: u32,
    /// Whether each step starts with coarse navigation (the paper's setup for every method but
    /// Object Center + A*/RRT*, which plan from wherever the robot is).
    coarse_navigation: bool,
    request_id: u64,
    /// The id of the command in flight.
    pending_request: Option<u64>,
    phase: Phase,
    episode: Option<Episode>,
    task: Option<Task>,
    truth: Option<GroundTruth>,
    base_pose: Option<Pose2>,
    step: usize,
    steps: Vec<StepReport>,
    direction: Option<DirectionDecision>,
    simulated_vlm: bool,
    /// The id of the last validation request (counts over the executor's life, so a result of
    /// an earlier trial can never pass for the awaited one).
    validation_request: u64,
    /// Where the arm starts the next step (chain order); `None`: the validator's tucked home.
    start_configuration: Option<Vec<f64>>,
    /// What the hand holds at the next step.
    held: Option<HeldObject>,
}

/// Where the executor is, for naming the images it saves.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct StepLabel {
    pub task: String,
    pub trial: u32,
    pub step: u32,
}

impl EpisodeExecutor {
    pub fn new(episodes: Vec<Episode>, min_target_pixels: u64, navigation_retries: u32) -> Self {
        EpisodeExecutor {
            episodes,
            next_episode: 0,
            min_target_pixels,
            navigation_retries,
            coarse_navigation: true,
            request_id: 0,
            pending_request: None,
            phase: Phase::Idle,
            episode: None,
            task: None,
            truth: None,
            base_pose: None,
            step: 0,
            steps: Vec::new(),
            direction: None,
            simulated_vlm: false,
            validation_request: 0,
            start_configuration: None,
            held: None,
        }
    }

    /// Without coarse navigation each step goes to the method on the current observation,
    /// with no visibility check (for methods that do not perceive the object, Object Center).
    pub fn without_coarse_navigation(mut self) -> Self {
        self.coarse_navigation = false;
        self
    }

    /// The step the method is working on (while it is placing the base), for image names.
    pub fn placing(&self) -> Option<StepLabel> {
        match (&self.phase, &self.episode) {
            (Phase::Placing, Some(e)) => {
                Some(StepLabel { task: e.task.clone(), trial: e.trial, step: self.step as u32 })
            }
            _ => None,
        }
    }

    pub fn is_done(&self) -> bool {
        self.phase == Phase::Done
    }

    pub fn handle(&mut self, event: Event) -> Vec<Action> {
        let mut out = Vec::new();
        match event {
            Event::Start => {
                if self.phase == Phase::Idle {
                    self.next_trial(&mut out);
                }
            }
            Event::Sim(reply) => self.on_reply(reply, &mut out),
            Event::Navigation(plan) => self.on_navigation(plan, &mut out),
            Event::Direction(d) => {
                if self.phase == Phase::Placing {
                    self.simulated_vlm |= d.simulated;
                    self.direction = Some(d);
                } else {
                    out.push(Action::Log(format!(
                        "direction decision for step {} outside a placement: ignored",
                        d.step
                    )));
                }
            }
            Event::Point(p) => {
                if self.phase == Phase::Placing {
                    self.simulated_vlm |= p.simulated;
                }
            }
            Event::Placement(p) => self.on_placement(p, &mut out),
            Event::Validation(v) => self.on_validation(v, &mut out),
        }
        out
    }

    fn command(&mut self, make: impl FnOnce(u64) -> SimCommand, out: &mut Vec<Action>) {
        self.request_id += 1;
        self.pending_request = Some(self.request_id);
        out.push(Action::Command(make(self.request_id)));
    }

    fn next_trial(&mut self, out: &mut Vec<Action>) {
        self.task = None;
        self.truth = None;
        self.step = 0;
        self.steps.clear();
        self.direction = None;
        self.simulated_vlm = false;
        // Every trial starts from the simulator's reset: arm at home, hand empty.
        self.start_configuration = None;
        self.held = None;
        match self.episodes.get(self.next_episode).cloned() {
            Some(e) => {
                self.next_episode += 1;
                self.phase = Phase::Resetting;
                let (task, trial) = (e.task.clone(), e.trial);
                self.episode = Some(e);
                self.command(|request_id| SimCommand::Reset { request_id, task, trial }, out);
            }
            None => {
                self.episode = None;
                self.phase = Phase::ShuttingDown;
                self.command(|request_id| SimCommand::Shutdown { request_id }, out);
            }
        }
    }

    fn current_report(&mut self) -> &mut StepReport {
        if self.steps.len() <= self.step {
            let object =
                self.task.as_ref().and_then(|t| t.steps.get(self.step)).map(|s| s.object.clone()).unwrap_or_default();
            self.steps.push(StepReport {
                step: self.step as u32,
                object,
                navigation_goal: None,
                base_pose: None,
                ik: None,
                measured: BTreeMap::new(),
                success: false,
                failure: None,
            });
        }
        &mut self.steps[self.step]
    }

    /// Ends the trial with a failure at the current step; `kind` is the report's `failure_kind`.
    fn fail(&mut self, kind: &str, reason: String, out: &mut Vec<Action>) {
        if self.task.is_some() {
            self.current_report().failure = Some(reason.clone());
        }
        self.finish_trial(Some((kind.to_string(), reason)), out);
    }

    fn finish_trial(&mut self, failure: Option<(String, String)>, out: &mut Vec<Action>) {
        let episode = self.episode.clone().expect("a trial is running");
        let success = failure.is_none();
        let (failure_kind, failure) = match failure {
            Some((kind, reason)) => (kind, Some(reason)),
            None => (String::new(), None),
        };
        let reason = failure
            .map(|f| if self.task.is_some() { format!("step {}: {f}", self.step) } else { f })
            .unwrap_or_default();
        let report = TrialReport {
            task: episode.task.clone(),
            trial: episode.trial,
            success,
            line: trial_line(&episode, &self.steps, success, &reason, self.simulated_vlm),
            reason,
            failure_kind,
            steps: self.steps.clone(),
            simulated_vlm: self.simulated_vlm,
        };
        out.push(Action::Report(report));
        self.next_trial(out);
    }

    fn start_step(&mut self, out: &mut Vec<Action>) {
        let task = self.task.as_ref().expect("task known after reset");
        let target = task.steps[self.step].position;
        self.direction = None;
        self.current_report();
        if !self.coarse_navigation {
            self.phase = Phase::Placing;
            out.push(Action::RunMethod { object_center: target });
            return;
        }
        self.phase = Phase::Navigating { target, attempts: 0 };
        out.push(Action::Navigate { target });
    }

    fn on_reply(&mut self, reply: Reply, out: &mut Vec<Action>) {
        let Some(outcome) = reply.outcome else { return };
        if Some(outcome.request_id) != self.pending_request {
            out.push(Action::Log(format!(
                "outcome of request {} ({}) is not the one awaited: ignored",
                outcome.request_id, outcome.command
            )));
            return;
        }
        self.pending_request = None;
        if let Some(p) = reply.base_pose {
            self.base_pose = Some(p);
        }
        let refused = |o: &Outcome| match &o.failure {
            Some(f) => format!("{}: {}", f.kind, f.detail),
            None => "refused without a reason".to_string(),
        };
        match self.phase.clone() {
            Phase::Resetting => {
                if !outcome.ok {
                    return self.fail("reset", format!("reset refused: {}", refused(&outcome)), out);
                }
                let (Some(task), Some(truth)) = (reply.task, reply.truth) else {
                    return self.fail("reset", "reset: the bridge sent no task or ground truth".into(), out);
                };
                if task.steps.is_empty() || truth.steps.len() != task.steps.len() {
                    return self.fail(
                        "reset",
                        format!("reset: task has {} steps, ground truth {}", task.steps.len(), truth.steps.len()),
                        out,
                    );
                }
                self.task = Some(task);
                self.truth = Some(truth);
                self.step = 0;
                self.start_step(out);
            }
            Phase::MovingToGoal => {
                if !outcome.ok {
                    return self.fail(
                        "navigation",
                        format!("coarse navigation goal refused by the simulator: {}", refused(&outcome)),
                        out,
                    );
                }
                let object = self.task.as_ref().expect("task").steps[self.step].object.clone();
                let pixels = reply.visible_pixels.get(&object).copied().unwrap_or(0);
                if pixels < self.min_target_pixels {
                    return self.fail(
                        "not_in_view",
                        format!("`{object}` not in view after coarse navigation ({pixels} px < {} px): the method cannot run", self.min_target_pixels),
                        out,
                    );
                }
                self.phase = Phase::Placing;
                let object_center = self.task.as_ref().expect("task").steps[self.step].position;
                out.push(Action::RunMethod { object_center });
            }
            Phase::MovingToPlacement { pose } => {
                if !outcome.ok {
                    return self.fail(
                        "placement_refused",
                        format!("base placement ({}) refused by the simulator: {}", fmt_pose(&pose), refused(&outcome)),
                        out,
                    );
                }
                let at = self.base_pose.unwrap_or(pose);
                let request = self.validation_request(at);
                self.phase = Phase::Validating { request: request.request, pose: at };
                out.push(Action::Validate { request: Box::new(request) });
            }
            Phase::Executing { end_configuration, held_after } => {
                let report = self.current_report();
                report.measured = outcome.measured.clone();
                if !outcome.ok {
                    return self.fail("execute_refused", format!("execute refused: {}", refused(&outcome)), out);
                }
                if outcome.success != Some(true) {
                    let why = outcome
                        .failure
                        .as_ref()
                        .map(|f| format!("{}: {}", f.kind, f.detail))
                        .unwrap_or_else(|| "success test not passed".into());
                    let kind = format!("execution_{}", outcome.failure.as_ref().map_or("failed", |f| f.kind.as_str()));
                    return self.fail(&kind, format!("execution failed: {why}"), out);
                }
                self.current_report().success = true;
                self.start_configuration = Some(end_configuration);
                self.held = held_after;
                self.step += 1;
                if self.step < self.task.as_ref().expect("task").steps.len() {
                    self.start_step(out);
                } else {
                    self.step -= 1;
                    self.finish_trial(None, out);
                }
            }
            Phase::ShuttingDown => {
                self.phase = Phase::Done;
                out.push(Action::Finish);
            }
            other => out.push(Action::Log(format!("outcome of `{}` in phase {other:?}: ignored", outcome.command))),
        }
    }

    fn on_navigation(&mut self, plan: NavigationPlan, out: &mut Vec<Action>) {
        let Phase::Navigating { target, attempts } = self.phase.clone() else {
            out.push(Action::Log(format!("navigation plan {} outside navigation: ignored", plan.request)));
            return;
        };
        // The target travels as f32 points.
        let same_target = (plan.target[0] - target[0]).abs() < 1e-4 && (plan.target[1] - target[1]).abs() < 1e-4;
        if !same_target {
            out.push(Action::Log(format!("navigation plan {} is for another target: ignored", plan.request)));
            return;
        }
        if plan.start.is_some() && plan.start != self.base_pose {
            // Planned from an older pose (the new one had not arrived yet): ask again.
            if attempts < self.navigation_retries {
                self.phase = Phase::Navigating { target, attempts: attempts + 1 };
                out.push(Action::Log(format!(
                    "navigation plan {} started from a stale pose: asking again",
                    plan.request
                )));
                out.push(Action::Navigate { target });
                return;
            }
            return self.fail(
                "navigation",
                format!("coarse navigation planned from a stale pose {} times", attempts + 1),
                out,
            );
        }
        match plan.outcome {
            NavigationOutcome::Reached(path) => {
                let goal = path.goal;
                self.current_report().navigation_goal = Some(goal);
                self.phase = Phase::MovingToGoal;
                self.command(|request_id| SimCommand::MoveBase { request_id, pose: goal }, out);
            }
            NavigationOutcome::Failed(f) => {
                self.fail("navigation", format!("coarse navigation failed: {:?}: {}", f.kind, f.detail), out)
            }
        }
    }

    fn on_placement(&mut self, placement: BasePlacement, out: &mut Vec<Action>) {
        if self.phase != Phase::Placing {
            out.push(Action::Log(format!("placement {} outside a placement: ignored", placement.optimisation)));
            return;
        }
        match placement.outcome {
            PlacementOutcome::Placed(placed) => {
                let pose = placed.pose;
                self.current_report().base_pose = Some(pose);
                self.phase = Phase::MovingToPlacement { pose };
                self.command(|request_id| SimCommand::MoveBase { request_id, pose }, out);
            }
            PlacementOutcome::Failed(f) => {
                let mut reason = format!("base placement failed: {:?}: {}", f.kind, f.detail);
                let mut kind = "placement";
                if let Some(d) = self.direction.as_ref().filter(|d| d.skip_trial) {
                    reason = format!("no approach direction (VLM votes {:?}, {:?}); {reason}", d.votes, d.outcome);
                    kind = dataflow_api::messages::executor::FAILURE_NO_DIRECTION;
                }
                self.fail(kind, reason, out);
            }
        }
    }

    fn on_validation(&mut self, result: ValidationResult, out: &mut Vec<Action>) {
        let Phase::Validating { request, pose } = self.phase.clone() else {
            out.push(Action::Log(format!("IK result of request {} outside validation: ignored", result.request)));
            return;
        };
        if result.request != request {
            out.push(Action::Log(format!(
                "IK result of request {} ({}) while waiting for request {request} ({}): ignored",
                result.request,
                fmt_pose(&result.base_pose),
                fmt_pose(&pose)
            )));
            return;
        }
        let trajectory = match (result.ok, result.trajectory) {
            (true, Some(trajectory)) => trajectory,
            (true, None) => {
                self.current_report().ik = Some("failed no trajectory".into());
                return self.fail("ik_no_trajectory", "IK validation failed: ok without a trajectory".into(), out);
            }
            (false, _) => {
                let validator_kind = result
                    .failure
                    .as_ref()
                    .and_then(|f| serde_json::to_value(f.kind).ok())
                    .and_then(|v| v.as_str().map(String::from));
                let why = match &result.failure {
                    Some(f) => format!("{}: {}", validator_kind.as_deref().unwrap_or_default(), f.detail),
                    None => "no failure given".into(),
                };
                self.current_report().ik = Some(format!("failed {why}"));
                return self.fail(
                    &format!("ik_{}", validator_kind.as_deref().unwrap_or("no_trajectory")),
                    format!("IK validation failed: {why}"),
                    out,
                );
            }
        };
        // The next step starts where this trajectory ends, so it must say where that is.
        let end_configuration = match end_configuration(&trajectory, result.yaw_offset_rad) {
            Ok(end) => end,
            Err(why) => {
                self.current_report().ik = Some(format!("failed bad trajectory: {why}"));
                return self.fail("ik_bad_trajectory", format!("IK validation returned a bad trajectory: {why}"), out);
            }
        };
        self.current_report().ik = Some(ik_ok_summary(result.grasp_index, result.yaw_offset_rad));
        let step = self.step as u32;
        self.phase = Phase::Executing { end_configuration, held_after: result.held_after };
        self.command(|request_id| SimCommand::Execute { request_id, step, trajectory }, out);
    }

    /// The question to the validator about the current step at base pose `at`, with the arm's
    /// situation as the steps before left it.
    fn validation_request(&mut self, at: Pose2) -> ValidationRequest {
        let truth = self.truth.as_ref().expect("truth known after reset");
        self.validation_request += 1;
        ValidationRequest {
            request: self.validation_request,
            base_pose: at,
            step_index: self.step as u32,
            step: truth.steps[self.step].clone(),
            objects: truth.objects.clone(),
            judge: truth.judge,
            start_configuration: self.start_configuration.clone(),
            held: self.held.clone(),
        }
    }
}

/// Why an accepted validation result cannot be executed and followed by the next step.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BadValidationResult {
    #[error("no waypoints")]
    NoWaypoints,
    #[error("no joint names")]
    NoJointNames,
    #[error("waypoint {waypoint} has {positions} positions for {joints} joints")]
    PositionCount { waypoint: usize, positions: usize, joints: usize },
    #[error("waypoint {waypoint}: `{joint}` is {value}")]
    NotFinite { waypoint: usize, joint: String, value: f64 },
    #[error("yaw offset {0}")]
    YawOffset(f64),
}

/// Where the arm stands after an accepted trajectory (its last waypoint's positions, in the
/// trajectory's joint order), after checking that the result is well formed: at least one
/// waypoint, every waypoint with one finite position per joint name, a finite yaw offset.
pub fn end_configuration(t: &ArmTrajectory, yaw_offset_rad: f64) -> Result<Vec<f64>, BadValidationResult> {
    let Some(last) = t.waypoints.last() else { return Err(BadValidationResult::NoWaypoints) };
    if t.joint_names.is_empty() {
        return Err(BadValidationResult::NoJointNames);
    }
    for (i, w) in t.waypoints.iter().enumerate() {
        if w.positions.len() != t.joint_names.len() {
            return Err(BadValidationResult::PositionCount {
                waypoint: i,
                positions: w.positions.len(),
                joints: t.joint_names.len(),
            });
        }
        if let Some(j) = w.positions.iter().position(|p| !p.is_finite()) {
            return Err(BadValidationResult::NotFinite {
                waypoint: i,
                joint: t.joint_names[j].clone(),
                value: w.positions[j],
            });
        }
    }
    if !yaw_offset_rad.is_finite() {
        return Err(BadValidationResult::YawOffset(yaw_offset_rad));
    }
    Ok(last.positions.clone())
}

/// The IK part of a trial line for an accepted step: the grasp used (if the step has grasps)
/// and, when nonzero, the turn about the vertical: `ok (grasp 0, yaw +15 deg)`.
pub fn ik_ok_summary(grasp_index: Option<u32>, yaw_offset_rad: f64) -> String {
    let mut parts = Vec::new();
    if let Some(g) = grasp_index {
        parts.push(format!("grasp {g}"));
    }
    if yaw_offset_rad != 0.0 {
        let deg = yaw_offset_rad.to_degrees();
        // Whole degrees as "+15"; a turn that is not a whole degree keeps one decimal.
        let yaw = if (deg - deg.round()).abs() < 0.05 && deg.round() != 0.0 {
            format!("{deg:+.0}")
        } else {
            format!("{deg:+.1}")
        };
        parts.push(format!("yaw {yaw} deg"));
    }
    if parts.is_empty() { "ok".into() } else { format!("ok ({})", parts.join(", ")) }
}

pub fn fmt_pose(p: &Pose2) -> String {
    format!("({:.3}, {:.3}, {:.1} deg)", p.x, p.y, p.yaw.to_degrees())
}

fn fmt_measured(m: &BTreeMap<String, f64>) -> String {
    let keys = ["lift_height_m", "opening_m", "distance_to_target_m"];
    let parts: Vec<String> = keys.iter().filter_map(|k| m.get(*k).map(|v| format!("{k}={v:.3}"))).collect();
    if parts.is_empty() { "-".into() } else { parts.join(" ") }
}

/// The one line of a trial.
pub fn trial_line(e: &Episode, steps: &[StepReport], success: bool, reason: &str, simulated_vlm: bool) -> String {
    let mut line = format!("TASK {} trial {}", e.task, e.trial);
    for s in steps {
        line.push_str(&format!(
            " | step {} {}: base {} ik {} outcome {}",
            s.step,
            s.object,
            s.base_pose.as_ref().map_or("-".into(), fmt_pose),
            s.ik.as_deref().unwrap_or("-"),
            if s.success { format!("success {}", fmt_measured(&s.measured)) } else { fmt_measured(&s.measured) },
        ));
    }
    if success {
        line.push_str(" | SUCCESS");
    } else {
        line.push_str(&format!(" | FAIL: {reason}"));
    }
    if simulated_vlm {
        line.push_str(" [vlm: simulated]");
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;
    use dataflow_api::messages::kinematics::{ValidationFailure, ValidationFailureKind};
    use dataflow_api::messages::planning::{
        PathPlanner, Placed, PlacementMethod, PlannedPath, PlanningFailure, PlanningFailureKind,
    };
    use dataflow_api::messages::sensor::Pose3;
    use dataflow_api::messages::sim::{
        ArmWaypoint, Failure, GripperAction, JudgeSettings, ObjectGeometry, StepTruth, TaskStep,
    };
    use dataflow_api::messages::vlm::DirectionOutcome;

    const POSE: Pose3 = Pose3 { translation: [1.0, 0.0, 0.8], rotation_xyzw: [0.0, 0.0, 0.0, 1.0] };

    fn task(objects: &[&str]) -> Task {
        Task {
            task: "t".into(),
            trial: 0,
            seed: 1,
            instruction: "do it".into(),
            steps: objects
                .iter()
                .enumerate()
                .map(|(i, o)| TaskStep {
                    object: o.to_string(),
                    sub_instruction: o.to_string(),
                    position: [i as f64, 1.0],
                })
                .collect(),
        }
    }

    fn truth(objects: &[&str]) -> GroundTruth {
        let steps = objects
            .iter()
            .enumerate()
            .map(|(i, o)| StepTruth {
                object: o.to_string(),
                part: "p".into(),
                primitive: if i == 0 { "pick".into() } else { "place".into() },
                approach_yaw: 0.0,
                affordance_point: [0.0; 3],
                object_pose: POSE,
                grasps: if i == 0 { vec![POSE] } else { vec![] },
                motion: if i == 0 { vec![POSE, POSE] } else { vec![] },
                free_axis_rotation: false,
                free_yaw: i > 0,
                held: (i > 0).then(|| objects[0].to_string()),
                release: if i == 0 { vec![] } else { vec![POSE, POSE] },
                reference_base: None,
            })
            .collect();
        let objects = vec![ObjectGeometry {
            name: objects[0].to_string(),
            pose: POSE,
            movable: true,
            parts: vec![],
            articulation: None,
        }];
        GroundTruth { task: "t".into(), trial: 0, steps, objects, judge: JUDGE }
    }

    const JUDGE: JudgeSettings = JudgeSettings { contact_tolerance_m: 0.005, joint_step: 0.03 };

    /// What the hand holds after picking `object`.
    fn held(object: &str) -> HeldObject {
        HeldObject {
            object: object.into(),
            tool_from_object: Pose3 { translation: [0.0, 0.0, 0.05], rotation_xyzw: [0.0, 0.0, 0.0, 1.0] },
        }
    }

    fn outcome(id: u64, command: &str, ok: bool, success: Option<bool>) -> Outcome {
        Outcome {
            request_id: id,
            command: command.into(),
            ok,
            success,
            failure: (!ok || success == Some(false))
                .then(|| Failure { kind: "base_collision".into(), detail: "x".into() }),
            measured: BTreeMap::from([("lift_height_m".to_string(), 0.15)]),
        }
    }

    fn reply(o: Outcome, pose: Pose2, objects: &[&str], pixels: u64) -> Event {
        let reset = o.command == "reset";
        Event::Sim(Reply {
            outcome: Some(o),
            base_pose: Some(pose),
            task: reset.then(|| task(objects)),
            truth: reset.then(|| truth(objects)),
            visible_pixels: objects.iter().map(|o| (o.to_string(), pixels)).collect(),
        })
    }

    fn last_request(actions: &[Action]) -> u64 {
        actions
            .iter()
            .rev()
            .find_map(|a| match a {
                Action::Command(SimCommand::Reset { request_id, .. })
                | Action::Command(SimCommand::MoveBase { request_id, .. })
                | Action::Command(SimCommand::Execute { request_id, .. })
                | Action::Command(SimCommand::Observe { request_id })
                | Action::Command(SimCommand::Shutdown { request_id }) => Some(*request_id),
                _ => None,
            })
            .expect("a command")
    }

    fn plan(target: [f64; 2], start: Pose2, goal: Option<Pose2>) -> Event {
        Event::Navigation(NavigationPlan {
            request: 1,
            planner: PathPlanner::Astar,
            label: "coarse_navigation".into(),
            start: Some(start),
            target,
            outcome: match goal {
                Some(goal) => {
                    NavigationOutcome::Reached(PlannedPath { goal, waypoints: vec![], length_m: 1.0, effort: 1 })
                }
                None => NavigationOutcome::Failed(PlanningFailure {
                    kind: PlanningFailureKind::GoalUnreachable,
                    detail: "walled in".into(),
                }),
            },
        })
    }

    fn placement(pose: Option<Pose2>) -> Event {
        Event::Placement(BasePlacement {
            optimisation: 1,
            method: PlacementMethod::CoarseToFine,
            label: "ours".into(),
            affordance_point: Some([0.0, 0.0]),
            rounds_done: 4,
            outcome: match pose {
                Some(pose) => PlacementOutcome::Placed(Placed {
                    pose,
                    kept: vec![1, 2, 3],
                    dropped: vec![4, 5],
                    fallback: None,
                    affordance_point_in_x_free: false,
                }),
                None => PlacementOutcome::Failed(PlanningFailure {
                    kind: PlanningFailureKind::NoFreeCellWithinRadius,
                    detail: "no free cell".into(),
                }),
            },
        })
    }

    /// A validated trajectory whose last waypoint has every joint at `end`.
    fn trajectory(end: f64) -> ArmTrajectory {
        let w = |p: f64, g: Option<GripperAction>, attach: Option<&str>| ArmWaypoint {
            positions: vec![p; 8],
            gripper: g,
            attach: attach.map(String::from),
            detach: false,
        };
        ArmTrajectory {
            joint_names: vec!["j".into(); 8],
            waypoints: vec![
                w(0.0, Some(GripperAction::Open), None),
                w(0.1, Some(GripperAction::Close), Some("can")),
                w(end, None, None),
            ],
        }
    }

    fn result(request: u64, ok: bool, end: f64, held_after: Option<HeldObject>) -> ValidationResult {
        ValidationResult {
            request,
            yaw_offset_rad: 0.0,
            held_after,
            base_pose: PLACE,
            step: 0,
            ok,
            trajectory: ok.then(|| trajectory(end)),
            grasp_index: ok.then_some(0),
            failure: (!ok).then(|| ValidationFailure {
                kind: ValidationFailureKind::OutOfReach,
                waypoint: None,
                waypoint_label: None,
                link: None,
                other: None,
                detail: "1.4 m away".into(),
                self_collision: false,
            }),
            checked_configurations: 10,
        }
    }

    fn validation(request: u64, ok: bool) -> Event {
        Event::Validation(result(request, ok, 0.5, None))
    }

    /// The one action after the move to the placement: the validation request.
    fn validate_request(actions: &[Action]) -> ValidationRequest {
        match actions {
            [Action::Validate { request }] => (**request).clone(),
            _ => panic!("expected a validation request: {actions:?}"),
        }
    }

    /// Drives a step from its navigation request to its validation request; the robot stands
    /// at `start` (the pose of the last reply).
    fn step_to_validation(
        ex: &mut EpisodeExecutor,
        target: [f64; 2],
        start: Pose2,
        objects: &[&str],
    ) -> ValidationRequest {
        let a = ex.handle(plan(target, start, Some(GOAL)));
        let a = ex.handle(reply(outcome(last_request(&a), "move_base", true, None), GOAL, objects, 100));
        assert!(matches!(&a[..], [Action::RunMethod { .. }]), "{a:?}");
        let a = ex.handle(placement(Some(PLACE)));
        validate_request(&ex.handle(reply(outcome(last_request(&a), "move_base", true, None), PLACE, objects, 100)))
    }

    fn reports(actions: &[Action]) -> Vec<TrialReport> {
        actions.iter().filter_map(|a| if let Action::Report(r) = a { Some(r.clone()) } else { None }).collect()
    }

    const START: Pose2 = Pose2 { x: 0.0, y: 0.0, yaw: 0.0 };
    const GOAL: Pose2 = Pose2 { x: 0.5, y: 0.5, yaw: 1.0 };
    const PLACE: Pose2 = Pose2 { x: 0.7, y: 0.6, yaw: 1.2 };

    /// Runs a pick-and-place trial to the end, then the shutdown. The place step's request
    /// starts where the pick's trajectory ended, holding what the pick's result said.
    #[test]
    fn two_step_trial_succeeds_only_after_both_steps_then_shuts_down() {
        let objects = ["can", "bin"];
        let mut ex = EpisodeExecutor::new(vec![Episode { task: "t".into(), trial: 0 }], 50, 2);
        let a = ex.handle(Event::Start);
        let a = ex.handle(reply(outcome(last_request(&a), "reset", true, None), START, &objects, 100));
        assert_eq!(a, vec![Action::Navigate { target: [0.0, 1.0] }]);
        let truth = truth(&objects);
        let mut requests = Vec::new();
        for step in 0..2u32 {
            let target = [step as f64, 1.0];
            let start = if step == 0 { START } else { PLACE };
            let request = step_to_validation(&mut ex, target, start, &objects);
            assert_eq!(ex.placing(), None, "validating, no longer placing");
            assert_eq!(
                (request.base_pose, request.step_index),
                (PLACE, step),
                "the reported pose, the real step index"
            );
            assert_eq!(request.step, truth.steps[step as usize], "the step's truth as is");
            assert_eq!((&request.objects, request.judge), (&truth.objects, JUDGE));
            // The pick ends with every joint at 0.25, holding the can; the place step at 0.75 with an empty hand.
            let (end, held_after) = if step == 0 { (0.25, Some(held("can"))) } else { (0.75, None) };
            let mut r = result(request.request, true, end, held_after);
            if step == 1 {
                (r.grasp_index, r.yaw_offset_rad) = (None, 15f64.to_radians());
            }
            let a = ex.handle(Event::Validation(r));
            let Action::Command(SimCommand::Execute { step: s, trajectory, request_id }) = &a[0] else {
                panic!("{a:?}")
            };
            assert_eq!(*s, step);
            assert_eq!(*trajectory, self::trajectory(end), "the validated trajectory goes to the bridge unchanged");
            requests.push(request);
            let a = ex.handle(reply(outcome(*request_id, "execute", true, Some(true)), PLACE, &objects, 100));
            if step == 0 {
                assert_eq!(a, vec![Action::Navigate { target: [1.0, 1.0] }]);
                assert!(reports(&a).is_empty(), "no verdict after the first of two steps");
            } else {
                let r = reports(&a);
                assert_eq!(r.len(), 1);
                assert!(r[0].success, "{r:?}");
                assert!(r[0].line.ends_with("SUCCESS"), "{}", r[0].line);
                assert!(
                    r[0].line.contains("step 0 can: base (0.700, 0.600, 68.8 deg) ik ok (grasp 0) outcome success"),
                    "{}",
                    r[0].line
                );
                assert!(
                    r[0].line.contains("step 1 bin: base (0.700, 0.600, 68.8 deg) ik ok (yaw +15 deg) outcome success"),
                    "{}",
                    r[0].line
                );
                assert_eq!(r[0].steps.len(), 2);
                let id = last_request(&a);
                assert!(matches!(a.last(), Some(Action::Command(SimCommand::Shutdown { .. }))));
                assert_eq!(ex.handle(reply(outcome(id, "shutdown", true, None), PLACE, &[], 0)), vec![Action::Finish]);
                assert!(ex.is_done());
            }
        }
        // Trial start: home, empty hand. After the pick: its last waypoint, the can as grasped.
        assert_eq!((&requests[0].start_configuration, &requests[0].held), (&None, &None));
        assert_eq!((&requests[1].start_configuration, &requests[1].held), (&Some(vec![0.25; 8]), &Some(held("can"))));
        assert!(requests[1].request > requests[0].request);
    }

    /// A result of another request (a late answer about an earlier pose) does not pass for
    /// the awaited one.
    #[test]
    fn a_stale_validation_result_is_logged_and_ignored() {
        let objects = ["can"];
        let mut ex = EpisodeExecutor::new(vec![Episode { task: "t".into(), trial: 0 }], 50, 2);
        let a = ex.handle(Event::Start);
        ex.handle(reply(outcome(last_request(&a), "reset", true, None), START, &objects, 100));
        let request = step_to_validation(&mut ex, [0.0, 1.0], START, &objects);
        for stale in [request.request - 1, request.request + 1] {
            let a = ex.handle(Event::Validation(result(stale, false, 0.0, None)));
            assert!(
                matches!(&a[..], [Action::Log(l)] if l.contains(&format!("request {stale}")) && l.contains("ignored")),
                "{a:?}"
            );
        }
        // Still waiting: the awaited result goes on to execution.
        let a = ex.handle(validation(request.request, true));
        assert!(matches!(&a[..], [Action::Command(SimCommand::Execute { step: 0, .. })]), "{a:?}");
    }

    /// After a trial that picked something, the next trial starts from home with an empty
    /// hand, and its request ids keep counting.
    #[test]
    fn a_new_trial_starts_from_home_with_an_empty_hand() {
        let objects = ["can", "bin"];
        let episodes = vec![Episode { task: "t".into(), trial: 0 }, Episode { task: "t".into(), trial: 1 }];
        let mut ex = EpisodeExecutor::new(episodes, 50, 2);
        let a = ex.handle(Event::Start);
        ex.handle(reply(outcome(last_request(&a), "reset", true, None), START, &objects, 100));
        let pick = step_to_validation(&mut ex, [0.0, 1.0], START, &objects);
        let a = ex.handle(Event::Validation(result(pick.request, true, 0.25, Some(held("can")))));
        ex.handle(reply(outcome(last_request(&a), "execute", true, Some(true)), PLACE, &objects, 100));
        let place = step_to_validation(&mut ex, [1.0, 1.0], PLACE, &objects);
        assert_eq!(place.held, Some(held("can")));
        // The place step fails: trial 1 starts.
        let a = ex.handle(validation(place.request, false));
        assert!(!reports(&a)[0].success);
        let Some(Action::Command(SimCommand::Reset { trial: 1, request_id, .. })) = a.last() else { panic!("{a:?}") };
        ex.handle(reply(outcome(*request_id, "reset", true, None), PLACE, &objects, 100));
        let first = step_to_validation(&mut ex, [0.0, 1.0], PLACE, &objects);
        assert_eq!((first.start_configuration, first.held, first.step_index), (None, None, 0));
        assert!(first.request > place.request, "{} after {}", first.request, place.request);
    }

    /// A result the next step could not start from fails the trial, naming why.
    #[test]
    fn a_malformed_accepted_result_fails_the_trial() {
        type Spoil = fn(&mut ValidationResult);
        let cases: [(&str, Spoil, &str, &str); 6] = [
            ("no trajectory", |r| r.trajectory = None, "ok without a trajectory", "ik_no_trajectory"),
            ("no waypoints", |r| r.trajectory.as_mut().unwrap().waypoints.clear(), "no waypoints", "ik_bad_trajectory"),
            (
                "short waypoint",
                |r| r.trajectory.as_mut().unwrap().waypoints[2].positions.pop().map_or((), drop),
                "waypoint 2 has 7 positions for 8 joints",
                "ik_bad_trajectory",
            ),
            (
                "NaN joint",
                |r| r.trajectory.as_mut().unwrap().waypoints[1].positions[3] = f64::NAN,
                "waypoint 1: `j` is NaN",
                "ik_bad_trajectory",
            ),
            (
                "no joint names",
                |r| r.trajectory.as_mut().unwrap().joint_names.clear(),
                "no joint names",
                "ik_bad_trajectory",
            ),
            ("NaN yaw", |r| r.yaw_offset_rad = f64::NAN, "yaw offset NaN", "ik_bad_trajectory"),
        ];
        for (name, spoil, expect, kind) in cases {
            let mut ex = EpisodeExecutor::new(vec![Episode { task: "t".into(), trial: 0 }], 50, 2);
            let a = ex.handle(Event::Start);
            ex.handle(reply(outcome(last_request(&a), "reset", true, None), START, &["can"], 100));
            let request = step_to_validation(&mut ex, [0.0, 1.0], START, &["can"]);
            let mut r = result(request.request, true, 0.5, Some(held("can")));
            spoil(&mut r);
            let r = reports(&ex.handle(Event::Validation(r)));
            assert_eq!(r.len(), 1, "{name}");
            assert!(!r[0].success && r[0].reason.contains(expect), "{name}: {}", r[0].reason);
            assert_eq!(r[0].failure_kind, kind, "{name}");
        }
    }

    #[test]
    fn the_ik_summary_says_the_grasp_and_a_nonzero_yaw() {
        let cases = [
            (Some(0), 0.0, "ok (grasp 0)"),
            (Some(2), 15f64.to_radians(), "ok (grasp 2, yaw +15 deg)"),
            (None, -30f64.to_radians(), "ok (yaw -30 deg)"),
            (None, 0.0, "ok"),
            (Some(1), 0.2f64.to_radians(), "ok (grasp 1, yaw +0.2 deg)"),
        ];
        for (grasp, yaw, expect) in cases {
            assert_eq!(ik_ok_summary(grasp, yaw), expect);
        }
    }

    /// Every failure becomes a FAIL report naming its stage, and the next trial starts.
    #[test]
    fn failures_become_fail_lines_and_the_next_trial_starts() {
        type Drive = fn(&mut EpisodeExecutor, u64) -> Vec<Action>;
        let cases: [(&str, Drive, &str, &str); 7] = [
            (
                "reset refused",
                |ex, id| ex.handle(reply(outcome(id, "reset", false, None), START, &["can"], 0)),
                "reset refused",
                "reset",
            ),
            (
                "navigation fails",
                |ex, id| {
                    ex.handle(reply(outcome(id, "reset", true, None), START, &["can"], 100));
                    ex.handle(plan([0.0, 1.0], START, None))
                },
                "coarse navigation failed",
                "navigation",
            ),
            (
                "goal refused",
                |ex, id| {
                    ex.handle(reply(outcome(id, "reset", true, None), START, &["can"], 100));
                    let a = ex.handle(plan([0.0, 1.0], START, Some(GOAL)));
                    ex.handle(reply(outcome(last_request(&a), "move_base", false, None), START, &["can"], 100))
                },
                "goal refused",
                "navigation",
            ),
            (
                "not in view",
                |ex, id| {
                    ex.handle(reply(outcome(id, "reset", true, None), START, &["can"], 100));
                    let a = ex.handle(plan([0.0, 1.0], START, Some(GOAL)));
                    ex.handle(reply(outcome(last_request(&a), "move_base", true, None), GOAL, &["can"], 3))
                },
                "not in view",
                "not_in_view",
            ),
            (
                "no free cell",
                |ex, id| {
                    ex.handle(reply(outcome(id, "reset", true, None), START, &["can"], 100));
                    let a = ex.handle(plan([0.0, 1.0], START, Some(GOAL)));
                    ex.handle(reply(outcome(last_request(&a), "move_base", true, None), GOAL, &["can"], 100));
                    ex.handle(Event::Direction(DirectionDecision {
                        step: 0,
                        votes: vec![Some(-1), Some(-1), Some(3)],
                        outcome: DirectionOutcome::Uncertain,
                        arrow: None,
                        world_yaw: None,
                        skip_trial: true,
                        simulated: true,
                    }));
                    ex.handle(placement(None))
                },
                "no approach direction",
                "no_direction",
            ),
            (
                "ik fails",
                |ex, id| {
                    ex.handle(reply(outcome(id, "reset", true, None), START, &["can"], 100));
                    let request = step_to_validation(ex, [0.0, 1.0], START, &["can"]);
                    ex.handle(validation(request.request, false))
                },
                "IK validation failed: out_of_reach",
                "ik_out_of_reach",
            ),
            (
                "execution fails",
                |ex, id| {
                    ex.handle(reply(outcome(id, "reset", true, None), START, &["can"], 100));
                    let request = step_to_validation(ex, [0.0, 1.0], START, &["can"]);
                    let a = ex.handle(validation(request.request, true));
                    ex.handle(reply(outcome(last_request(&a), "execute", true, Some(false)), PLACE, &["can"], 100))
                },
                "execution failed: base_collision",
                "execution_base_collision",
            ),
        ];
        for (name, drive, expect, kind) in cases {
            let episodes = vec![Episode { task: "t".into(), trial: 0 }, Episode { task: "u".into(), trial: 3 }];
            let mut ex = EpisodeExecutor::new(episodes, 50, 2);
            let id = last_request(&ex.handle(Event::Start));
            let a = drive(&mut ex, id);
            let r = reports(&a);
            assert_eq!(r.len(), 1, "{name}: {a:?}");
            assert!(!r[0].success && r[0].reason.contains(expect), "{name}: {}", r[0].reason);
            assert_eq!(r[0].failure_kind, kind, "{name}");
            assert!(r[0].line.contains("FAIL") && r[0].line.contains(expect), "{name}: {}", r[0].line);
            assert!(
                matches!(a.last(), Some(Action::Command(SimCommand::Reset { trial: 3, .. }))),
                "{name}: next trial starts: {a:?}"
            );
        }
    }

    #[test]
    fn stale_messages_are_ignored_and_stale_plans_re_asked() {
        let mut ex = EpisodeExecutor::new(vec![Episode { task: "t".into(), trial: 0 }], 50, 1);
        let id = last_request(&ex.handle(Event::Start));
        // An outcome of another request, a placement or an IK result nobody waits for.
        assert!(matches!(
            ex.handle(reply(outcome(id + 7, "reset", true, None), START, &["can"], 100))[..],
            [Action::Log(_)]
        ));
        assert!(matches!(ex.handle(placement(Some(PLACE)))[..], [Action::Log(_)]));
        assert!(matches!(ex.handle(validation(1, true))[..], [Action::Log(_)]));
        ex.handle(reply(outcome(id, "reset", true, None), START, &["can"], 100));
        // A plan from an older pose is asked again, then fails after the retries.
        let a = ex.handle(plan([0.0, 1.0], PLACE, Some(GOAL)));
        assert!(a.contains(&Action::Navigate { target: [0.0, 1.0] }), "{a:?}");
        let r = reports(&ex.handle(plan([0.0, 1.0], PLACE, Some(GOAL))));
        assert!(r[0].reason.contains("stale pose"), "{r:?}");
    }

    /// Object Center + A*/RRT*: no coarse navigation; the method gets the observation where the
    /// robot stands (no visibility check: the method does not perceive the object) and the
    /// step's object position.
    #[test]
    fn without_coarse_navigation_each_step_goes_straight_to_the_method() {
        let objects = ["can", "bin"];
        let mut ex =
            EpisodeExecutor::new(vec![Episode { task: "t".into(), trial: 0 }], 50, 2).without_coarse_navigation();
        let a = ex.handle(Event::Start);
        // The object is not in view (0 px): no matter.
        let a = ex.handle(reply(outcome(last_request(&a), "reset", true, None), START, &objects, 0));
        assert_eq!(a, vec![Action::RunMethod { object_center: [0.0, 1.0] }]);
        let a = ex.handle(placement(Some(PLACE)));
        let a = ex.handle(reply(outcome(last_request(&a), "move_base", true, None), PLACE, &objects, 0));
        let request = validate_request(&a);
        assert_eq!((request.base_pose, request.step.object.as_str()), (PLACE, "can"));
        let a = ex.handle(validation(request.request, true));
        let a = ex.handle(reply(outcome(last_request(&a), "execute", true, Some(true)), PLACE, &objects, 0));
        // The second step too: no navigation request, its own object position.
        assert!(matches!(&a[..], [Action::RunMethod { object_center: [1.0, 1.0], .. }]), "{a:?}");
        assert!(reports(&a).is_empty());
    }

    #[test]
    fn no_episodes_means_shutdown_at_once() {
        let mut ex = EpisodeExecutor::new(vec![], 50, 2);
        let a = ex.handle(Event::Start);
        assert!(matches!(a[..], [Action::Command(SimCommand::Shutdown { request_id: 1 })]));
        assert_eq!(ex.handle(reply(outcome(1, "shutdown", true, None), START, &[], 0)), vec![Action::Finish]);
    }
}
