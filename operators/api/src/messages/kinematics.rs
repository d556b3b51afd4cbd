//! Messages of the kinematics operators (the TIAGo++ IK validator and the reachability query).
//! Kind ids: see `crate::message` for this module's range (300-349).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use super::sensor::{Pose2, Pose3};
use super::sim::{ArmTrajectory, JudgeSettings, ObjectGeometry, StepTruth};
use crate::json_message;
use crate::message::{KindInfo, Message};

pub(crate) const KINDS: &[KindInfo] = &[
    <ValidationRequest as Message>::KIND,
    <ValidationResult as Message>::KIND,
    <ReachabilityQuery as Message>::KIND,
    <ReachabilityResult as Message>::KIND,
    <RobotShapes as Message>::KIND,
];

/// Why a base placement does not let the arm do the step (the first failure found).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum ValidationFailureKind {
    /// The target lies outside the chain's reach bound (decided before any IK iteration).
    OutOfReach,
    /// IK stalled against joint limits.
    JointLimits,
    /// IK did not converge within its attempts (or its time budget, where one is set).
    NoConvergence,
    /// A waypoint, or a configuration interpolated before it, is in collision.
    Collision,
    /// The inputs cannot be validated (no grasps, step index out of range, NaN poses ...).
    InvalidInput,
}

/// The first failure of a validation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ValidationFailure {
    pub kind: ValidationFailureKind,
    /// Index of the failing waypoint in the trajectory that was being built
    /// (0 = pre-grasp, 1 = grasp, then the motion poses), if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub waypoint: Option<u32>,
    /// "pre_grasp", "grasp", "motion 0", ...
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub waypoint_label: Option<String>,
    /// For collisions: the arm link in contact.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub link: Option<String>,
    /// For collisions: what it hits (`base_link`, `grid cell (col, row)`, `object NAME`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub other: Option<String>,
    /// For collisions: the robot against itself (which the simulator's judge does not model).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub self_collision: bool,
    /// Human-readable detail (IK residuals, which grasp of G_t, ...).
    pub detail: String,
}

/// What the hand holds, and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct HeldObject {
    /// The object's name (an entry of the request's `objects`).
    pub object: String,
    /// `tool_from_object`: the object's frame in the tool frame (z = approach), fixed while held.
    pub tool_from_object: Pose3,
}

/// One question to the `ik-validator`: can the arm do this step from this base pose, starting
/// where it is, holding what it holds?
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ValidationRequest {
    /// Echoed in the result.
    pub request: u64,
    /// The base pose to validate (world frame).
    pub base_pose: Pose2,
    /// Index of the step in the task (echoed in the result, for reports).
    pub step_index: u32,
    /// The step's ground truth (G_t, the primitive's motion or release).
    pub step: StepTruth,
    /// The objects the task's steps act on, modelled exactly (`GroundTruth::objects`); the rest
    /// of the world comes from the obstacle map and its heights.
    pub objects: Vec<ObjectGeometry>,
    /// How the simulator judges the motion (`GroundTruth::judge`): the arm keeps its contact
    /// tolerance from every obstacle, checked at its joint steps.
    pub judge: JudgeSettings,
    /// The arm's joints now (torso + left arm, chain order); `None`: the validator's configured
    /// start (the simulator's tucked home). The trajectory starts from here.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub start_configuration: Option<Vec<f64>>,
    /// What the hand holds (after a pick).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held: Option<HeldObject>,
}
json_message!(ValidationRequest, 303, "ValidationRequest");

/// The answer of the `ik-validator` for one base pose: a collision-checked trajectory or
/// the first failing reason.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ValidationResult {
    /// The request answered (`ValidationRequest::request`).
    pub request: u64,
    /// The base pose validated (world frame).
    pub base_pose: Pose2,
    /// Task step validated (`ValidationRequest::step_index`).
    pub step: u32,
    pub ok: bool,
    /// Set when `ok`: the waypoints from the start configuration's next move on (pre-grasp,
    /// grasp with gripper close and attach, motion, retreat; or pre-release, release with
    /// detach), torso + left arm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trajectory: Option<ArmTrajectory>,
    /// Index into `StepTruth::grasps` of the grasp used (when `ok` and the step has grasps).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp_index: Option<u32>,
    /// The turn about the vertical the trajectory uses (radians; 0 unless the step is `free_yaw`).
    #[serde(default)]
    pub yaw_offset_rad: f64,
    /// What the hand holds when the trajectory ends (a pick: the object, as grasped).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_after: Option<HeldObject>,
    /// Set when not `ok`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub failure: Option<ValidationFailure>,
    /// Configurations collision-checked (waypoints and interpolated steps).
    pub checked_configurations: u32,
}
json_message!(ValidationResult, 300, "ValidationResult");

