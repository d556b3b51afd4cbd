//! Inverse kinematics: damped least squares (Levenberg-Marquardt) with joint-limit
//! clamping and an active set, plus seeded random restarts under a time budget (the
//! KDL-with-random-restarts half of TRAC-IK). An early reach-bound test rejects targets that
//! no joint vector can reach before any iteration runs.
//!
//! The target is the *tool* frame: the URDF grasp frame rotated by `tip_from_tool` so that the
//! tool z axis is the approach axis (the task's grasp convention: z from the hand into the part).

use dataflow_api::rng::SplitMix64;
use nalgebra::{Isometry3, Matrix6, Matrix6xX, UnitQuaternion, Vector3, Vector6};
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::model::{ReachBound, RobotModel};

/// IK settings. Defaults: the 5 mm / 5 deg and a 5 ms budget (TRAC-IK's default).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct IkConfig {
    /// Position tolerance, metres.
    pub position_tolerance_m: f64,
    /// Rotation tolerance, radians (of the full rotation, or of the approach axis in free-axis mode).
    pub rotation_tolerance_rad: f64,
    /// Time budget for one solve including restarts, microseconds of this thread's CPU time
    /// (not wall time: on a shared machine preemption would otherwise fail solves at random).
    /// `None`: attempts only, so a solve depends only on its inputs and seed, never on the
    /// machine's speed or load (the validator's setting; the benchmark compares against
    /// TRAC-IK's 5 ms budget).
    pub time_budget_us: Option<u64>,
    /// Attempts (first from the seed, then random restarts) before giving up; with the budget
    /// not reached first, a solve depends only on the seed and the call order.
    pub max_attempts: u32,
    /// Iterations before an attempt is abandoned for a random restart.
    pub max_iterations_per_attempt: u32,
    /// Metres per radian: weight of the rotation error against the position error.
    pub rotation_weight_m_per_rad: f64,
    /// Largest joint step of one iteration (radians / metres), for stability far from the goal.
    pub max_step: f64,
    /// Extra iterations after the tolerance is met, to polish the solution (an executor that
    /// checks contacts with real geometry prefers 0.1 mm to 5 mm); they stop at 0.1 mm / 0.1 mrad.
    pub refine_iterations: u32,
}

impl Default for IkConfig {
    fn default() -> Self {
        IkConfig {
            position_tolerance_m: 0.005,
            rotation_tolerance_rad: 5f64.to_radians(),
            time_budget_us: Some(5_000),
            max_attempts: 200,
            max_iterations_per_attempt: 60,
            rotation_weight_m_per_rad: 0.2,
            max_step: 0.6,
            refine_iterations: 3,
        }
    }
}

/// A target of the tool frame, in the base frame.
#[derive(Debug, Clone, Copy)]
pub struct IkTarget {
    pub base_from_tool: Isometry3<f64>,
    /// Rotation about the tool z (approach) axis is free.
    pub free_axis_rotation: bool,
}

/// A solution.
#[derive(Debug, Clone, PartialEq)]
pub struct IkSolution {
    pub q: Vec<f64>,
    pub position_error_m: f64,
    pub rotation_error_rad: f64,
    pub attempts: u32,
    pub iterations: u32,
}

/// Why IK found no solution.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum IkError {
    #[error("target out of reach: {distance_m:.3} m from the shoulder axis, reach bound {reach_m:.3} m")]
    OutOfReach { distance_m: f64, reach_m: f64 },
    #[error(
        "best attempt stalled against the limits of {joints:?} ({position_error_m:.4} m, {rotation_error_rad:.4} rad left after {attempts} attempts)"
    )]
    JointLimits { joints: Vec<String>, position_error_m: f64, rotation_error_rad: f64, attempts: u32 },
    #[error("no convergence: best {position_error_m:.4} m, {rotation_error_rad:.4} rad after {attempts} attempts")]
    NoConvergence { position_error_m: f64, rotation_error_rad: f64, attempts: u32 },
    #[error("invalid target: {0}")]
    InvalidTarget(String),
    #[error("invalid seed: {0}")]
    InvalidSeed(String),
}

/// The solver: the model, the tool offset, settings and scratch space.
#[derive(Debug)]
pub struct IkSolver {
    pub model: RobotModel,
    pub tip_from_tool: Isometry3<f64>,
    pub config: IkConfig,
    reach: ReachBound,
    lower: Vec<f64>,
    upper: Vec<f64>,
    frames: Vec<Isometry3<f64>>,
    jac: Matrix6xX<f64>,
    rng: SplitMix64,
}

