//! The reachability term of the "Ours + reachability" sampler (issue 13): for a candidate base
//! pose, how well the arm can act from there on the step being placed, a score in [0, 1].
//!
//! **What it uses**, and nothing else: the *perceived* obstacle map with heights (the
//! `local-map` node's `obstacles`), the step's grasp set G_t with its `free_axis_rotation` and
//! `free_yaw` flags (given to every method, as in the paper), the step's object position p_t
//! (the `Task`'s, the vertical a `free_yaw` grasp turns about) and the affordance point g the
//! method itself chose (a place or throw step has no G_t: the hand is scored above g, see
//! [`ReachStep::target_point`]). No object models, no reference base, no release poses.
//!
//! **The score** of a base: the mean over the grasps of G_t of
//! `0.5 + 0.5 * margin` for a grasp that has a collision-free IK solution there, its transit
//! from the tucked home free too (checked coarsely, `transit_step_rad`; margin: the
//! solution's smallest distance to a joint limit, normalised by the joint's range and scaled to
//! [0, 1]), 0 for one that has none. So a base where every grasp is solved scores at least 0.5,
//! and among those the ones that leave the arm room to move score higher: the score is not a
//! step function of the base. A `free_yaw` grasp counts as solved when one of its turns about
//! the object's vertical (every `yaw_step_deg`, nearest to facing the base first, at most
//! `max_turns`) is. A base whose targets are all beyond the arm's reach bound scores 0 without
//! an IK iteration.
//!
//! **Deterministic**: a base is quantised (`quantum_m`, `quantum_rad`) and scored at its
//! quantised pose with IK restarts seeded from the step's seed and the quantised pose only, so
//! its score does not depend on the order of evaluation, the other candidates or the number of
//! threads. Every bound is a count (IK attempts, turns), never a time. Scores are cached per
//! quantised base for the step; the world (the map's columns) is built once per step.

use std::collections::HashMap;
use std::path::PathBuf;

use dataflow_api::geometry::wrap_angle;
use dataflow_api::messages::sensor::{OccupancyGrid, Pose2, Pose3};
use dataflow_api::messages::sim::JudgeSettings;
use dataflow_api::operator::mix_seed;
use dataflow_api::{ConfigError, Validate};
use nalgebra::{Isometry3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::collision::{CollisionConfig, CollisionModel};
use crate::ik::{IkConfig, IkSolver, IkTarget, default_tip_from_tool};
use crate::model::{RobotModel, find_tiago_urdf};
use crate::rules::{at_least_one, positive, positive_at_most};
use crate::scene::{SceneSettings, Situation, World};
use crate::validator::{HOME, judge_steps, pose2_to_iso, pose3_to_iso, sort_turns_facing, yaw_turns};

/// Settings of the reachability term. Defaults documented per field.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ReachTermConfig {
    /// Path of `tiago_dual.urdf`; default: `$TIAGO_URDF`, else found in `<repo>/.venv`.
    pub urdf_path: Option<PathBuf>,
    /// Repository root used to find the venv; default: from this crate's build location.
    pub repo_root: Option<PathBuf>,
    /// IK per grasp and turn: default 3 attempts (the first from the middle of every joint
    /// range, then seeded restarts), no time budget. A thousand bases a round cannot afford the
    /// validator's 100: this is a score, the validator still decides.
    pub ik: IkConfig,
    /// Resolution of the turns of a `free_yaw` grasp about the object's vertical, degrees
    /// (the validator's 15).
    pub yaw_step_deg: f64,
    /// Turns of a `free_yaw` grasp tried per base, nearest to facing the base first. Default 3.
    pub max_turns: u32,
    /// Quantum of the base position, metres (scores, seeds and the cache are per quantised
    /// base). Default 0.01.
    pub quantum_m: f64,
    /// Quantum of the base yaw, radians. Default 0.01.
    pub quantum_rad: f64,
    /// Threads scoring a round's candidates; 0: the machine's available parallelism (at most 8).
    pub threads: usize,
    /// Place and throw steps (empty G_t): the tool is scored this far above g, metres (the hand
    /// holds the object above where it goes). Default 0.15.
    pub release_height_m: f64,
    /// The contact margin of the arm against the map's columns, metres. Default 0.005 (the
    /// judge's tolerance).
    pub contact_tolerance_m: f64,
    /// How the obstacle map is read (see [`SceneSettings`]): the cells within
    /// `target_clearance_radius_m` of a grasp are the grasped part's own and are cleared.
    pub scene: SceneSettings,
    /// The transit from the tucked home ([`HOME`]) to a grasp's solution (not a release's) is checked (the
    /// robot's self-collision and the map) at joint steps of at most this much, radians; `None`
    /// checks the solution only. Default 0.25: the validator refuses a reach whose transit
    /// sweeps the forearm through the torso (most of the collisions left at the bases the
    /// term preferred without it), and a coarse check finds most of those.
    pub transit_step_rad: Option<f64>,
}

