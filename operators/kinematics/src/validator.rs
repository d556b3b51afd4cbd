//! The pure core of the `ik-validator`: for a base pose and a task step's ground truth
//! (grasps G_t, the primitive's motion), a collision-checked joint trajectory or the first
//! failing reason.
//!
//! For each grasp of G_t in order: pre-grasp (the grasp backed off `pregrasp_distance_m` along
//! its approach axis, gripper open), the grasp (gripper close and attach the object on arrival),
//! then every motion pose; approach and motion densified (see `max_cartesian_step_m`). IK for the first waypoint starts from `start_configuration` (the simulator's tucked
//! home) with restarts; each later waypoint is seeded with the previous solution, so the arm
//! moves continuously. Every waypoint and the joint-space segments between consecutive
//! waypoints (sampled every `interpolation_step`) are collision-checked, and with
//! `check_start_segment` also the transit from the start to the pre-grasp. The first grasp that passes wins; if none
//! does, the failure of the grasp that got furthest is reported. The trajectory's first
//! waypoint is the pre-grasp: the executor moves the arm there from its current posture.

use std::path::PathBuf;

use dataflow_api::messages::kinematics::{ValidationFailure, ValidationFailureKind, ValidationResult};
use dataflow_api::messages::sensor::{OccupancyGrid, Pose2, Pose3};
use dataflow_api::messages::sim::{ArmTrajectory, ArmWaypoint, GripperAction, StepTruth};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::collision::{CollisionConfig, CollisionModel, GridObstacles, Scene, SceneBox};
use crate::error::ModelError;
use crate::ik::{IkConfig, IkError, IkSolver, IkTarget, default_tip_from_tool};
use crate::model::{RobotModel, find_tiago_urdf};

/// Where the model comes from and how the validator works. Defaults documented per field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ValidatorConfig {
    /// Path of `tiago_dual.urdf`; default: `$TIAGO_URDF`, else found in `<repo>/.venv`.
    pub urdf_path: Option<PathBuf>,
    /// Repository root used to find the venv; default: from this crate's build location.
    pub repo_root: Option<PathBuf>,
    pub ik: IkConfig,
    pub collision: CollisionConfig,
    /// The tool frame (the task's grasp convention, z = approach) in the URDF grasp frame
    /// `hand_left_grasping_frame`. Default: the simulator's, see [`default_tip_from_tool`].
    pub grasp_frame_from_tool: Pose3,
    /// Where the arm starts (chain order): the first IK seed, and the segment from it to the
    /// pre-grasp is collision-checked. Default: the simulator's tucked home (torso 0.15 m).
    pub start_configuration: Vec<f64>,
    /// Also collision-check the joint-space segment from `start_configuration` to the
    /// pre-grasp. Off by default: that transit is the executor's move, not part of the
    /// trajectory, and a straight joint-space line out of the tucked home sweeps the modelled
    /// fingers past the torso and neck hulls for most reaching poses (the simulator has no
    /// finger bodies), which would refuse placements the simulator accepts.
    pub check_start_segment: bool,
    /// Back-off of the pre-grasp along the approach axis, metres.
    pub pregrasp_distance_m: f64,
    /// Height of the boxes standing on occupied grid cells, metres. The grid has no heights:
    /// 0.7 m is below typical table and counter tops (0.72-0.9 m), so reaching over a top is
    /// allowed while walls and furniture bodies still block the arm. The simulator judges with
    /// the true geometry.
    pub grid_obstacle_height_m: f64,
    /// Treat unknown grid cells (255) as obstacles.
    pub unknown_is_obstacle: bool,
    /// Grid cells within this radius (xy) of the step's target poses are not obstacles: the hand
    /// must touch the target part, which the grid marks occupied like everything else.
    pub target_clearance_radius_m: f64,
    /// Largest joint change between collision-checked configurations of a segment (rad / m).
    pub interpolation_step: f64,
    /// Cartesian densification: consecutive targets (pre-grasp -> grasp -> motion poses) are
    /// split so that the tool moves at most this far between waypoints (m), and
    pub max_cartesian_step_m: f64,
    /// turns at most this much (rad). The executor interpolates joints linearly between
    /// waypoints; dense waypoints keep the hand on the commanded path (a door's arc).
    pub max_cartesian_step_rad: f64,
    /// IK solutions tried for the pre-grasp (the first from `start_configuration`, the others
    /// from seeded random joint vectors); the one farthest from the joint limits (smallest
    /// normalised margin largest) is kept, so the grasp and the motion after it have room.
    pub pregrasp_candidates: u32,
    /// Largest change of any joint between consecutive waypoints (rad / m); a larger jump means
    /// IK switched to another branch, and the joint-space line between them would leave the path.
    pub max_joint_step: f64,
    /// Which step of `GroundTruth::steps` to validate.
    pub step: u32,
    /// Seed of the IK restarts (mixed with the base pose, so a replay reproduces results).
    pub seed: u64,
}