/// The default tool frame in the URDF grasp frame (`hand_left_grasping_frame`), the convention
/// of the task messages and of the simulator (`sim_bridge/robot.py`, `HAND_FROM_GRASP_ROT`,
/// `TOOL_OFFSET`): tool z (approach) = grasp-frame +y (the palm normal), tool x = grasp-frame +z
/// (the axis the fingers close around, "up" along a held bar), tool y = grasp-frame +x; origin
/// 0.035 m along grasp-frame +y, where a held bar's axis sits in front of the palm.
pub fn default_tip_from_tool() -> Isometry3<f64> {
    let r = nalgebra::Matrix3::new(0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0);
    Isometry3::from_parts(
        nalgebra::Translation3::new(0.0, 0.035, 0.0),
        UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(r)),
    )
}

struct Eval {
    err: Vector6<f64>,
    pos: f64,
    rot: f64,
    cost: f64,
}

impl IkSolver {
    pub fn new(model: RobotModel, tip_from_tool: Isometry3<f64>, config: IkConfig, seed: u64) -> IkSolver {
        let n = model.dof();
        let reach = model.reach_bound();
        IkSolver {
            lower: model.lower(),
            upper: model.upper(),
            frames: vec![Isometry3::identity(); n],
            jac: Matrix6xX::zeros(n),
            rng: SplitMix64::new(seed),
            reach,
            model,
            tip_from_tool,
            config,
        }
    }

