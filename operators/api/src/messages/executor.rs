//! Messages of the episode executor (`operators/episode`), kind ids 400-449: the report of
//! one trial, as printed on its one stdout line and recorded.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::sensor::Pose2;
use crate::json_message;
use crate::message::{KindInfo, Message};

pub(crate) const KINDS: &[KindInfo] = &[<TrialReport as Message>::KIND];

/// What happened in one step (sub-instruction) of a trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StepReport {
    pub step: u32,
    /// The step's object, e.g. "trash_bin".
    pub object: String,
    /// The coarse navigation goal the base was moved to.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub navigation_goal: Option<Pose2>,
    /// The base pose chosen by the placement method (and moved to).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub base_pose: Option<Pose2>,
    /// The IK validator's verdict: "ok (grasp N)" or "<kind>: <detail>"; `None` if not reached.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ik: Option<String>,
    /// The simulator's measured quantities after `execute` (lift height, opening, distance ...).
    #[serde(default)]
    pub measured: std::collections::BTreeMap<String, f64>,
    pub success: bool,
    /// Why the step failed (stage and cause); `None` on success.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<String>,
}

/// `TrialReport::failure_kind` of a trial the method skipped: its direction votes had no
/// majority, or an "uncertain" one (the paper skips such trials).
pub const FAILURE_NO_DIRECTION: &str = "no_direction";

/// The outcome of one trial: every step in order; the trial succeeds only if every step does.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TrialReport {
    pub task: String,
    pub trial: u32,
    pub success: bool,
    /// The first failure (stage and cause), or "" on success.
    pub reason: String,
    /// The failure's kind, a stable slug for tables ("" on success): `reset`, `navigation`,
    /// `not_in_view`, `no_direction`, `placement`, `placement_refused`, `ik_<validator kind>`
    /// (e.g. `ik_joint_limits`), `execute_refused`, `execution_<simulator kind>` (e.g.
    /// `execution_arm_collision`).
    #[serde(default)]
    pub failure_kind: String,
    pub steps: Vec<StepReport>,
    /// Whether any VLM answer of this trial came from the simulated VLM.
    pub simulated_vlm: bool,
    /// The line printed on stdout.
    pub line: String,
}
json_message!(TrialReport, 400, "TrialReport");