impl Default for ValidatorConfig {
    fn default() -> Self {
        ValidatorConfig {
            urdf_path: None,
            repo_root: None,
            // Attempts bind before time: a replay must reproduce the validator's answers, and
            // a CPU-time budget depends on the machine. 100 attempts take about 2.5 ms; the
            // 50 ms budget is only a safety net.
            ik: IkConfig { max_attempts: 100, time_budget_us: 50_000, ..IkConfig::default() },
            collision: CollisionConfig::default(),
            grasp_frame_from_tool: iso_to_pose3(&default_tip_from_tool()),
            start_configuration: vec![0.15, 0.2, -1.17, -0.2, 1.94, -1.57, 1.37, 0.0],
            check_start_segment: false,
            pregrasp_distance_m: 0.10,
            grid_obstacle_height_m: 0.7,
            unknown_is_obstacle: false,
            target_clearance_radius_m: 0.15,
            interpolation_step: 0.05,
            max_cartesian_step_m: 0.02,
            max_cartesian_step_rad: 0.1,
            max_joint_step: 0.5,
            pregrasp_candidates: 8,
            step: 0,
            seed: 0,
        }
    }
}

/// `Pose3` (wire) -> nalgebra.
pub fn pose3_to_iso(p: &Pose3) -> Result<Isometry3<f64>, String> {
    let [x, y, z, w] = p.rotation_xyzw;
    let n = (x * x + y * y + z * z + w * w).sqrt();
    if !(p.translation.iter().all(|v| v.is_finite()) && n.is_finite() && n > 1e-9) {
        return Err(format!("pose {p:?} is not finite or has a zero quaternion"));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(p.translation[0], p.translation[1], p.translation[2]),
        UnitQuaternion::from_quaternion(Quaternion::new(w, x, y, z)),
    ))
}

/// nalgebra -> `Pose3` (wire).
pub fn iso_to_pose3(t: &Isometry3<f64>) -> Pose3 {
    let c = t.rotation.coords;
    Pose3 { translation: [t.translation.x, t.translation.y, t.translation.z], rotation_xyzw: [c[0], c[1], c[2], c[3]] }
}

/// Planar base pose -> `world_from_base`.
pub fn pose2_to_iso(p: &Pose2) -> Result<Isometry3<f64>, String> {
    if !(p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite()) {
        return Err(format!("base pose {p:?} is not finite"));
    }
    Ok(Isometry3::from_parts(Translation3::new(p.x, p.y, 0.0), UnitQuaternion::from_euler_angles(0.0, 0.0, p.yaw)))
}

/// The kinematics + collision model and the validation logic.
#[derive(Debug)]
pub struct Validator {
    pub config: ValidatorConfig,
    pub solver: IkSolver,
    pub collision: CollisionModel,
}

/// Internal failure with the waypoint it happened at.
struct Fail {
    at: usize,
    failure: ValidationFailure,
}

fn ik_failure(e: &IkError) -> ValidationFailureKind {
    match e {
        IkError::OutOfReach { .. } => ValidationFailureKind::OutOfReach,
        IkError::JointLimits { .. } => ValidationFailureKind::JointLimits,
        IkError::NoConvergence { .. } => ValidationFailureKind::NoConvergence,
        IkError::InvalidTarget(_) | IkError::InvalidSeed(_) => ValidationFailureKind::InvalidInput,
    }
}