impl Default for ReachTermConfig {
    fn default() -> Self {
        ReachTermConfig {
            urdf_path: None,
            repo_root: None,
            ik: IkConfig { max_attempts: 3, time_budget_us: None, ..IkConfig::default() },
            yaw_step_deg: 15.0,
            max_turns: 3,
            quantum_m: 0.01,
            quantum_rad: 0.01,
            threads: 0,
            release_height_m: 0.15,
            contact_tolerance_m: 0.005,
            scene: SceneSettings::default(),
            transit_step_rad: Some(0.25),
        }
    }
}

impl Validate for ReachTermConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        positive_at_most("yaw_step_deg", self.yaw_step_deg, 180.0)?;
        at_least_one("max_turns", self.max_turns)?;
        positive("quantum_m", self.quantum_m)?;
        positive("quantum_rad", self.quantum_rad)?;
        if !self.release_height_m.is_finite() {
            return Err(ConfigError::at("release_height_m", format!("must be finite, got {}", self.release_height_m)));
        }
        if !(self.contact_tolerance_m.is_finite() && (0.0..0.1).contains(&self.contact_tolerance_m)) {
            return Err(ConfigError::at(
                "contact_tolerance_m",
                format!("must be in [0, 0.1), got {}", self.contact_tolerance_m),
            ));
        }
        at_least_one("ik.max_attempts", self.ik.max_attempts)?;
        if let Some(budget) = self.ik.time_budget_us {
            return Err(ConfigError::at(
                "ik.time_budget_us",
                format!("must be unset (null), got {budget}: scores must not depend on the machine's speed"),
            ));
        }
        if let Some(step) = self.transit_step_rad {
            positive_at_most("transit_step_rad", step, 1.0)?;
        }
        self.scene.validate().map_err(|e| e.within("scene"))
    }
}

/// Why the term cannot score.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReachError {
    #[error("reachability term config: {0}")]
    Config(ConfigError),
    #[error("reachability term: the robot model: {0}")]
    Model(String),
    #[error(
        "reachability term: the obstacle map has no heights layer (wire `local_map/obstacles`, the map with the perceived heights, not the plain occupancy grid)"
    )]
    ObstaclesWithoutHeights,
    #[error("reachability term: the obstacle map is unusable: {0}")]
    BadObstacles(String),
    #[error("reachability term: grasp {index} of G_t: {detail}")]
    BadGrasp { index: usize, detail: String },
    #[error("reachability term: {what} {value:?} is not finite")]
    NonFinite { what: &'static str, value: Vec<f64> },
    #[error("reachability term: base pose {index} ({pose:?}) is not finite")]
    NonFiniteBase { index: usize, pose: Pose2 },
    #[error("reachability term: no step begun (call begin_step first)")]
    NoStep,
}

