//! The pure core of the `ik-validator`: for a [`ValidationRequest`] (a base pose, a task step's
//! ground truth, the objects the steps act on, where the arm starts and what the hand holds)
//! and the obstacle map, a collision-checked joint trajectory the simulator will execute, or
//! the first failing reason.
//!
//! **The motion.** A pick or an opening: pre-grasp (the grasp backed off `pregrasp_distance_m`
//! along its approach, gripper open), the approach, the grasp (gripper close, attach), the
//! primitive's motion (lift, door arc), and for a pick the carry: the hand drawn back over the
//! base (`carry_distance_m`), so the robot can drive with the object. A place or a throw: the
//! hand poses that put the held object (as it was grasped: `held.tool_from_object`) above the
//! release point, backed off `pregrasp_distance_m` first, then at the release (gripper open,
//! detach). Between key poses the tool moves in Cartesian steps of at most
//! `max_cartesian_step_m` / `max_cartesian_step_rad`.
//!
//! **The search.** For each turn about the vertical (every `yaw_step_deg` when the step is
//! `free_yaw`, nearest to facing the robot first), each grasp of G_t, and each IK branch of the
//! first waypoint (up to `pregrasp_candidates` solutions from the start configuration and
//! seeded restarts, most room to the joint limits first): every later waypoint is solved from
//! the previous solution and must stay on its branch (no joint moves more than `max_joint_step`);
//! when it does not, seeded restarts near the previous solution, then halving the Cartesian
//! step, keep looking on the same branch before the branch is given up. The first complete,
//! collision-free motion wins; otherwise the failure that got furthest is reported. Every
//! bound is a count (attempts, restarts, halvings), never a time, so an answer depends only on
//! the request and the seed.
//!
//! **The check** mirrors the simulator's judge (`sim_bridge/actuation.py`): it moves the joints
//! linearly from the start configuration through every waypoint in steps of at most the
//! judge's `joint_step` and checks each configuration against [`crate::scene::World`] with the
//! judge's contact tolerance; the robot's self-collision (which the judge does not model) is
//! checked too, except on the transit from the start configuration to the first waypoint.

use std::path::PathBuf;

use dataflow_api::geometry::wrap_angle;
use dataflow_api::messages::kinematics::{
    HeldObject, ValidationFailure, ValidationFailureKind, ValidationRequest, ValidationResult,
};
use dataflow_api::messages::sensor::{OccupancyGrid, Pose2, Pose3};
use dataflow_api::messages::sim::{ArmTrajectory, ArmWaypoint, GripperAction};
use dataflow_api::{ConfigError, Validate};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::collision::{CollisionConfig, CollisionModel, Contact};
use crate::error::ModelError;
use crate::ik::{IkConfig, IkError, IkSolver, IkTarget, default_tip_from_tool};
use crate::model::{RobotModel, find_tiago_urdf};
use crate::rules::{at_least_one, non_negative, positive, positive_at_most};
use crate::scene::{HeldSolids, SceneSettings, Situation, World};

/// Where the model comes from and how the validator works. Defaults documented per field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ValidatorConfig {
    /// Path of `tiago_dual.urdf`; default: `$TIAGO_URDF`, else found in `<repo>/.venv`.
    pub urdf_path: Option<PathBuf>,
    /// Repository root used to find the venv; default: from this crate's build location.
    pub repo_root: Option<PathBuf>,
    /// IK settings. Default: 100 attempts, no time budget (answers depend only on the inputs).
    pub ik: IkConfig,
    pub collision: CollisionConfig,
    /// How the obstacle map is read (see [`SceneSettings`]).
    pub scene: SceneSettings,
    /// The tool frame (the task's grasp convention, z = approach) in the URDF grasp frame
    /// `hand_left_grasping_frame`. Default: the simulator's, see [`default_tip_from_tool`].
    pub grasp_frame_from_tool: Pose3,
    /// Where the arm starts when a request does not say (chain order): the simulator's tucked
    /// home (torso 0.15 m).
    pub start_configuration: Vec<f64>,
    /// Also check the robot's self-collision on the transit from the start configuration to the
    /// first waypoint (the world is always checked there). Off by default: the judge does not
    /// model self-collision, and a straight joint-space line out of the tucked home sweeps the
    /// modelled fingers past the torso and neck hulls for most reaching poses.
    pub check_start_self_collision: bool,
    /// Back-off of the pre-grasp (and the pre-release) along the approach axis, metres.
    pub pregrasp_distance_m: f64,
    /// Cartesian densification: the tool moves at most this far between waypoints (m), and
    pub max_cartesian_step_m: f64,
    /// turns at most this much (rad). The executor interpolates joints linearly between
    /// waypoints; dense waypoints keep the hand on the commanded path (a door's arc).
    pub max_cartesian_step_rad: f64,
    /// IK solutions of the first waypoint tried as starts of a branch (the first from the
    /// start configuration, the others from seeded random restarts), most room to the joint
    /// limits (the smallest normalised margin largest) first.
    pub pregrasp_candidates: u32,
    /// Largest change of any joint between consecutive waypoints (rad / m); a larger jump means
    /// IK switched to another branch, and the joint-space line between them would leave the path.
    pub max_joint_step: f64,
    /// Seeded restarts near the previous solution when a waypoint does not converge on its
    /// branch from it.
    pub tracking_restarts: u32,
    /// Largest perturbation of a joint for those restarts (rad / m).
    pub tracking_spread: f64,
    /// How often a Cartesian step may be halved to keep a branch (2: down to a quarter).
    pub tracking_halvings: u32,
    /// Resolution of the turn about the vertical for `free_yaw` steps, degrees.
    pub yaw_step_deg: f64,
    /// After a pick, the hand is drawn back horizontally until the tool is at most this far
    /// from the base's centre (m), keeping its height and orientation (the retreat); 0: none.
    pub carry_distance_m: f64,
    /// Then the arm folds to a carry posture in which, where it can, it and the object reach no
    /// farther from the base's vertical axis than this (m): the tool over the base, the object
    /// kept upright (turned about the vertical at most). `None`: as far as the arm in the start
    /// configuration's tucked home reaches (0.48 m for TIAGo++: its elbow), so the robot drives
    /// with the object no wider than it stands without one. 0: no fold.
    pub carry_radius_m: Option<f64>,
    /// Collision-free carry postures compared when none is within the radius.
    pub carry_candidates: u32,
    /// Height range of the tool in the carry posture (the lift's height clamped to it), so the
    /// carried object clears tables and counters (0.72-0.9 m here) wherever the robot drives.
    pub carry_height_m: [f64; 2],
    /// Seed of the IK restarts (mixed with the request, so a replay reproduces results).
    pub seed: u64,
}