/// A planner's question: from which base poses of a grid can the arm reach this grasp?
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ReachabilityQuery {
    pub query_id: u64,
    /// `world_from_grasp` (z = approach axis, from the hand into the part).
    pub grasp: Pose3,
    /// Rotation about the approach axis is free.
    #[serde(default)]
    pub free_axis_rotation: bool,
    /// Centre of the square grid of base positions, world x, y.
    pub center: [f64; 2],
    /// Half the side of the square, metres.
    pub half_extent_m: f64,
    /// Spacing of base positions, metres.
    pub step_m: f64,
    /// Base yaws tried at each position (world, radians). Empty = facing the grasp point.
    #[serde(default)]
    pub yaws: Vec<f64>,
}
json_message!(ReachabilityQuery, 301, "ReachabilityQuery");

/// One base pose of a reachability query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ReachabilityCell {
    pub base_pose: Pose2,
    pub reachable: bool,
    /// Why not ("out_of_reach", "joint_limits", "no_convergence", "collision").
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<ValidationFailureKind>,
}

/// The answer to a [`ReachabilityQuery`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct ReachabilityResult {
    pub query_id: u64,
    /// Every base pose tried, row-major over the grid (increasing y, then x), yaws innermost.
    pub cells: Vec<ReachabilityCell>,
    pub reachable_count: u32,
    /// Whether this answer came from the cache of an identical earlier query.
    pub cached: bool,
}
json_message!(ReachabilityResult, 302, "ReachabilityResult");

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::{Decode, Encode};

    #[test]
    fn validation_result_round_trips_and_rejects_unknown_fields() {
        let r = ValidationResult {
            request: 3,
            base_pose: Pose2 { x: 1.0, y: 2.0, yaw: 0.5 },
            step: 0,
            ok: false,
            trajectory: None,
            grasp_index: None,
            yaw_offset_rad: 0.0,
            held_after: None,
            failure: Some(ValidationFailure {
                kind: ValidationFailureKind::Collision,
                waypoint: Some(1),
                waypoint_label: Some("grasp".into()),
                link: Some("arm_left_4_link".into()),
                other: Some("object box".into()),
                detail: "x".into(),
                self_collision: false,
            }),
            checked_configurations: 12,
        };
        let body = r.encode_body().unwrap().to_vec();
        assert_eq!(ValidationResult::decode_body(&body).unwrap(), r);
        let mut v: serde_json::Value = serde_json::from_slice(&body).unwrap();
        v["bogus"] = serde_json::json!(1);
        assert!(ValidationResult::decode_body(v.to_string().as_bytes()).is_err());
        assert!(crate::message::kind_by_name("ReachabilityQuery").is_some_and(|k| k.id == 301));
    }
}

/// The robot as the IK validator models it, posed at the configuration it validated (the
/// grasp, or the release, of the trajectory it found): for the 3-D view, so that the robot
/// stands in the scene with its arm where the validator put it. The bodies are the collision
/// model's (convex hulls of the URDF collision meshes; the parts it leaves out, such as the right
/// arm and the fingers, are not drawn).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RobotShapes {
    /// The request answered (`ValidationRequest::request`).
    pub request: u64,
    /// The base pose validated (world frame).
    pub base_pose: Pose2,
    /// The configuration drawn, in the order of `joint_names` (radians / metres).
    pub joint_names: Vec<String>,
    pub positions: Vec<f64>,
    /// Which waypoint of the trajectory it is (`grasp`, `release` or `last`).
    pub waypoint: String,
    pub bodies: Vec<RobotBody>,
}
json_message!(RobotShapes, 304, "RobotShapes");

/// One collision body of a link, as a triangle mesh in its own frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RobotBody {
    /// The URDF link (`link#i` for its i-th collision element).
    pub link: String,
    /// Moved by the validated joints (torso lift, left arm, hand), or the rest of the robot.
    pub is_arm: bool,
    pub world_from_body: Pose3,
    /// Vertices (metres, body frame) and triangles (indices into `vertices`).
    pub vertices: Vec<[f32; 3]>,
    pub triangles: Vec<[u32; 3]>,
}