impl ReachError {
    /// An error of [`ReachTerm::new`] as an error of its config: a fault of the URDF is the
    /// config's `urdf_path` when the config names the file (`urdf_configured`), else the
    /// environment's (`$TIAGO_URDF`, the venv) and the config's as a whole.
    pub fn into_config_error(self, urdf_configured: bool) -> ConfigError {
        match self {
            ReachError::Config(e) => e,
            e if urdf_configured => ConfigError::at("urdf_path", e.to_string()),
            e => ConfigError::new(e.to_string()),
        }
    }
}

/// The inputs of one step (see the module docs for why these and only these).
#[derive(Debug, Clone, Copy)]
pub struct ReachStep<'a> {
    /// The perceived obstacle map with heights (`local_map/obstacles`).
    pub obstacles: &'a OccupancyGrid,
    /// G_t, `world_from_grasp` (z = approach). Empty: a place or throw step.
    pub grasps: &'a [Pose3],
    pub free_axis_rotation: bool,
    pub free_yaw: bool,
    /// The vertical a `free_yaw` grasp turns about: the step's object position p_t.
    pub yaw_axis: [f64; 2],
    /// The affordance point g (world). Used only when G_t is empty: the tool is scored at
    /// `release_height_m` above it, its approach axis horizontal from the base towards g,
    /// rotation about that axis free.
    pub target_point: [f64; 3],
    /// The step's seed (the run's seed mixed with the step's identity).
    pub seed: u64,
}

/// What the hand must reach on this step.
#[derive(Debug, Clone)]
enum Goal {
    /// G_t: per grasp, `world_from_tool`.
    Grasps(Vec<Isometry3<f64>>),
    /// Above g (a place or a throw).
    Release(Vector3<f64>),
}

/// One step's world, goal and cache.
#[derive(Debug)]
struct StepState {
    world: World,
    goal: Goal,
    free_axis_rotation: bool,
    /// Turns of a free-yaw grasp about `yaw_axis` (radians), or `[0]`.
    turns: Vec<f64>,
    yaw_axis: [f64; 2],
    seed: u64,
    cache: HashMap<[i64; 3], f64>,
}

/// The IK and collision models of one thread (both keep scratch space).
#[derive(Debug)]
struct Worker {
    solver: IkSolver,
    collision: CollisionModel,
}

/// The term: the robot model, one worker per thread, and the current step.
#[derive(Debug)]
pub struct ReachTerm {
    config: ReachTermConfig,
    workers: Vec<Worker>,
    mid_range: Vec<f64>,
    limits: Vec<(f64, f64)>,
    step: Option<StepState>,
    evaluated: u64,
}

/// Counters of the current step (for benchmarks and tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ReachStats {
    /// Bases scored (cache misses) since the step began.
    pub evaluated: u64,
    /// Quantised bases in the cache.
    pub cached: usize,
}

impl ReachTerm {
    /// Loads the URDF and builds the models.
    pub fn new(config: ReachTermConfig) -> Result<ReachTerm, ReachError> {
        let path = find_tiago_urdf(config.urdf_path.as_deref(), config.repo_root.as_deref())
            .map_err(|e| ReachError::Model(e.to_string()))?;
        let model = RobotModel::tiago_left(&path).map_err(|e| ReachError::Model(e.to_string()))?;
        Self::from_model(model, config)
    }

    pub fn from_model(model: RobotModel, config: ReachTermConfig) -> Result<ReachTerm, ReachError> {
        config.validate().map_err(ReachError::Config)?;
        let threads = match config.threads {
            0 => std::thread::available_parallelism().map_or(1, |n| n.get()).min(8),
            n => n,
        };
        let collision =
            CollisionModel::build(&model, &CollisionConfig::default()).map_err(|e| ReachError::Model(e.to_string()))?;
        let mid_range = model.joints.iter().map(|j| 0.5 * (j.lower + j.upper)).collect();
        let limits = model.joints.iter().map(|j| (j.lower, j.upper)).collect();
        let workers = (0..threads)
            .map(|_| Worker {
                solver: IkSolver::new(model.clone(), default_tip_from_tool(), config.ik.clone(), 0),
                collision: collision.clone(),
            })
            .collect();
        Ok(ReachTerm { config, workers, mid_range, limits, step: None, evaluated: 0 })
    }

