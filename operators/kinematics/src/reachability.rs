//! The planner's reachability query: for a grasp pose, which base poses of a square grid admit
//! an IK solution whose configuration is collision-free (self-collision, and the scene when
//! a grid is given). Answers are cached per query (identical queries, `query_id` aside, are
//! answered from the cache), so the planner can ask the same question every round cheaply.
//!
//! Base positions are `center + (i, j) * step` for `|i|, |j| <= half_extent / step`, rows in
//! increasing y; at each position the given yaws, or (none given) the yaw facing the grasp.
//! Positions whose tip target lies outside the reach bound cost well under a microsecond.

use std::collections::HashMap;

use dataflow_api::messages::kinematics::{
    ReachabilityCell, ReachabilityQuery, ReachabilityResult, ValidationFailureKind,
};
use dataflow_api::messages::sensor::{OccupancyGrid, Pose2};

use dataflow_api::messages::sim::JudgeSettings;
use nalgebra::Isometry3;

use crate::ik::{IkError, IkTarget};
use crate::scene::{Situation, World};
use crate::validator::{Validator, pose2_to_iso, pose3_to_iso};

/// Why a query cannot be answered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum QueryError {
    #[error("invalid reachability query: {0}")]
    Invalid(String),
}

/// Most base poses one query may ask for (a 2.4 m square at 0.05 m with 8 yaws is 18,818).
pub const MAX_CELLS: usize = 50_000;

/// The query core with its cache.
#[derive(Debug)]
pub struct Reachability {
    pub validator: Validator,
    cache: HashMap<String, ReachabilityResult>,
}

impl Reachability {
    pub fn new(validator: Validator) -> Reachability {
        Reachability { validator, cache: HashMap::new() }
    }

    pub fn cache_len(&self) -> usize {
        self.cache.len()
    }

    /// Answers `q`; `grid` (if any) is part of the cache key only through its identity
    /// as given: the cache is cleared when the caller passes a different grid (see the operator).
    pub fn query(
        &mut self,
        q: &ReachabilityQuery,
        grid: Option<&OccupancyGrid>,
    ) -> Result<ReachabilityResult, QueryError> {
        let mut key_q = q.clone();
        key_q.query_id = 0;
        let key = serde_json::to_string(&key_q).map_err(|e| QueryError::Invalid(e.to_string()))?;
        if let Some(hit) = self.cache.get(&key) {
            let mut r = hit.clone();
            r.query_id = q.query_id;
            r.cached = true;
            return Ok(r);
        }
        let world_from_grasp = pose3_to_iso(&q.grasp).map_err(QueryError::Invalid)?;
        if !(q.step_m.is_finite()
            && q.step_m > 0.0
            && q.half_extent_m.is_finite()
            && q.half_extent_m >= 0.0
            && q.center.iter().all(|v| v.is_finite()))
        {
            return Err(QueryError::Invalid(format!(
                "grid centre {:?}, half extent {}, step {} must be finite, step > 0",
                q.center, q.half_extent_m, q.step_m
            )));
        }
        if q.yaws.iter().any(|y| !y.is_finite()) {
            return Err(QueryError::Invalid(format!("yaws {:?} not finite", q.yaws)));
        }
        let n = (q.half_extent_m / q.step_m + 1e-9).floor() as i64;
        let side = (2 * n + 1) as usize;
        let cells_total = side * side * q.yaws.len().max(1);
        if cells_total > MAX_CELLS {
            return Err(QueryError::Invalid(format!("{cells_total} base poses requested, at most {MAX_CELLS}")));
        }
        // The map's columns, with the cells around the grasp cleared (the grasped part's own
        // cells: the query knows no object models); the judge's default tolerance.
        let judge = JudgeSettings { contact_tolerance_m: 0.005, joint_step: 0.03 };
        let floor = Isometry3::translation(world_from_grasp.translation.x, world_from_grasp.translation.y, 0.0);
        let world =
            World::build(grid, &[], &judge, None, "", &floor, &[world_from_grasp], &self.validator.config.scene)
                .map_err(QueryError::Invalid)?;
        let situation = Situation::default();
        let seed = self.validator.mid_range();
        self.validator.solver.reseed(dataflow_api::operator::mix_seed(self.validator.config.seed, &key));
        let mut cells = Vec::with_capacity(cells_total);
        let mut reachable_count = 0u32;
        for j in -n..=n {
            for i in -n..=n {
                let x = q.center[0] + i as f64 * q.step_m;
                let y = q.center[1] + j as f64 * q.step_m;
                let facing = vec![(world_from_grasp.translation.y - y).atan2(world_from_grasp.translation.x - x)];
                let yaws = if q.yaws.is_empty() { &facing } else { &q.yaws };
                for &yaw in yaws {
                    let base_pose = Pose2 { x, y, yaw };
                    let world_from_base = pose2_to_iso(&base_pose).map_err(QueryError::Invalid)?;
                    let target = IkTarget {
                        base_from_tool: world_from_base.inverse() * world_from_grasp,
                        free_axis_rotation: q.free_axis_rotation,
                    };
                    let reason = match self.validator.solver.solve(&target, &seed) {
                        Ok(sol) => {
                            let tool = world_from_base * self.validator.solver.fk_tool(&sol.q);
                            if self
                                .validator
                                .collision
                                .check_world(
                                    &self.validator.solver.model,
                                    &sol.q,
                                    &world_from_base,
                                    &tool,
                                    &world,
                                    &situation,
                                    true,
                                )
                                .is_some()
                            {
                                Some(ValidationFailureKind::Collision)
                            } else {
                                None
                            }
                        }
                        Err(IkError::OutOfReach { .. }) => Some(ValidationFailureKind::OutOfReach),
                        Err(IkError::JointLimits { .. }) => Some(ValidationFailureKind::JointLimits),
                        Err(IkError::NoConvergence { .. }) => Some(ValidationFailureKind::NoConvergence),
                        Err(e) => return Err(QueryError::Invalid(e.to_string())),
                    };
                    reachable_count += reason.is_none() as u32;
                    cells.push(ReachabilityCell { base_pose, reachable: reason.is_none(), reason });
                }
            }
        }
        let result = ReachabilityResult { query_id: q.query_id, cells, reachable_count, cached: false };
        self.cache.insert(key, result.clone());
        Ok(result)
    }

    /// Forgets every cached answer (the scene changed).
    pub fn clear_cache(&mut self) {
        self.cache.clear();
    }
}