impl Default for ValidatorConfig {
    fn default() -> Self {
        ValidatorConfig {
            urdf_path: None,
            repo_root: None,
            // Attempts, not time: a replay must reproduce the validator's answers, and a time
            // budget depends on the machine and its load.
            ik: IkConfig { max_attempts: 100, time_budget_us: None, ..IkConfig::default() },
            collision: CollisionConfig::default(),
            scene: SceneSettings::default(),
            grasp_frame_from_tool: iso_to_pose3(&default_tip_from_tool()),
            start_configuration: HOME.to_vec(),
            check_start_self_collision: false,
            pregrasp_distance_m: 0.10,
            max_cartesian_step_m: 0.02,
            max_cartesian_step_rad: 0.1,
            max_joint_step: 0.5,
            pregrasp_candidates: 8,
            tracking_restarts: 8,
            tracking_spread: 0.15,
            tracking_halvings: 2,
            yaw_step_deg: 15.0,
            carry_distance_m: 0.45,
            carry_radius_m: None,
            carry_candidates: 6,
            carry_height_m: [0.95, 1.05],
            seed: 0,
        }
    }
}

impl Validate for ValidatorConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        non_negative("pregrasp_distance_m", self.pregrasp_distance_m)?;
        positive("max_cartesian_step_m", self.max_cartesian_step_m)?;
        positive("max_cartesian_step_rad", self.max_cartesian_step_rad)?;
        positive("max_joint_step", self.max_joint_step)?;
        non_negative("tracking_spread", self.tracking_spread)?;
        positive_at_most("yaw_step_deg", self.yaw_step_deg, 180.0)?;
        non_negative("carry_distance_m", self.carry_distance_m)?;
        if let Some(r) = self.carry_radius_m {
            non_negative("carry_radius_m", r)?;
        }
        let [low, high] = self.carry_height_m;
        if !(low.is_finite() && high.is_finite() && low <= high) {
            return Err(ConfigError::at(
                "carry_height_m",
                format!("must be a finite [low, high], got [{low}, {high}]"),
            ));
        }
        at_least_one("pregrasp_candidates", self.pregrasp_candidates)?;
        at_least_one("ik.max_attempts", self.ik.max_attempts)?;
        self.scene.validate().map_err(|e| e.within("scene"))?;
        pose3_to_iso(&self.grasp_frame_from_tool).map_err(|e| ConfigError::at("grasp_frame_from_tool", e))?;
        Ok(())
    }
}

/// The simulator's tucked home (`sim_bridge/robot.py`: torso 0.15 m, TIAGo's home arm pose).
pub const HOME: [f64; 8] = [0.15, 0.2, -1.17, -0.2, 1.94, -1.57, 1.37, 0.0];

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

/// Whether collisions decide the search (`Enforce`, the validator) or are only reported for a
/// given motion (`Ignore`: plan by IK alone, then [`Validator::first_contact`]; the agreement
/// benchmark executes such motions in the simulator whatever the verdict).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Collisions {
    Enforce,
    Ignore,
}

/// What happens on arrival at a waypoint (the judge's waypoint flags).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Event {
    None,
    /// Gripper open (the first waypoint of a pick or an opening).
    Open,
    /// Gripper close and attach the step's object.
    Attach,
    /// Gripper open and detach the held object.
    Release,
}

/// A tool target of the motion (world frame) with its label and event.
#[derive(Debug, Clone)]
struct Target {
    pose: Isometry3<f64>,
    label: String,
    event: Event,
}

/// A planned motion: joint vectors with their targets' labels and events.
#[derive(Debug, Clone)]
pub struct Motion {
    pub waypoints: Vec<Vec<f64>>,
    events: Vec<Event>,
    /// Index of the attach waypoint (picks, openings).
    attach_at: Option<usize>,
    pub grasp_index: Option<u32>,
    pub yaw_offset_rad: f64,
}

/// A tool target reached, and the joints that reach it.
type Reached = (Isometry3<f64>, Vec<f64>);

/// A failure with how far the motion got (for choosing which failure to report).
struct Fail {
    at: usize,
    failure: ValidationFailure,
}

fn fail(at: usize, label: &str, kind: ValidationFailureKind, detail: String, contact: Option<&Contact>) -> Fail {
    Fail {
        at,
        failure: ValidationFailure {
            kind,
            waypoint: Some(at as u32),
            waypoint_label: Some(label.to_string()),
            link: contact.map(|c| c.link.clone()),
            other: contact.map(|c| c.other.clone()),
            self_collision: contact.is_some_and(|c| c.self_collision),
            detail,
        },
    }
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
    (1..=n).map(|k| interpolate(a, b, k as f64 / n as f64)).collect()
}