    pub fn config(&self) -> &ReachTermConfig {
        &self.config
    }

    pub fn threads(&self) -> usize {
        self.workers.len()
    }

    pub fn stats(&self) -> ReachStats {
        ReachStats { evaluated: self.evaluated, cached: self.step.as_ref().map_or(0, |s| s.cache.len()) }
    }

    /// Begins a step: builds its world from the obstacle map (once) and forgets the previous
    /// step's scores.
    pub fn begin_step(&mut self, step: &ReachStep<'_>) -> Result<(), ReachError> {
        self.step = None;
        self.evaluated = 0;
        let heights = step.obstacles.heights.as_ref().ok_or(ReachError::ObstaclesWithoutHeights)?;
        if heights.len() != step.obstacles.cells.len() || step.obstacles.cells.is_empty() {
            return Err(ReachError::BadObstacles(format!(
                "{} cells and {} heights for {}x{}",
                step.obstacles.cells.len(),
                heights.len(),
                step.obstacles.width,
                step.obstacles.height
            )));
        }
        if !step.yaw_axis.iter().all(|v| v.is_finite()) {
            return Err(ReachError::NonFinite {
                what: "the step's object position p_t",
                value: step.yaw_axis.to_vec(),
            });
        }
        let goal = if step.grasps.is_empty() {
            if !step.target_point.iter().all(|v| v.is_finite()) {
                return Err(ReachError::NonFinite {
                    what: "the affordance point g (a step without grasps is scored above it)",
                    value: step.target_point.to_vec(),
                });
            }
            Goal::Release(Vector3::from(step.target_point) + Vector3::new(0.0, 0.0, self.config.release_height_m))
        } else {
            let grasps = step
                .grasps
                .iter()
                .enumerate()
                .map(|(index, g)| pose3_to_iso(g).map_err(|detail| ReachError::BadGrasp { index, detail }))
                .collect::<Result<Vec<_>, _>>()?;
            Goal::Grasps(grasps)
        };
        let turns = if step.free_yaw && matches!(goal, Goal::Grasps(_)) {
            yaw_turns(self.config.yaw_step_deg)
        } else {
            vec![0.0]
        };
        // The cells around every target the hand may go for are the grasped part's own (the map
        // knows no object models): cleared to the floor, as the reachability query does.
        let targets: Vec<Isometry3<f64>> = match &goal {
            Goal::Grasps(g) => {
                turns.iter().flat_map(|&t| g.iter().map(move |w| turn_about(step.yaw_axis, t) * w)).collect()
            }
            Goal::Release(p) => vec![Isometry3::translation(p.x, p.y, p.z)],
        };
        let judge = JudgeSettings { contact_tolerance_m: self.config.contact_tolerance_m, joint_step: 0.03 };
        let world = World::build(
            Some(step.obstacles),
            &[],
            &judge,
            None,
            "",
            &Isometry3::identity(),
            &targets,
            &self.config.scene,
        )
        .map_err(ReachError::BadObstacles)?;
        self.step = Some(StepState {
            world,
            goal,
            free_axis_rotation: step.free_axis_rotation,
            turns,
            yaw_axis: step.yaw_axis,
            seed: step.seed,
            cache: HashMap::new(),
        });
        Ok(())
    }

    /// The quantised key of a base pose.
    fn key(&self, p: &Pose2) -> [i64; 3] {
        let (qm, qr) = (self.config.quantum_m, self.config.quantum_rad);
        [(p.x / qm).round() as i64, (p.y / qm).round() as i64, (wrap_angle(p.yaw) / qr).round() as i64]
    }