/// Splits the segment a -> b into steps of at most `max_m` / `max_rad` (b included, a not).
fn densify(a: &Isometry3<f64>, b: &Isometry3<f64>, max_m: f64, max_rad: f64) -> Vec<Isometry3<f64>> {
    let dp = (b.translation.vector - a.translation.vector).norm();
    let dr = a.rotation.angle_to(&b.rotation);
    // (the 1e-9 keeps an exact multiple, 0.10 m in 0.02 m steps, at 5 steps, not 6)
    let n = ((dp / max_m - 1e-9).ceil().max((dr / max_rad - 1e-9).ceil()) as usize).clamp(1, 1000);
    (1..=n)
        .map(|k| {
            let f = k as f64 / n as f64;
            let t = a.translation.vector.lerp(&b.translation.vector, f);
            let r = a.rotation.try_slerp(&b.rotation, f, 1e-9).unwrap_or(b.rotation);
            Isometry3::from_parts(Translation3::from(t), r)
        })
        .collect()
}

impl Validator {
    /// Loads the URDF and builds the IK and collision models.
    pub fn new(config: ValidatorConfig) -> Result<Validator, ModelError> {
        let path = find_tiago_urdf(config.urdf_path.as_deref(), config.repo_root.as_deref())?;
        let model = RobotModel::tiago_left(&path)?;
        Self::from_model(model, config)
    }

    pub fn from_model(model: RobotModel, config: ValidatorConfig) -> Result<Validator, ModelError> {
        let bad = |reason: String| ModelError::BadJoint { joint: "start_configuration".into(), reason };
        if config.start_configuration.len() != model.dof() || !model.within_limits(&config.start_configuration, 1e-9) {
            return Err(bad(format!("{:?} is not {} values within the joint limits", config.start_configuration, model.dof())));
        }
        let tip_from_tool = pose3_to_iso(&config.grasp_frame_from_tool).map_err(|e| bad(format!("grasp_frame_from_tool: {e}")))?;
        let collision = CollisionModel::build(&model, &config.collision)?;
        let solver = IkSolver::new(model, tip_from_tool, config.ik.clone(), config.seed);
        Ok(Validator { config, solver, collision })
    }

    /// The joint vector in the middle of every range (the reachability query's seed).
    pub fn mid_range(&self) -> Vec<f64> {
        self.solver.model.joints.iter().map(|j| 0.5 * (j.lower + j.upper)).collect()
    }

    /// The scene for a step: grid boxes (cleared around the targets) plus given object boxes.
    pub fn scene_for(&self, grid: Option<&OccupancyGrid>, targets: &[Isometry3<f64>], boxes: Vec<SceneBox>) -> Result<Scene, String> {
        let keep: Vec<([f64; 2], f64)> = targets.iter().map(|t| ([t.translation.x, t.translation.y], self.config.target_clearance_radius_m)).collect();
        let grid = match grid {
            Some(g) => Some(GridObstacles::from_grid(g, self.config.grid_obstacle_height_m, self.config.unknown_is_obstacle, &keep)?),
            None => None,
        };
        Ok(Scene { grid, boxes })
    }