fn interpolate(a: &Isometry3<f64>, b: &Isometry3<f64>, f: f64) -> Isometry3<f64> {
    let t = a.translation.vector.lerp(&b.translation.vector, f);
    let r = a.rotation.try_slerp(&b.rotation, f, 1e-9).unwrap_or(b.rotation);
    Isometry3::from_parts(Translation3::from(t), r)
}

/// `world_from_world'` turning by `yaw` about the vertical through `(x, y)`.
fn turn_about_vertical(x: f64, y: f64, yaw: f64) -> Isometry3<f64> {
    let r = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
    let c = Vector3::new(x, y, 0.0);
    Isometry3::from_parts(Translation3::from(c - r * c), r)
}

/// The turns about the vertical a free-yaw step may take: every `step_deg`, all round, in
/// (-pi, pi], starting at 0.
pub fn yaw_turns(step_deg: f64) -> Vec<f64> {
    let n = (360.0 / step_deg).round().max(1.0) as usize;
    (0..n).map(|k| wrap_angle((k as f64 * step_deg).to_radians())).collect()
}

/// Orders `turns` nearest to facing the robot first: the approach's heading turned by the yaw
/// against `bearing` (from the base to the vertical the step turns about). Stable, so ties keep
/// their order; a vertical approach has no heading and leaves the order as it is.
pub fn sort_turns_facing(turns: &mut [f64], approach: &Vector3<f64>, bearing: f64) {
    if approach.x.hypot(approach.y) > 1e-3 {
        let heading = approach.y.atan2(approach.x);
        turns.sort_by(|a, b| {
            wrap_angle(heading + a - bearing).abs().total_cmp(&wrap_angle(heading + b - bearing).abs())
        });
    }
}

/// Joint-space steps the judge takes from `a` to `b` (its rule: the largest joint change in
/// steps of at most `step`, at least one), each configuration after `a`.
pub fn judge_steps(a: &[f64], b: &[f64], step: f64) -> Vec<Vec<f64>> {
    let span = a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max);
    let n = ((span / step).ceil() as usize).max(1);
    (1..=n).map(|i| a.iter().zip(b).map(|(x, y)| x + (y - x) * i as f64 / n as f64).collect()).collect()
}

/// The kinematics + collision model and the validation logic.
#[derive(Debug)]
pub struct Validator {
    pub config: ValidatorConfig,
    pub solver: IkSolver,
    pub collision: CollisionModel,
    /// The carry posture's largest reach (`carry_radius_m`, resolved).
    pub carry_radius_m: f64,
}

/// A request, parsed and checked once.
struct Parsed {
    world_from_base: Isometry3<f64>,
    base_from_world: Isometry3<f64>,
    start: Vec<f64>,
    grasps: Vec<Isometry3<f64>>,
    motion: Vec<Isometry3<f64>>,
    release: Vec<Isometry3<f64>>,
    object_pose: Isometry3<f64>,
    /// `object_from_tool` of the held object (place steps).
    object_from_tool: Option<Isometry3<f64>>,
    joint_step: f64,
}

impl Validator {
    /// Loads the URDF and builds the IK and collision models.
    pub fn new(config: ValidatorConfig) -> Result<Validator, ModelError> {
        let path = find_tiago_urdf(config.urdf_path.as_deref(), config.repo_root.as_deref())?;
        let model = RobotModel::tiago_left(&path)?;
        Self::from_model(model, config)
    }

    /// Builds the validator on `model`; the config is validated here too, for callers that
    /// did not parse it as a node's config.
    pub fn from_model(model: RobotModel, config: ValidatorConfig) -> Result<Validator, ModelError> {
        config.validate()?;
        if config.start_configuration.len() != model.dof() || !model.within_limits(&config.start_configuration, 1e-9) {
            return Err(ConfigError::at(
                "start_configuration",
                format!("{:?} is not {} values within the joint limits", config.start_configuration, model.dof()),
            )
            .into());
        }
        let tip_from_tool =
            pose3_to_iso(&config.grasp_frame_from_tool).map_err(|e| ConfigError::at("grasp_frame_from_tool", e))?;
        let mut collision = CollisionModel::build(&model, &config.collision).map_err(|e| e.within("collision"))?;
        let carry_radius_m = config
            .carry_radius_m
            .unwrap_or_else(|| collision.arm_reach(&model, &config.start_configuration, &Isometry3::identity()));
        let solver = IkSolver::new(model, tip_from_tool, config.ik.clone(), config.seed);
        Ok(Validator { config, solver, collision, carry_radius_m })
    }

    /// The joint vector in the middle of every range (the reachability query's seed).
    pub fn mid_range(&self) -> Vec<f64> {
        self.solver.model.joints.iter().map(|j| 0.5 * (j.lower + j.upper)).collect()
    }

    /// Position of the tool for `q` in the world (for tests and diagnostics).
    pub fn tool_in_world(&self, q: &[f64], world_from_base: &Isometry3<f64>) -> Vector3<f64> {
        (world_from_base * self.solver.fk_tool(q)).translation.vector
    }