    /// Scores `bases` (each with the yaw the placement would take there), in [0, 1], in order.
    /// Bases not in the cache are scored in parallel.
    pub fn scores(&mut self, bases: &[Pose2]) -> Result<Vec<f64>, ReachError> {
        if let Some((index, pose)) =
            bases.iter().enumerate().find(|(_, p)| !(p.x.is_finite() && p.y.is_finite() && p.yaw.is_finite()))
        {
            return Err(ReachError::NonFiniteBase { index, pose: *pose });
        }
        let keys: Vec<[i64; 3]> = bases.iter().map(|p| self.key(p)).collect();
        let step = self.step.as_ref().ok_or(ReachError::NoStep)?;
        let mut missing: Vec<[i64; 3]> = keys.iter().filter(|k| !step.cache.contains_key(*k)).copied().collect();
        missing.sort_unstable();
        missing.dedup();
        if !missing.is_empty() {
            let chunk = missing.len().div_ceil(self.workers.len());
            let (config, mid, limits) = (&self.config, &self.mid_range, &self.limits);
            let scored: Vec<Vec<f64>> = std::thread::scope(|s| {
                let handles: Vec<_> = self
                    .workers
                    .iter_mut()
                    .zip(missing.chunks(chunk))
                    .map(|(worker, keys)| {
                        s.spawn(move || {
                            keys.iter().map(|k| score_one(worker, config, step, mid, limits, k)).collect::<Vec<f64>>()
                        })
                    })
                    .collect();
                handles.into_iter().map(|h| h.join().expect("a scoring thread panicked")).collect()
            });
            self.evaluated += missing.len() as u64;
            let step = self.step.as_mut().expect("checked above");
            for (k, v) in missing.iter().zip(scored.into_iter().flatten()) {
                step.cache.insert(*k, v);
            }
        }
        let step = self.step.as_ref().expect("checked above");
        Ok(keys.iter().map(|k| step.cache[k]).collect())
    }
}

/// `world_from_world'` turning by `yaw` about the vertical through `axis`.
fn turn_about(axis: [f64; 2], yaw: f64) -> Isometry3<f64> {
    let r = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
    let c = Vector3::new(axis[0], axis[1], 0.0);
    Isometry3::from_parts(Translation3::from(c - r * c), r)
}

/// The smallest distance of `q` to a joint limit, normalised by the joint's range, scaled from
/// [0, 0.5] to [0, 1] (1: every joint mid-range).
pub fn limit_margin(q: &[f64], limits: &[(f64, f64)]) -> f64 {
    let m = limits
        .iter()
        .zip(q)
        .map(|(&(lo, hi), &v)| ((v - lo).min(hi - v) / (hi - lo)).max(0.0))
        .fold(f64::INFINITY, f64::min);
    (2.0 * m).clamp(0.0, 1.0)
}