    /// Re-seeds the restart generator (a solve's result depends on the seed and the call order).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = SplitMix64::new(seed);
    }

    pub fn reach_bound(&self) -> ReachBound {
        self.reach
    }

    /// FK of the tool frame.
    pub fn fk_tool(&self, q: &[f64]) -> Isometry3<f64> {
        self.model.fk_tip(q) * self.tip_from_tool
    }

    /// A uniformly random joint vector within the limits.
    pub fn random_q(&mut self) -> Vec<f64> {
        (0..self.lower.len()).map(|k| self.rng.range(self.lower[k], self.upper[k])).collect()
    }

    /// Position and rotation error of `tool` against `target` (free-axis aware).
    pub fn pose_error(target: &IkTarget, tool: &Isometry3<f64>) -> (f64, f64) {
        let e = error_vector(target, tool);
        (e.fixed_rows::<3>(0).norm(), e.fixed_rows::<3>(3).norm())
    }

    /// Cheap test: can any joint vector put the tool origin at `p` (base frame)? False means surely not.
    pub fn maybe_reachable(&self, p: &Vector3<f64>) -> Result<(), IkError> {
        let d = self.reach.distance_to_axis(p);
        if d > self.reach.radius + self.config.position_tolerance_m {
            Err(IkError::OutOfReach { distance_m: d, reach_m: self.reach.radius })
        } else {
            Ok(())
        }
    }

    /// Solves for `target`, starting from `seed` (then random restarts), within the attempts
    /// (and the time budget, if one is set).
    pub fn solve(&mut self, target: &IkTarget, seed: &[f64]) -> Result<IkSolution, IkError> {
        let budget = self.config.time_budget_us.unwrap_or(u64::MAX);
        let start = if budget == u64::MAX { 0 } else { thread_cpu_us() };
        let mut q = self.checked_seed(target, seed)?;
        let mut attempts = 0u32;
        let mut iterations = 0u32;
        let mut best: Option<(f64, f64, f64, Vec<String>)> = None; // (cost, pos, rot, joints at limits)
        loop {
            attempts += 1;
            let (done, eval, pinned) = self.attempt(target, &mut q, &mut iterations, start, budget);
            if done {
                return Ok(IkSolution {
                    q,
                    position_error_m: eval.pos,
                    rotation_error_rad: eval.rot,
                    attempts,
                    iterations,
                });
            }
            if best.as_ref().is_none_or(|b| eval.cost < b.0) {
                best = Some((eval.cost, eval.pos, eval.rot, pinned));
            }
            if (budget != u64::MAX && thread_cpu_us().saturating_sub(start) >= budget)
                || attempts >= self.config.max_attempts
            {
                return Err(failure(best.expect("one attempt ran"), attempts));
            }
            q = self.random_q();
        }
    }

    /// Solves for `target` near `seed`, keeping its branch: the first attempt from `seed`, then
    /// up to `restarts` attempts from `seed` perturbed uniformly by at most `spread` per joint
    /// (radians, metres for the torso; clamped to the limits), no global restarts. A solution
    /// is accepted only if no joint is more than `max_step` from `seed`; among accepted ones the
    /// first is returned (attempts are in a fixed order from the solver's seeded generator).
    pub fn solve_near(
        &mut self,
        target: &IkTarget,
        seed: &[f64],
        restarts: u32,
        spread: f64,
        max_step: f64,
    ) -> Result<IkSolution, IkError> {
        let clamped = self.checked_seed(target, seed)?;
        let mut iterations = 0u32;
        let mut best: Option<(f64, f64, f64, Vec<String>)> = None;
        let mut q = clamped.clone();
        for attempt in 0..=restarts {
            if attempt > 0 {
                for k in 0..q.len() {
                    let d = self.rng.range(-spread, spread);
                    q[k] = (clamped[k] + d).clamp(self.lower[k], self.upper[k]);
                }
            }
            let (done, eval, pinned) = self.attempt(target, &mut q, &mut iterations, 0, u64::MAX);
            let jump = q.iter().zip(&clamped).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
            if done && jump <= max_step {
                return Ok(IkSolution {
                    q,
                    position_error_m: eval.pos,
                    rotation_error_rad: eval.rot,
                    attempts: attempt + 1,
                    iterations,
                });
            }
            if best.as_ref().is_none_or(|b| eval.cost < b.0) {
                best = Some((eval.cost, eval.pos, eval.rot, if done { Vec::new() } else { pinned }));
            }
        }
        Err(failure(best.expect("one attempt ran"), restarts + 1))
    }

    /// Checks a target and a seed, rejects a target out of the reach bound, and returns the seed
    /// clamped to the joint limits.
    fn checked_seed(&self, target: &IkTarget, seed: &[f64]) -> Result<Vec<f64>, IkError> {
        let t = target.base_from_tool;
        if !(t.translation.vector.iter().all(|v| v.is_finite()) && t.rotation.coords.iter().all(|v| v.is_finite())) {
            return Err(IkError::InvalidTarget("pose has non-finite entries".into()));
        }
        if seed.len() != self.model.dof() || seed.iter().any(|v| !v.is_finite()) {
            return Err(IkError::InvalidSeed(format!("{} finite values needed, got {:?}", self.model.dof(), seed)));
        }
        // Early rejection: where the tip (grasp frame) would have to be for this tool pose.
        let p_tip = (t * self.tip_from_tool.inverse()).translation.vector;
        self.maybe_reachable(&p_tip)?;
        Ok(seed.iter().zip(self.lower.iter().zip(&self.upper)).map(|(v, (l, u))| v.clamp(*l, *u)).collect())
    }

    fn evaluate(&mut self, target: &IkTarget, q: &[f64]) -> Eval {
        let tip = self.model.fk_jacobian(q, &mut self.frames, &mut self.jac);
        let tool = tip * self.tip_from_tool;
        let err = error_vector(target, &tool);
        let pos = err.fixed_rows::<3>(0).norm();
        let rot = err.fixed_rows::<3>(3).norm();
        let w = self.config.rotation_weight_m_per_rad;
        let cost = pos * pos + w * w * rot * rot;
        Eval { err, pos, rot, cost }
    }

    /// One damped-least-squares descent from `q`.
    #[allow(clippy::needless_range_loop)] // joint k indexes q, limits, the Jacobian and the active set together Returns (converged, last evaluation, joints
    /// pinned at a limit by the last step).
    fn attempt(
        &mut self,
        target: &IkTarget,
        q: &mut [f64],
        iterations: &mut u32,
        start: u64,
        budget: u64,
    ) -> (bool, Eval, Vec<String>) {
        let n = q.len();
        let w = self.config.rotation_weight_m_per_rad;
        let (tol_p, tol_r) = (self.config.position_tolerance_m, self.config.rotation_tolerance_rad);
        let mut eval = self.evaluate(target, q);
        let mut jac = self.jac.clone();
        let mut lambda = 1e-4;
        let mut pinned_names = Vec::new();
        let mut stall = 0;
        let mut q_new = q.to_vec();
        let mut refine_left = self.config.refine_iterations;
        for it in 0..self.config.max_iterations_per_attempt + self.config.refine_iterations {
            if eval.pos <= tol_p && eval.rot <= tol_r {
                if refine_left == 0 || (eval.pos <= 1e-4 && eval.rot <= 1e-4) {
                    return (true, eval, Vec::new());
                }
                refine_left -= 1;
            } else if it >= self.config.max_iterations_per_attempt {
                break;
            }
            if budget != u64::MAX && it % 8 == 7 && thread_cpu_us().saturating_sub(start) >= budget {
                break;
            }
            *iterations += 1;
            // Weighted error and Jacobian (rotation rows scaled by w).
            let mut e = eval.err;
            for r in 3..6 {
                e[r] *= w;
            }
            let mut active = vec![true; n];
            let mut dq = vec![0.0; n];
            for _pass in 0..2 {
                let mut a = Matrix6::<f64>::zeros();
                for k in 0..n {
                    if !active[k] {
                        continue;
                    }
                    let mut c = Vector6::from_iterator(jac.column(k).iter().copied());
                    for r in 3..6 {
                        c[r] *= w;
                    }
                    a += c * c.transpose();
                }
                let damp = lambda * (1.0 + a.trace() / 6.0);
                for r in 0..6 {
                    a[(r, r)] += damp;
                }
                let Some(ch) = a.cholesky() else { break };
                let y = ch.solve(&e);
                let mut again = false;
                for k in 0..n {
                    if !active[k] {
                        dq[k] = 0.0;
                        continue;
                    }
                    let mut s = 0.0;
                    for r in 0..6 {
                        let jr = if r >= 3 { jac[(r, k)] * w } else { jac[(r, k)] };
                        s += jr * y[r];
                    }
                    dq[k] = s;
                    // Active set: a joint at its limit whose step pushes further out is frozen.
                    if (q[k] <= self.lower[k] && s < 0.0) || (q[k] >= self.upper[k] && s > 0.0) {
                        active[k] = false;
                        again = true;
                    }
                }
                if !again {
                    break;
                }
            }
            let norm = dq.iter().map(|v| v * v).sum::<f64>().sqrt();
            let scale = if norm > self.config.max_step { self.config.max_step / norm } else { 1.0 };
            pinned_names.clear();
            for k in 0..n {
                let v = q[k] + dq[k] * scale;
                q_new[k] = v.clamp(self.lower[k], self.upper[k]);
                if !active[k] || v != q_new[k] {
                    pinned_names.push(self.model.joints[k].name.clone());
                }
            }
            let cand = self.evaluate(target, &q_new);
            if cand.cost < eval.cost {
                let gain = (eval.cost - cand.cost) / eval.cost.max(1e-300);
                q.copy_from_slice(&q_new);
                eval = cand;
                jac.copy_from(&self.jac);
                lambda = (lambda * 0.3).max(1e-7);
                stall = if gain < 1e-3 { stall + 1 } else { 0 };
            } else {
                lambda *= 10.0;
                stall += 1;
            }
            if stall >= 8 || lambda > 1e3 {
                break;
            }
        }
        let converged = eval.pos <= tol_p && eval.rot <= tol_r;
        (converged, eval, if converged { Vec::new() } else { pinned_names })
    }
}