    fn parse(&self, req: &ValidationRequest) -> Result<Parsed, String> {
        let world_from_base = pose2_to_iso(&req.base_pose)?;
        let start = req.start_configuration.clone().unwrap_or_else(|| self.config.start_configuration.clone());
        let model = &self.solver.model;
        if start.len() != model.dof() || start.iter().any(|v| !v.is_finite()) || !model.within_limits(&start, 1e-6) {
            return Err(format!(
                "start configuration {start:?} is not {} finite values within the joint limits",
                model.dof()
            ));
        }
        let poses = |what: &str, v: &[Pose3]| -> Result<Vec<Isometry3<f64>>, String> {
            v.iter().map(|p| pose3_to_iso(p).map_err(|e| format!("{what}: {e}"))).collect()
        };
        let step = &req.step;
        let grasps = poses("grasp", &step.grasps)?;
        let motion = poses("motion", &step.motion)?;
        let release = poses("release", &step.release)?;
        let object_pose = pose3_to_iso(&step.object_pose).map_err(|e| format!("object_pose: {e}"))?;
        let joint_step = req.judge.joint_step;
        if !(joint_step.is_finite() && joint_step > 1e-4) {
            return Err(format!("judge joint step {joint_step} must be finite and > 1e-4"));
        }
        let object_from_tool = match (&step.held, &req.held) {
            (Some(name), Some(h)) if *name == h.object => {
                if release.len() < 2 {
                    return Err(format!(
                        "place step `{}` has {} release poses, expected 2 (above, at)",
                        step.object,
                        release.len()
                    ));
                }
                Some(pose3_to_iso(&h.tool_from_object).map_err(|e| format!("held `{name}`: {e}"))?.inverse())
            }
            (Some(name), held) => {
                return Err(format!(
                    "step `{}` puts down `{name}`, but the hand holds {}",
                    step.object,
                    held.as_ref().map_or("nothing".to_string(), |h| format!("`{}`", h.object))
                ));
            }
            (None, _) if grasps.is_empty() => {
                return Err(format!(
                    "step `{}` of `{}` has no grasps (G_t is empty) and nothing to put down",
                    step.part, step.object
                ));
            }
            (None, _) => None,
        };
        Ok(Parsed {
            base_from_world: world_from_base.inverse(),
            world_from_base,
            start,
            grasps,
            motion,
            release,
            object_pose,
            object_from_tool,
            joint_step,
        })
    }

    /// Validates one request against the obstacle map `grid` (with or without heights).
    pub fn validate(&mut self, req: &ValidationRequest, grid: Option<&OccupancyGrid>) -> ValidationResult {
        self.answer(req, grid, Collisions::Enforce, None)
    }

    /// Validates `req` restricted to grasp `grasp` of G_t (all when `None`).
    pub fn validate_grasp(
        &mut self,
        req: &ValidationRequest,
        grid: Option<&OccupancyGrid>,
        grasp: Option<u32>,
    ) -> ValidationResult {
        self.answer(req, grid, Collisions::Enforce, grasp)
    }

    /// Plans `req` by IK alone (collisions ignored), restricted to grasp `grasp` if given; the
    /// agreement benchmark checks the motion with [`Validator::first_contact`] and executes it.
    pub fn plan_ignoring_collisions(
        &mut self,
        req: &ValidationRequest,
        grid: Option<&OccupancyGrid>,
        grasp: Option<u32>,
    ) -> ValidationResult {
        self.answer(req, grid, Collisions::Ignore, grasp)
    }

    fn answer(
        &mut self,
        req: &ValidationRequest,
        grid: Option<&OccupancyGrid>,
        mode: Collisions,
        only_grasp: Option<u32>,
    ) -> ValidationResult {
        let mut result = ValidationResult {
            request: req.request,
            base_pose: req.base_pose,
            step: req.step_index,
            ok: false,
            trajectory: None,
            grasp_index: None,
            yaw_offset_rad: 0.0,
            held_after: None,
            failure: None,
            checked_configurations: 0,
        };
        let invalid = |detail: String| ValidationFailure {
            kind: ValidationFailureKind::InvalidInput,
            waypoint: None,
            waypoint_label: None,
            link: None,
            other: None,
            detail,
            self_collision: false,
        };
        let parsed = match self.parse(req) {
            Ok(p) => p,
            Err(e) => {
                result.failure = Some(invalid(e));
                return result;
            }
        };
        let targets_for_map: Vec<Isometry3<f64>> = parsed.grasps.iter().chain(&parsed.motion).copied().collect();
        let held = req.held.as_ref().map(|h| (h.object.as_str(), &h.tool_from_object));
        let mut world = match World::build(
            grid,
            &req.objects,
            &req.judge,
            held,
            &req.step.object,
            &parsed.object_pose,
            &targets_for_map,
            &self.config.scene,
        ) {
            Ok(w) => w,
            Err(e) => {
                result.failure = Some(invalid(e));
                return result;
            }
        };
        // Deterministic restarts: the seed mixed with the request's inputs.
        let mix = req.base_pose.x.to_bits()
            ^ req.base_pose.y.to_bits().rotate_left(21)
            ^ req.base_pose.yaw.to_bits().rotate_left(42)
            ^ req.step_index as u64;
        self.solver.reseed(dataflow_api::operator::mix_seed(self.config.seed ^ mix, "ik-validator"));
        let mut checked = 0u32;
        let mut best: Option<Fail> = None;
        for (yaw, grasp, targets) in self.variants(req, &parsed, only_grasp) {
            match self.plan(req, &parsed, &mut world, &targets, grasp, yaw, mode, &mut checked) {
                Ok(motion) => {
                    result.ok = true;
                    result.grasp_index = motion.grasp_index;
                    result.yaw_offset_rad = motion.yaw_offset_rad;
                    result.held_after = self.held_after(req, &parsed, &motion);
                    result.trajectory = Some(self.trajectory(req, &motion));
                    result.checked_configurations = checked;
                    return result;
                }
                Err(mut f) => {
                    let what = match grasp {
                        Some(g) => format!("grasp {g} of {}", parsed.grasps.len()),
                        None => "release".to_string(),
                    };
                    let turn = if req.step.free_yaw {
                        format!(", turned {:+.0} deg", yaw.to_degrees())
                    } else {
                        String::new()
                    };
                    f.failure.detail = format!("{what}{turn}: {}", f.failure.detail);
                    if best.as_ref().is_none_or(|b| f.at > b.at) {
                        best = Some(f);
                    }
                }
            }
        }
        result.failure = Some(best.map(|b| b.failure).unwrap_or_else(|| invalid("no grasp to try".into())));
        result.checked_configurations = checked;
        result
    }

