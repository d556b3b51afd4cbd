//! Messages between the simulator bridge (Python, `sim_bridge/`) and the graph: the task, the
//! simulator's ground truth (for simulated backends only), commands, and outcomes.
//! All JSON; the Python side mirrors these shapes (`sim_bridge/sim_bridge/wire.py`) and both
//! sides check the golden vectors in `operators/api/tests/golden/`.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::sensor::{Pose2, Pose3};
use crate::json_message;
use crate::message::{KindInfo, Message};

pub(crate) const KINDS: &[KindInfo] = &[
    <Task as Message>::KIND,
    <GroundTruth as Message>::KIND,
    <SimCommand as Message>::KIND,
    <Outcome as Message>::KIND,
];

/// One step of a task: the object to act on and what to do with it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TaskStep {
    /// Object name, as in the segmentation table.
    pub object: String,
    /// The sub-instruction for this step, e.g. "grasp the dishwasher handle and pull it down".
    pub sub_instruction: String,
    /// p_t: the object's 2-D position in the world frame, as the paper assumes from the simulator.
    pub position: [f64; 2],
}

/// The task of the current trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Task {
    /// Task id, e.g. "open_dishwasher".
    pub task: String,
    pub trial: u32,
    pub seed: u64,
    /// The natural-language instruction, e.g. "open the dishwasher".
    pub instruction: String,
    /// Ordered decomposition (the scene file's own; an LLM may produce it instead).
    pub steps: Vec<TaskStep>,
}
json_message!(Task, 100, "Task");

/// Ground truth of one step, known only to the simulator. Consumed by simulated stand-ins
/// (the simulated VLM, the `sim` segmentation backend) and by the manipulation executor,
/// whose primitives are predefined as in the paper. Never used by the method itself.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct StepTruth {
    pub object: String,
    /// The part to act on, e.g. "handle".
    pub part: String,
    /// The primitive that performs the step: "pick", "place", "open_revolute", "open_drop_down", "throw".
    pub primitive: String,
    /// World yaw (radians) of the direction from the object's centroid towards where the robot
    /// should stand to do the step.
    pub approach_yaw: f64,
    /// The true affordance point on the part, world frame.
    pub affordance_point: [f64; 3],
    /// G_t: grasp poses of the part, `world_from_grasp` (grasp frame: z = approach axis,
    /// pointing from the hand into the part).
    pub grasps: Vec<Pose3>,
    /// End-effector poses of the primitive's motion after the grasp (lift, door arc ...), world frame.
    pub motion: Vec<Pose3>,
    /// Whether rotation about the grasp's approach axis is free (round objects).
    pub free_axis_rotation: bool,
}

/// The simulator's ground truth of the current trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GroundTruth {
    pub task: String,
    pub trial: u32,
    pub steps: Vec<StepTruth>,
}
json_message!(GroundTruth, 101, "GroundTruth");

/// A gripper action attached to a trajectory waypoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum GripperAction {
    Open,
    Close,
}

/// One waypoint of an arm trajectory.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ArmWaypoint {
    /// Joint positions in the order of `ArmTrajectory::joint_names`, radians / metres.
    pub positions: Vec<f64>,
    /// Gripper action performed on arrival.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gripper: Option<GripperAction>,
    /// Attach this object (name) to the hand on arrival.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub attach: Option<String>,
    /// Detach whatever is attached on arrival.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub detach: bool,
}

/// A joint trajectory for torso + left arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ArmTrajectory {
    pub joint_names: Vec<String>,
    pub waypoints: Vec<ArmWaypoint>,
}

/// A command to the simulator bridge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum SimCommand {
    /// Load trial `trial` of `task` and publish its sensors, task and ground truth.
    Reset { request_id: u64, task: String, trial: u32 },
    /// Teleport the base to a pose (refused when the base would collide).
    MoveBase { request_id: u64, pose: Pose2 },
    /// Execute a trajectory, checking collisions at interpolated steps, then judge the step.
    Execute { request_id: u64, step: u32, trajectory: ArmTrajectory },
    /// Publish the sensors again from the current state.
    Observe { request_id: u64 },
    /// Stop the bridge (ends its outputs).
    Shutdown { request_id: u64 },
}
json_message!(SimCommand, 102, "SimCommand");

/// A failure, with a machine-readable kind and a human-readable detail.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Failure {
    /// One of (as the bridge `sim_bridge/executor.py` uses them): "base_collision",
    /// "arm_collision" (detail names waypoint, interpolation step, robot link, body, depth),
    /// "unreachable" (the hand is not at a grasp pose of G_t when attaching), "grasp_slipped",
    /// "not_lifted", "not_opened", "not_placed", "bad_command", "unknown_task", "no_trial".
    pub kind: String,
    pub detail: String,
}

/// The bridge's answer to a command.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Outcome {
    /// The `request_id` of the command answered (0 if it could not be parsed).
    pub request_id: u64,
    /// The command type answered ("reset", "move_base", "execute", ...).
    pub command: String,
    /// Whether the command was carried out.
    pub ok: bool,
    /// For `execute`: whether the step's success test passed.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub success: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<Failure>,
    /// Measured quantities: "lift_height_m", "opening_m", "distance_to_target_m", ...
    #[serde(default)]
    pub measured: BTreeMap<String, f64>,
}
json_message!(Outcome, 103, "Outcome");