/// The error of a solve that found nothing: its best attempt (cost, position and rotation
/// error, the joints pinned at a limit) after `attempts`.
fn failure((_, pos, rot, pinned): (f64, f64, f64, Vec<String>), attempts: u32) -> IkError {
    if pinned.is_empty() {
        IkError::NoConvergence { position_error_m: pos, rotation_error_rad: rot, attempts }
    } else {
        IkError::JointLimits { joints: pinned, position_error_m: pos, rotation_error_rad: rot, attempts }
    }
}

/// This thread's CPU time, nanoseconds (0 if the clock is unavailable).
pub fn thread_cpu_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: clock_gettime writes one timespec into the valid pointer we pass.
    let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    if rc != 0 {
        return 0;
    }
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn thread_cpu_us() -> u64 {
    thread_cpu_ns() / 1_000
}

/// `[target - tool position; rotation vector taking tool to target]` in the base frame. In
/// free-axis mode the rotation part only aligns the approach (z) axes.
fn error_vector(target: &IkTarget, tool: &Isometry3<f64>) -> Vector6<f64> {
    let t = &target.base_from_tool;
    let dp = t.translation.vector - tool.translation.vector;
    let dr = if target.free_axis_rotation {
        let a_tool = tool.rotation * Vector3::z();
        let a_target = t.rotation * Vector3::z();
        match UnitQuaternion::rotation_between(&a_tool, &a_target) {
            Some(r) => r.scaled_axis(),
            // Antiparallel axes: any perpendicular rotation axis, angle pi.
            None => {
                let perp = if a_tool.x.abs() < 0.9 { a_tool.cross(&Vector3::x()) } else { a_tool.cross(&Vector3::y()) };
                perp.normalize() * std::f64::consts::PI
            }
        }
    } else {
        (t.rotation * tool.rotation.inverse()).scaled_axis()
    };
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}