    /// The (turn, grasp, tool targets) combinations to try, in order.
    fn variants(
        &self,
        req: &ValidationRequest,
        p: &Parsed,
        only_grasp: Option<u32>,
    ) -> Vec<(f64, Option<u32>, Vec<Target>)> {
        let c = &self.config;
        // The vertical axis a free-yaw step turns about: the object's (a pick), the release
        // point's (a place).
        let axis = if let Some(at) = p.release.get(1) {
            [at.translation.x, at.translation.y]
        } else {
            [p.object_pose.translation.x, p.object_pose.translation.y]
        };
        let mut yaws = vec![0.0];
        if req.step.free_yaw {
            yaws = yaw_turns(c.yaw_step_deg);
            // Nearest to facing the robot first, by the first key pose's approach.
            let first =
                p.grasps.first().copied().or_else(|| p.release.first().zip(p.object_from_tool).map(|(r, oft)| r * oft));
            if let Some(first) = first {
                let bearing =
                    (axis[1] - p.world_from_base.translation.y).atan2(axis[0] - p.world_from_base.translation.x);
                sort_turns_facing(&mut yaws, &(first.rotation * Vector3::z()), bearing);
            }
        }
        let mut out = Vec::new();
        for &yaw in &yaws {
            let turn = turn_about_vertical(axis[0], axis[1], yaw);
            if let Some(object_from_tool) = p.object_from_tool {
                out.push((yaw, None, self.place_targets(p, &turn, &object_from_tool)));
                continue;
            }
            for (gi, grasp) in p.grasps.iter().enumerate() {
                if only_grasp.is_some_and(|g| g as usize != gi) {
                    continue;
                }
                out.push((yaw, Some(gi as u32), self.grasp_targets(req, p, &turn, gi, grasp)));
            }
        }
        out
    }

    fn densified(&self, keys: &[Target]) -> Vec<Target> {
        let (max_m, max_rad) = (self.config.max_cartesian_step_m, self.config.max_cartesian_step_rad);
        let mut out = vec![keys[0].clone()];
        for key in &keys[1..] {
            let prev = out.last().expect("one target").pose;
            let pieces = densify(&prev, &key.pose, max_m, max_rad);
            let last = pieces.len() - 1;
            for (k, pose) in pieces.into_iter().enumerate() {
                if k == last {
                    out.push(Target { pose, ..key.clone() });
                } else {
                    out.push(Target {
                        pose,
                        label: format!("toward {} ({}/{})", key.label, k + 1, last + 1),
                        event: Event::None,
                    });
                }
            }
        }
        out
    }

    /// Pick / opening: pre-grasp, approach, grasp, motion, and the carry after a pick.
    fn grasp_targets(
        &self,
        req: &ValidationRequest,
        p: &Parsed,
        turn: &Isometry3<f64>,
        gi: usize,
        grasp: &Isometry3<f64>,
    ) -> Vec<Target> {
        let grasp = turn * grasp;
        let pre = grasp * Translation3::new(0.0, 0.0, -self.config.pregrasp_distance_m);
        let mut keys = vec![
            Target { pose: pre, label: "pre_grasp".into(), event: Event::Open },
            Target { pose: grasp, label: "grasp".into(), event: Event::Attach },
        ];
        // The motion is given for the first grasp; the object moves rigidly with the hand, so for
        // grasp i it is m_k * g_0^-1 * g_i (and turned with the grasp).
        let first_from_this = p.grasps[0].inverse() * p.grasps[gi];
        for (k, m) in p.motion.iter().enumerate() {
            keys.push(Target { pose: turn * m * first_from_this, label: format!("motion {k}"), event: Event::None });
        }
        if req.step.primitive == "pick" && self.config.carry_distance_m > 0.0 {
            let last = keys.last().expect("grasp").pose;
            let base = p.world_from_base.translation.vector;
            let d = Vector3::new(last.translation.x - base.x, last.translation.y - base.y, 0.0);
            let dist = d.norm();
            if dist > self.config.carry_distance_m {
                let back = d * ((self.config.carry_distance_m - dist) / dist);
                keys.push(Target {
                    pose: Translation3::from(back) * last,
                    label: "retreat".into(),
                    event: Event::None,
                });
            }
        }
        self.densified(&keys)
    }

    /// Place / throw: pre-release (above, backed off along the approach), above, release.
    fn place_targets(&self, p: &Parsed, turn: &Isometry3<f64>, object_from_tool: &Isometry3<f64>) -> Vec<Target> {
        let above = turn * p.release[0] * object_from_tool;
        let at = turn * p.release[1] * object_from_tool;
        let pre = above * Translation3::new(0.0, 0.0, -self.config.pregrasp_distance_m);
        let keys = [
            Target { pose: pre, label: "pre_release".into(), event: Event::None },
            Target { pose: above, label: "above_release".into(), event: Event::None },
            Target { pose: at, label: "release".into(), event: Event::Release },
        ];
        self.densified(&keys)
    }