    /// Validates `step` of the ground truth at `base_pose`, with an optional grid and object boxes.
    pub fn validate(&mut self, base_pose: &Pose2, step_index: u32, step: &StepTruth, grid: Option<&OccupancyGrid>, boxes: Vec<SceneBox>) -> ValidationResult {
        let mut checked = 0u32;
        let invalid = |detail: String, checked: u32| ValidationResult {
            request: 0,
            yaw_offset_rad: 0.0,
            held_after: None,
            base_pose: *base_pose,
            step: step_index,
            ok: false,
            trajectory: None,
            grasp_index: None,
            failure: Some(ValidationFailure { kind: ValidationFailureKind::InvalidInput, waypoint: None, waypoint_label: None, link: None, other: None, detail }),
            checked_configurations: checked,
        };
        let world_from_base = match pose2_to_iso(base_pose) {
            Ok(t) => t,
            Err(e) => return invalid(e, 0),
        };
        if step.grasps.is_empty() {
            return invalid(format!("step `{}` of `{}` has no grasps (G_t is empty)", step.part, step.object), 0);
        }
        let grasps: Result<Vec<Isometry3<f64>>, String> = step.grasps.iter().map(pose3_to_iso).collect();
        let motion: Result<Vec<Isometry3<f64>>, String> = step.motion.iter().map(pose3_to_iso).collect();
        let (grasps, motion) = match (grasps, motion) {
            (Ok(g), Ok(m)) => (g, m),
            (Err(e), _) => return invalid(format!("grasp: {e}"), 0),
            (_, Err(e)) => return invalid(format!("motion: {e}"), 0),
        };
        let mut all_targets = grasps.clone();
        all_targets.extend(motion.iter().copied());
        let scene = match self.scene_for(grid, &all_targets, boxes) {
            Ok(s) => s,
            Err(e) => return invalid(e, 0),
        };
        // Deterministic restarts: seed mixed with the inputs.
        let mix = base_pose.x.to_bits() ^ base_pose.y.to_bits().rotate_left(21) ^ base_pose.yaw.to_bits().rotate_left(42) ^ step_index as u64;
        self.solver.reseed(dataflow_api::operator::mix_seed(self.config.seed ^ mix, "ik-validator"));
        let base_from_world = world_from_base.inverse();
        let mut best: Option<(usize, usize, ValidationFailure)> = None; // (grasp, waypoint, failure)
        for (gi, grasp) in grasps.iter().enumerate() {
            let pre = grasp * Translation3::new(0.0, 0.0, -self.config.pregrasp_distance_m);
            // (target, label): pre-grasp, densified approach, grasp, densified motion.
            let (max_m, max_rad) = (self.config.max_cartesian_step_m, self.config.max_cartesian_step_rad);
            let mut targets: Vec<(Isometry3<f64>, String)> = vec![(pre, "pre_grasp".into())];
            let mut prev = pre;
            let mut grasp_at = 0;
            // The motion poses are given for the first grasp: the object moves rigidly with the
            // hand, so for grasp i they are m_k * g_0^-1 * g_i.
            let first_from_this = grasps[0].inverse() * grasp;
            let keyframes = std::iter::once((*grasp, "grasp".to_string())).chain(motion.iter().enumerate().map(|(k, m)| (m * first_from_this, format!("motion {k}"))));
            for (key, name) in keyframes {
                let pieces = densify(&prev, &key, max_m, max_rad);
                let last = pieces.len() - 1;
                for (k, t) in pieces.into_iter().enumerate() {
                    targets.push((t, if k == last { name.clone() } else { format!("toward {name} ({}/{})", k + 1, last + 1) }));
                }
                if name == "grasp" {
                    grasp_at = targets.len() - 1;
                }
                prev = key;
            }
            // Free rotation about the approach axis is allowed, not random: the grasp's own roll
            // first (the scene's choice, e.g. palm clear of a can), then any roll.
            let modes: &[bool] = if step.free_axis_rotation { &[false, true] } else { &[false] };
            let mut planned = Err(Fail { at: 0, failure: ValidationFailure { kind: ValidationFailureKind::InvalidInput, waypoint: None, waypoint_label: None, link: None, other: None, detail: String::new() } });
            for &free in modes {
                planned = self.plan(&targets, &base_from_world, &world_from_base, &scene, free, &mut checked);
                if planned.is_ok() {
                    break;
                }
            }
            match planned {
                Ok(qs) => {
                    let names = self.solver.model.joint_names();
                    let mut waypoints = Vec::new();
                    // The grasp waypoint closes the gripper and attaches the object on arrival; the
                    // executor lets the hand touch the object on the segment into it.
                    for (i, q) in qs.iter().enumerate() {
                        let (gripper, attach) = if i == 0 {
                            (Some(GripperAction::Open), None)
                        } else if i == grasp_at {
                            (Some(GripperAction::Close), Some(step.object.clone()))
                        } else {
                            (None, None)
                        };
                        waypoints.push(ArmWaypoint { positions: q.clone(), gripper, attach, detach: false });
                    }
                    return ValidationResult {
                        request: 0,
                        yaw_offset_rad: 0.0,
                        held_after: None,
                        base_pose: *base_pose,
                        step: step_index,
                        ok: true,
                        trajectory: Some(ArmTrajectory { joint_names: names, waypoints }),
                        grasp_index: Some(gi as u32),
                        failure: None,
                        checked_configurations: checked,
                    };
                }
                Err(Fail { at, mut failure }) => {
                    failure.detail = format!("grasp {gi} of {}: {}", grasps.len(), failure.detail);
                    if best.as_ref().is_none_or(|b| at > b.1) {
                        best = Some((gi, at, failure));
                    }
                }
            }
        }
        let (_, _, failure) = best.expect("at least one grasp was tried");
        ValidationResult { request: 0, yaw_offset_rad: 0.0, held_after: None, base_pose: *base_pose, step: step_index, ok: false, trajectory: None, grasp_index: None, failure: Some(failure), checked_configurations: checked }
    }