/// The score of one quantised base (see the module docs).
fn score_one(
    worker: &mut Worker,
    config: &ReachTermConfig,
    step: &StepState,
    mid: &[f64],
    limits: &[(f64, f64)],
    key: &[i64; 3],
) -> f64 {
    let base = Pose2 {
        x: key[0] as f64 * config.quantum_m,
        y: key[1] as f64 * config.quantum_m,
        yaw: key[2] as f64 * config.quantum_rad,
    };
    let Ok(world_from_base) = pose2_to_iso(&base) else { return 0.0 };
    let base_from_world = world_from_base.inverse();
    worker.solver.reseed(mix_seed(step.seed, &format!("reach-term/{}/{}/{}", key[0], key[1], key[2])));
    let situation = Situation::default();
    // One grasp's value: its first turn (nearest facing first) with a collision-free solution.
    // The transit is checked for a grasp only: a release starts from the carry posture the
    // validator chose after the pick, which the term does not know.
    let transit = if matches!(step.goal, Goal::Grasps(_)) { config.transit_step_rad } else { None };
    let mut solve = |world_from_tool: &Isometry3<f64>, free_axis_rotation: bool| -> Option<f64> {
        let target = IkTarget { base_from_tool: base_from_world * world_from_tool, free_axis_rotation };
        let sol = worker.solver.solve(&target, mid).ok()?;
        let tool = world_from_base * worker.solver.fk_tool(&sol.q);
        if worker
            .collision
            .check_world(&worker.solver.model, &sol.q, &world_from_base, &tool, &step.world, &situation, true)
            .is_some()
        {
            return None;
        }
        if let Some(max_step) = transit {
            // The steps before the solution itself (checked above).
            let steps = judge_steps(&HOME, &sol.q, max_step);
            for q in &steps[..steps.len() - 1] {
                let tool = world_from_base * worker.solver.fk_tool(q);
                if worker
                    .collision
                    .check_world(&worker.solver.model, q, &world_from_base, &tool, &step.world, &situation, true)
                    .is_some()
                {
                    return None;
                }
            }
        }
        Some(0.5 + 0.5 * limit_margin(&sol.q, limits))
    };
    match &step.goal {
        Goal::Release(p) => {
            let (dx, dy) = (p.x - base.x, p.y - base.y);
            if dx.hypot(dy) < 1e-6 {
                return 0.0;
            }
            // Tool z (approach) horizontal towards g, tool x up: the hand holds the object
            // upright above its release; rotation about the approach is left free.
            let z = Vector3::new(dx, dy, 0.0).normalize();
            let x = Vector3::z();
            let r = Rotation3::from_basis_unchecked(&[x, z.cross(&x), z]);
            let world_from_tool =
                Isometry3::from_parts(Translation3::from(*p), UnitQuaternion::from_rotation_matrix(&r));
            solve(&world_from_tool, true).unwrap_or(0.0)
        }
        Goal::Grasps(grasps) => {
            let bearing = (step.yaw_axis[1] - base.y).atan2(step.yaw_axis[0] - base.x);
            let mut total = 0.0;
            for grasp in grasps {
                let mut turns = step.turns.clone();
                // Nearest to facing the base first, the validator's order.
                sort_turns_facing(&mut turns, &(grasp.rotation * Vector3::z()), bearing);
                total += turns
                    .iter()
                    .take(config.max_turns as usize)
                    .find_map(|&t| solve(&(turn_about(step.yaw_axis, t) * grasp), step.free_axis_rotation))
                    .unwrap_or(0.0);
            }
            total / grasps.len() as f64
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_limit_margin_is_one_mid_range_and_zero_at_a_limit() {
        let limits = [(-1.0, 1.0), (0.0, 0.35)];
        assert!((limit_margin(&[0.0, 0.175], &limits) - 1.0).abs() < 1e-12);
        assert_eq!(limit_margin(&[1.0, 0.175], &limits), 0.0);
        // A quarter of the range from a limit: half way.
        assert!((limit_margin(&[0.5, 0.175], &limits) - 0.5).abs() < 1e-12);
        // Beyond a limit (never returned by IK) is clamped, not negative.
        assert_eq!(limit_margin(&[1.5, 0.175], &limits), 0.0);
    }

    #[test]
    fn turns_about_a_vertical_keep_its_points() {
        let t = turn_about([1.0, 2.0], 0.7);
        let p = t * nalgebra::Point3::new(1.0, 2.0, 0.5);
        assert!((p - nalgebra::Point3::new(1.0, 2.0, 0.5)).norm() < 1e-12);
        let q = t * nalgebra::Point3::new(2.0, 2.0, 0.0);
        assert!(
            ((q.x - 1.0).hypot(q.y - 2.0) - 1.0).abs() < 1e-12 && ((q.y - 2.0).atan2(q.x - 1.0) - 0.7).abs() < 1e-12
        );
    }
}