    /// The IK solutions of the first target to start branches from, best margin first.
    fn first_solutions(&mut self, target: &IkTarget, start: &[f64]) -> Result<Vec<Vec<f64>>, IkError> {
        let first = self.solver.solve(target, start)?;
        let limits: Vec<(f64, f64)> = self.solver.model.joints.iter().map(|j| (j.lower, j.upper)).collect();
        let margin = |q: &[f64]| -> f64 {
            limits.iter().zip(q).map(|(&(lo, hi), &v)| (v - lo).min(hi - v) / (hi - lo)).fold(f64::INFINITY, f64::min)
        };
        let mut found = vec![first.q];
        for _ in 1..self.config.pregrasp_candidates {
            let seed = self.solver.random_q();
            if let Ok(s) = self.solver.solve(target, &seed) {
                // Distinct branches only.
                if found.iter().all(|f| f.iter().zip(&s.q).any(|(a, b)| (a - b).abs() > 0.2)) {
                    found.push(s.q);
                }
            }
        }
        found.sort_by(|a, b| margin(b).total_cmp(&margin(a)));
        Ok(found)
    }

    /// Solves `to` from `from_q` (whose tool pose is `from_pose`) on its branch: directly, with
    /// restarts near it, then by halving the Cartesian step. Returns the (pose, q) of every
    /// target reached, ending at `to`.
    fn track(
        &mut self,
        from_q: &[f64],
        from_pose: &Isometry3<f64>,
        to: &Isometry3<f64>,
        base_from_world: &Isometry3<f64>,
        free_axis: bool,
        halvings: u32,
    ) -> Result<Vec<Reached>, IkError> {
        let target = IkTarget { base_from_tool: base_from_world * to, free_axis_rotation: free_axis };
        let c = &self.config;
        let (restarts, spread, max_step) = (c.tracking_restarts, c.tracking_spread, c.max_joint_step);
        match self.solver.solve_near(&target, from_q, restarts, spread, max_step) {
            Ok(s) => Ok(vec![(*to, s.q)]),
            Err(e)
                if halvings == 0
                    || matches!(
                        e,
                        IkError::OutOfReach { .. } | IkError::InvalidTarget(_) | IkError::InvalidSeed(_)
                    ) =>
            {
                Err(e)
            }
            Err(_) => {
                let mid = interpolate(from_pose, to, 0.5);
                let mut first = self.track(from_q, from_pose, &mid, base_from_world, free_axis, halvings - 1)?;
                let q_mid = first.last().expect("reached").1.clone();
                let second = self.track(&q_mid, &mid, to, base_from_world, free_axis, halvings - 1)?;
                first.extend(second);
                Ok(first)
            }
        }
    }

    /// Plans one variant: branches of the first target, each tracked through the rest.
    #[allow(clippy::too_many_arguments)] // the request, its parsed form, the world and the variant
    fn plan(
        &mut self,
        req: &ValidationRequest,
        p: &Parsed,
        world: &mut World,
        targets: &[Target],
        grasp: Option<u32>,
        yaw: f64,
        mode: Collisions,
        checked: &mut u32,
    ) -> Result<Motion, Fail> {
        let modes: &[bool] = if req.step.free_axis_rotation { &[false, true] } else { &[false] };
        let mut best: Option<Fail> = None;
        for &free_axis in modes {
            let first = IkTarget { base_from_tool: p.base_from_world * targets[0].pose, free_axis_rotation: free_axis };
            let starts = match self.first_solutions(&first, &p.start) {
                Ok(s) => s,
                Err(e) => {
                    let f = fail(0, &targets[0].label, ik_failure(&e), e.to_string(), None);
                    if best.as_ref().is_none_or(|b| f.at >= b.at) {
                        best = Some(f);
                    }
                    continue;
                }
            };
            for q0 in starts {
                match self.branch(req, p, world, targets, q0, free_axis, mode, checked) {
                    Ok((waypoints, events, attach_at)) => {
                        return Ok(Motion { waypoints, events, attach_at, grasp_index: grasp, yaw_offset_rad: yaw });
                    }
                    Err(f) => {
                        if best.as_ref().is_none_or(|b| f.at > b.at) {
                            best = Some(f);
                        }
                    }
                }
            }
        }
        Err(best.expect("one mode ran"))
    }