    /// IK + collision checks for a waypoint sequence (world-frame tool targets with labels).
    fn plan(&mut self, targets: &[(Isometry3<f64>, String)], base_from_world: &Isometry3<f64>, world_from_base: &Isometry3<f64>, scene: &Scene, free_axis: bool, checked: &mut u32) -> Result<Vec<Vec<f64>>, Fail> {
        let mut qs: Vec<Vec<f64>> = Vec::new();
        for (i, (t, name)) in targets.iter().enumerate() {
            let fail = |kind, detail: String, link: Option<String>, other: Option<String>| Fail {
                at: i,
                failure: ValidationFailure { kind, waypoint: Some(i as u32), waypoint_label: Some(name.clone()), link, other, detail },
            };
            let target = IkTarget { base_from_tool: base_from_world * t, free_axis_rotation: free_axis };
            let seed = qs.last().cloned().unwrap_or_else(|| self.config.start_configuration.clone());
            let mut sol = self.solver.solve(&target, &seed).map_err(|e| fail(ik_failure(&e), e.to_string(), None, None))?;
            if i == 0 {
                let limits: Vec<(f64, f64)> = self.solver.model.joints.iter().map(|j| (j.lower, j.upper)).collect();
                let margin = |q: &[f64]| -> f64 { limits.iter().zip(q).map(|(&(lo, hi), &v)| (v - lo).min(hi - v) / (hi - lo)).fold(f64::INFINITY, f64::min) };
                let mut best = margin(&sol.q);
                for _ in 1..self.config.pregrasp_candidates {
                    let seed = self.solver.random_q();
                    if let Ok(other) = self.solver.solve(&target, &seed) {
                        let m = margin(&other.q);
                        if m > best {
                            best = m;
                            sol = other;
                        }
                    }
                }
            }
            if let Some(prev) = qs.last() {
                let (k, jump) = prev.iter().zip(&sol.q).map(|(a, b)| (a - b).abs()).enumerate().fold((0, 0.0), |m, (k, d)| if d > m.1 { (k, d) } else { m });
                if jump > self.config.max_joint_step {
                    let joint = &self.solver.model.joints[k].name;
                    return Err(fail(ValidationFailureKind::NoConvergence, format!("no continuous IK branch: {joint} would jump {jump:.2} (> {})", self.config.max_joint_step), None, None));
                }
            }
            // Segment from the previous waypoint (exclusive) to this one (inclusive).
            let from = match qs.last() {
                Some(q) => q.clone(),
                None if self.config.check_start_segment => self.config.start_configuration.clone(),
                None => sol.q.clone(), // only the pre-grasp itself is checked
            };
            let span = from.iter().zip(&sol.q).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            let n = ((span / self.config.interpolation_step).ceil() as usize).max(1);
            for s in 1..=n {
                let f = s as f64 / n as f64;
                let q: Vec<f64> = from.iter().zip(&sol.q).map(|(a, b)| a + (b - a) * f).collect();
                *checked += 1;
                if let Some(c) = self.collision.check(&self.solver.model, &q, world_from_base, scene) {
                    let where_ = if s == n { "at the waypoint".to_string() } else { format!("on the way to it ({:.0}% of the segment)", f * 100.0) };
                    return Err(fail(ValidationFailureKind::Collision, format!("{} hits {} {where_}", c.link, c.other), Some(c.link), Some(c.other)));
                }
            }
            qs.push(sol.q);
        }
        Ok(qs)
    }

    /// Position of the tool for `q` in the world (for tests and diagnostics).
    pub fn tool_in_world(&self, q: &[f64], world_from_base: &Isometry3<f64>) -> Vector3<f64> {
        (world_from_base * self.solver.fk_tool(q)).translation.vector
    }
}
