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
/// (the simulated VLM, the `sim` segmentation backend) and by the manipulation stack (the IK
/// validator and the episode executor), whose primitives are predefined as in the paper. Never
/// used by the method itself.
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
    /// The true affordance point on the part, world frame (for a place step: the release point).
    pub affordance_point: [f64; 3],
    /// `world_from_object` of the step's object at the trial's start (object frame: the centre
    /// of its bottom face, +x its front, z up).
    pub object_pose: Pose3,
    /// G_t: grasp poses of the part, `world_from_grasp` (grasp frame: z = approach axis,
    /// pointing from the hand into the part). Empty for a place step (the object is in the hand).
    pub grasps: Vec<Pose3>,
    /// Tool poses of the primitive's motion after the grasp (lift, door arc ...), world frame,
    /// for the first grasp of G_t (for grasp i the object moves rigidly with the hand: the
    /// motion is `m_k * g_0^-1 * g_i`). Empty for a place step.
    pub motion: Vec<Pose3>,
    /// Whether rotation about the grasp's approach axis is free.
    pub free_axis_rotation: bool,
    /// Whether the step may turn about the world's vertical axis: the grasps and motion about
    /// the vertical through `object_pose` (a round object), or the release about the vertical
    /// through the release point (a bin, a shelf, a counter). The simulator's judge then
    /// accepts the turned grasp and measures a release by where the object rests, not its yaw.
    pub free_yaw: bool,
    /// Place / throw steps: the object in the hand (a step object of an earlier step).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held: Option<String>,
    /// Place / throw steps: `world_from_object` of the held object, above the release point,
    /// then at the release (where the hand lets go). Empty for other steps.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub release: Vec<Pose3>,
    /// A base pose from which the scene's author expects the step to be doable (the scene
    /// file's `reference_base`; the scripted demo and the validator-vs-simulator agreement
    /// benchmark use it). Never given to a method.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_base: Option<Pose2>,
}

impl StepTruth {
    /// A step that puts a held object down (place, throw).
    pub fn is_place(&self) -> bool {
        self.held.is_some()
    }
}

/// The shape of a [`PartGeometry`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum PrimitiveShape {
    Box,
    /// A cylinder along its part frame's z.
    Cylinder,
}

/// One collision primitive of an object, with its pose in the world frame at the trial's start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct PartGeometry {
    /// The part's name in the scene file ("top", "wall_front", "handle" ...).
    pub name: String,
    pub shape: PrimitiveShape,
    /// The primitive's extents in its own frame, centred on `pose`: a box's full sides; a
    /// cylinder's diameter, diameter, length.
    pub size: [f64; 3],
    /// `world_from_part`.
    pub pose: Pose3,
}

/// The one revolute link of an articulated object (a door), at the trial's start.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ArticulationGeometry {
    /// The link's name ("door").
    pub link: String,
    /// A point on the hinge axis, world frame.
    pub hinge_point: [f64; 3],
    /// The hinge axis (unit), world frame; positive angles open the door.
    pub hinge_axis: [f64; 3],
    /// Joint limits, radians.
    pub limits: [f64; 2],
    /// The joint angle the `parts` are given at, radians.
    pub angle: f64,
    /// The link's primitives, world frame, at `angle`.
    pub parts: Vec<PartGeometry>,
}

/// The collision geometry of an object a task step acts on, as the simulator builds it. The
/// manipulation stack models these objects exactly (as a robot's planning scene models the
/// objects it has recognised) and the rest of the world from the obstacle map's heights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ObjectGeometry {
    pub name: String,
    /// `world_from_object` at the trial's start (bottom centre; its z is the height of what it
    /// stands on).
    pub pose: Pose3,
    /// Whether it is a free body that can be picked up.
    pub movable: bool,
    /// The fixed primitives of its body, world frame.
    pub parts: Vec<PartGeometry>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub articulation: Option<ArticulationGeometry>,
}

/// How the simulator judges an arm motion (`sim_bridge/actuation.py`). The IK validator checks
/// the same configurations against the same margin, so what it accepts the simulator executes
/// without contact: one place for both numbers.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct JudgeSettings {
    /// A robot link (or the held object) is in collision when it penetrates a scene body deeper
    /// than this, metres. The validator keeps the arm this far from every obstacle.
    pub contact_tolerance_m: f64,
    /// Between waypoints the simulator moves the joints linearly in steps of at most this
    /// (radians, metres for the torso) and checks contacts at every step.
    pub joint_step: f64,
}

/// The simulator's ground truth of the current trial.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct GroundTruth {
    pub task: String,
    pub trial: u32,
    pub steps: Vec<StepTruth>,
    /// Every object a step acts on or holds, in scene-file order.
    pub objects: Vec<ObjectGeometry>,
    /// How the simulator judges a motion.
    pub judge: JudgeSettings,
}
json_message!(GroundTruth, 101, "GroundTruth");

impl GroundTruth {
    pub fn object(&self, name: &str) -> Option<&ObjectGeometry> {
        self.objects.iter().find(|o| o.name == name)
    }
}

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
    /// One of (as the bridge `sim_bridge/actuation.py` uses them): "base_collision",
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