    /// One branch from `q0` (the first target's solution) through every target, with the
    /// judge's checks of every segment from the start configuration on.
    #[allow(clippy::too_many_arguments)]
    #[allow(clippy::type_complexity)]
    fn branch(
        &mut self,
        req: &ValidationRequest,
        p: &Parsed,
        world: &mut World,
        targets: &[Target],
        q0: Vec<f64>,
        free_axis: bool,
        mode: Collisions,
        checked: &mut u32,
    ) -> Result<(Vec<Vec<f64>>, Vec<Event>, Option<usize>), Fail> {
        let step_object = world.object_index(&req.step.object);
        let mut situation = initial_situation(world);
        let initially_held = world.held.clone();
        let restore = |world: &mut World| world.held = initially_held.clone();
        let mut waypoints = vec![q0];
        let mut events = vec![targets[0].event];
        let mut attach_at = None;
        // The transit from the start configuration to the first waypoint.
        if mode == Collisions::Enforce {
            let self_collision = self.config.check_start_self_collision;
            if let Err(f) = self.check_segment(
                p,
                world,
                &situation,
                &p.start.clone(),
                &waypoints[0].clone(),
                0,
                &targets[0].label,
                self_collision,
                checked,
            ) {
                restore(world);
                return Err(f);
            }
        }
        let mut pose_prev = targets[0].pose;
        approaching(&mut situation, world, req);
        for (i, t) in targets.iter().enumerate().skip(1) {
            let from = waypoints.last().expect("first").clone();
            let reached = match self.track(
                &from,
                &pose_prev,
                &t.pose,
                &p.base_from_world,
                free_axis,
                self.config.tracking_halvings,
            ) {
                Ok(r) => r,
                Err(e) => {
                    restore(world);
                    let kind = match e {
                        IkError::OutOfReach { .. } | IkError::JointLimits { .. } => ik_failure(&e),
                        _ => ValidationFailureKind::NoConvergence,
                    };
                    let detail = format!("no continuous IK branch to it from the previous waypoint ({e})");
                    return Err(fail(i, &t.label, kind, detail, None));
                }
            };
            let last = reached.len() - 1;
            for (k, (pose, q)) in reached.into_iter().enumerate() {
                // The segment into the attach waypoint may touch the object to grasp.
                let (event, label) = if k == last {
                    (t.event, t.label.clone())
                } else {
                    (Event::None, format!("{} (halved {}/{})", t.label, k + 1, last + 1))
                };
                let mut seg = situation.clone();
                if event == Event::Attach
                    && let Some(o) = step_object
                {
                    seg.hand_may_touch.push(o);
                }
                if mode == Collisions::Enforce {
                    let from = waypoints.last().expect("first").clone();
                    if let Err(f) =
                        self.check_segment(p, world, &seg, &from, &q, waypoints.len(), &label, true, checked)
                    {
                        restore(world);
                        return Err(f);
                    }
                }
                waypoints.push(q.clone());
                events.push(event);
                pose_prev = pose;
                match event {
                    Event::Attach => {
                        attach_at = Some(waypoints.len() - 1);
                        situation = seg;
                        let tool = p.world_from_base * self.solver.fk_tool(&q);
                        grasp(world, &mut situation, step_object, &tool);
                    }
                    Event::Release => {
                        situation.holding = false;
                    }
                    _ => {}
                }
            }
        }
        if req.step.primitive == "pick" && self.carry_radius_m > 0.0 {
            let from = waypoints.last().expect("first").clone();
            match self.fold_to_carry(p, world, &situation, &from, mode, checked) {
                Ok(q) => {
                    waypoints.push(q);
                    events.push(Event::None);
                }
                Err(detail) => {
                    restore(world);
                    return Err(fail(waypoints.len(), "carry", ValidationFailureKind::NoConvergence, detail, None));
                }
            }
        }
        restore(world);
        Ok((waypoints, events, attach_at))
    }

    /// The carry posture after a pick: the tool over the base (a few spots in front of the
    /// shoulder, at the lift's height within `carry_height_m`), the object upright (the tool
    /// turned about the vertical in 30 deg steps), tried with the object nearest the base first:
    /// the first whose joint-space move from `from` is free and whose arm and object reach no
    /// farther than the carry radius, else the most compact of the first `carry_candidates`
    /// free ones. A fixed order, so the answer is deterministic.
    fn fold_to_carry(
        &mut self,
        p: &Parsed,
        world: &World,
        situation: &Situation,
        from: &[f64],
        mode: Collisions,
        checked: &mut u32,
    ) -> Result<Vec<f64>, String> {
        let base_from_tool = self.solver.fk_tool(from);
        let [lo, hi] = self.config.carry_height_m;
        let z = base_from_tool.translation.z.clamp(lo, hi);
        // Where the held object sits from the tool (the centre of its parts), to try first the
        // turns that bring it over the base.
        let held_offset = match (&world.held, situation.holding) {
            (Some(h), true) if !h.tool_from_part.is_empty() => {
                h.tool_from_part.iter().map(|t| t.translation.vector).sum::<Vector3<f64>>()
                    / h.tool_from_part.len() as f64
            }
            _ => Vector3::zeros(),
        };
        let mut candidates = Vec::new();
        for turn in [0.0f64, 30.0, -30.0, 60.0, -60.0, 90.0, -90.0, 120.0, -120.0, 150.0, -150.0, 180.0] {
            let rotation = UnitQuaternion::from_euler_angles(0.0, 0.0, turn.to_radians()) * base_from_tool.rotation;
            for [x, y] in [[0.25, 0.15], [0.3, 0.2], [0.25, 0.25], [0.35, 0.15], [0.35, 0.25], [0.2, 0.2]] {
                let object = Vector3::new(x, y, z) + rotation * held_offset;
                candidates.push((object.x.hypot(object.y), x, y, rotation));
            }
        }
        // Stable: ties keep the order above (smaller turns, nearer spots first).
        candidates.sort_by(|a, b| a.0.total_cmp(&b.0));
        let mut best: Option<(f64, Vec<f64>)> = None;
        let mut free = 0;
        let mut last_contact = String::from("no candidate reachable");
        for (_, x, y, rotation) in candidates {
            if free >= self.config.carry_candidates {
                break;
            }
            let target = IkTarget {
                base_from_tool: Isometry3::from_parts(Translation3::new(x, y, z), rotation),
                free_axis_rotation: false,
            };
            let Ok(sol) = self.solver.solve(&target, from) else { continue };
            if mode == Collisions::Enforce
                && let Err(f) = self.check_segment(p, world, situation, from, &sol.q, 0, "carry", true, checked)
            {
                last_contact = f.failure.detail;
                continue;
            }
            free += 1;
            let tool = p.world_from_base * self.solver.fk_tool(&sol.q);
            let mut reach = self.collision.arm_reach(&self.solver.model, &sol.q, &p.world_from_base);
            if situation.holding {
                let c = p.world_from_base.translation.vector;
                for h in crate::scene::place_held(world, &tool) {
                    reach = reach.max(crate::collision::horizontal_reach(h.solid.shape.as_ref(), &h.pose, c.x, c.y));
                }
            }
            if reach <= self.carry_radius_m {
                return Ok(sol.q);
            }
            if best.as_ref().is_none_or(|b| reach < b.0) {
                best = Some((reach, sol.q));
            }
        }
        best.map(|b| b.1).ok_or_else(|| {
            format!("no carry posture over the base is reachable without contact (last: {last_contact})")
        })
    }

    /// The judge's steps from `from` to `to`, each checked; the failure names the waypoint.
    #[allow(clippy::too_many_arguments)]
    fn check_segment(
        &mut self,
        p: &Parsed,
        world: &World,
        situation: &Situation,
        from: &[f64],
        to: &[f64],
        at: usize,
        label: &str,
        self_collision: bool,
        checked: &mut u32,
    ) -> Result<(), Fail> {
        let steps = judge_steps(from, to, p.joint_step);
        let n = steps.len();
        for (s, q) in steps.into_iter().enumerate() {
            *checked += 1;
            let tool = p.world_from_base * self.solver.fk_tool(&q);
            if let Some(c) = self.collision.check_world(
                &self.solver.model,
                &q,
                &p.world_from_base,
                &tool,
                world,
                situation,
                self_collision,
            ) {
                let where_ = if s + 1 == n {
                    "at the waypoint".to_string()
                } else {
                    format!("on the way to it (step {}/{n})", s + 1)
                };
                return Err(fail(
                    at,
                    label,
                    ValidationFailureKind::Collision,
                    format!("{} hits {} {where_}", c.link, c.other),
                    Some(&c),
                ));
            }
        }
        Ok(())
    }

    /// The first contact of a motion, as the judge would meet it (every segment from `start`,
    /// world and self-collision as in [`Validator::validate`]); `None` if it is free.
    pub fn first_contact(
        &mut self,
        req: &ValidationRequest,
        grid: Option<&OccupancyGrid>,
        trajectory: &ArmTrajectory,
    ) -> Result<Option<ValidationFailure>, String> {
        let p = self.parse(req)?;
        let targets: Vec<Isometry3<f64>> = p.grasps.iter().chain(&p.motion).copied().collect();
        let held = req.held.as_ref().map(|h| (h.object.as_str(), &h.tool_from_object));
        let mut world = World::build(
            grid,
            &req.objects,
            &req.judge,
            held,
            &req.step.object,
            &p.object_pose,
            &targets,
            &self.config.scene,
        )?;
        let step_object = world.object_index(&req.step.object);
        let mut situation = initial_situation(&world);
        let mut from = p.start.clone();
        let mut checked = 0;
        for (i, w) in trajectory.waypoints.iter().enumerate() {
            if i == 1 {
                approaching(&mut situation, &world, req);
            }
            let mut seg = situation.clone();
            let attach = w.attach.is_some();
            if attach && let Some(o) = step_object {
                seg.hand_may_touch.push(o);
            }
            let self_collision = i > 0 || self.config.check_start_self_collision;
            if let Err(f) = self.check_segment(
                &p,
                &world,
                &seg,
                &from,
                &w.positions,
                i,
                &format!("waypoint {i}"),
                self_collision,
                &mut checked,
            ) {
                return Ok(Some(f.failure));
            }
            if attach {
                situation = seg;
                let tool = p.world_from_base * self.solver.fk_tool(&w.positions);
                grasp(&mut world, &mut situation, step_object, &tool);
            }
            if w.detach {
                situation.holding = false;
            }
            from = w.positions.clone();
        }
        Ok(None)
    }

    fn held_after(&self, req: &ValidationRequest, p: &Parsed, motion: &Motion) -> Option<HeldObject> {
        if req.step.primitive != "pick" {
            return None;
        }
        let at = motion.attach_at?;
        let tool = p.world_from_base * self.solver.fk_tool(&motion.waypoints[at]);
        let object = req
            .objects
            .iter()
            .find(|o| o.name == req.step.object)
            .and_then(|o| pose3_to_iso(&o.pose).ok())
            .unwrap_or(p.object_pose);
        Some(HeldObject { object: req.step.object.clone(), tool_from_object: iso_to_pose3(&(tool.inverse() * object)) })
    }

    fn trajectory(&self, req: &ValidationRequest, motion: &Motion) -> ArmTrajectory {
        let waypoints = motion
            .waypoints
            .iter()
            .zip(&motion.events)
            .map(|(q, e)| {
                let (gripper, attach, detach) = match e {
                    Event::None => (None, None, false),
                    Event::Open => (Some(GripperAction::Open), None, false),
                    Event::Attach => (Some(GripperAction::Close), Some(req.step.object.clone()), false),
                    Event::Release => (Some(GripperAction::Open), None, true),
                };
                ArmWaypoint { positions: q.clone(), gripper, attach, detach }
            })
            .collect();
        ArmTrajectory { joint_names: self.solver.model.joint_names(), waypoints }
    }
}

/// What the hand may touch when the motion starts: what it holds.
fn initial_situation(world: &World) -> Situation {
    let mut situation = Situation { holding: world.held.is_some(), ..Situation::default() };
    if let Some(h) = &world.held {
        situation.hand_may_touch.push(h.object);
    }
    situation
}

/// From the first waypoint on (the approach), the hand may graze the object it reaches for (a
/// pick's or an opening's) by half the judge's tolerance; not on the transit to it.
fn approaching(situation: &mut Situation, world: &World, req: &ValidationRequest) {
    if !req.step.is_place()
        && let Some(o) = world.object_index(&req.step.object)
        && !situation.hand_grazes.contains(&o)
    {
        situation.hand_grazes.push(o);
    }
}

/// The judge's attach at a grasp with the tool at `tool`: a door follows the hand about its
/// hinge from here on, a free object moves with the hand.
fn grasp(world: &mut World, situation: &mut Situation, step_object: Option<usize>, tool: &Isometry3<f64>) {
    let Some(o) = step_object else { return };
    if world.objects[o].door.is_some() {
        situation.door_held = Some((o, tool.translation.vector));
    } else {
        world.held = Some(HeldSolids::attach(world, o, tool));
        situation.holding = true;
    }
}
