//! Thin `Operator` impls around [`Validator`] and [`Reachability`].
//!
//! * `ik-validator`: inputs `base_pose` (Pose2), `ground_truth` (GroundTruth), `occupancy`
//!   (OccupancyGrid); output `result` (ValidationResult). Keeps the latest ground truth and
//!   grid; each base pose is validated once both are there (earlier ones wait, in order).
//! * `ik-reachability`: input `query` (ReachabilityQuery), plus `occupancy` when
//!   `use_occupancy` is set; output `result` (ReachabilityResult). A new grid clears the cache.

use std::collections::VecDeque;

use dataflow_api::messages::kinematics::{ReachabilityQuery, ReachabilityResult, ValidationResult};
use dataflow_api::messages::sensor::{OccupancyGrid, Pose2};
use dataflow_api::messages::sim::GroundTruth;
use dataflow_api::operator::{ConfigError, parse_config};
use dataflow_api::{Context, Flow, Message, Operator, OperatorDescriptor, OperatorError, PortSpec, Ports, Received, Registry};
use serde::{Deserialize, Serialize};

use crate::reachability::Reachability;
use crate::validator::{Validator, ValidatorConfig};

/// Registers `ik-validator` and `ik-reachability`.
pub fn register(registry: &mut Registry) {
    registry.add(OperatorDescriptor {
        name: "ik-validator",
        summary: "TIAGo++ torso + left arm IK validator: base pose + ground truth + occupancy -> collision-checked trajectory or the first failing reason",
        ports: validator_ports,
        build: build_validator,
    });
    registry.add(OperatorDescriptor {
        name: "ik-reachability",
        summary: "which base poses of a grid admit a collision-free IK solution for a grasp (cached per query)",
        ports: reachability_ports,
        build: build_reachability,
    });
}

fn validator_ports(config: &serde_json::Value) -> Result<Ports, ConfigError> {
    let _: ValidatorConfig = parse_config(config)?;
    Ok(Ports {
        inputs: vec![
            PortSpec::new("base_pose", &<Pose2 as Message>::KIND),
            PortSpec::new("ground_truth", &<GroundTruth as Message>::KIND),
            PortSpec::new("occupancy", &<OccupancyGrid as Message>::KIND),
        ],
        outputs: vec![PortSpec::new("result", &<ValidationResult as Message>::KIND)],
    })
}

fn build_validator(config: &serde_json::Value) -> Result<Box<dyn Operator>, ConfigError> {
    let config: ValidatorConfig = parse_config(config)?;
    let validator = Validator::new(config).map_err(|e| ConfigError(e.to_string()))?;
    Ok(Box::new(IkValidatorOp { validator, truth: None, grid: None, pending: VecDeque::new() }))
}

/// The `ik-validator` operator.
pub struct IkValidatorOp {
    pub validator: Validator,
    truth: Option<GroundTruth>,
    grid: Option<OccupancyGrid>,
    pending: VecDeque<Pose2>,
}

impl IkValidatorOp {
    pub fn new(validator: Validator) -> Self {
        IkValidatorOp { validator, truth: None, grid: None, pending: VecDeque::new() }
    }

    fn drain(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let (Some(truth), Some(grid)) = (&self.truth, &self.grid) else { return Ok(()) };
        let step_index = self.validator.config.step;
        while let Some(pose) = self.pending.pop_front() {
            let result = match truth.steps.get(step_index as usize) {
                Some(step) => self.validator.validate(&pose, step_index, step, Some(grid), Vec::new()),
                None => {
                    return Err(OperatorError::failed(format!(
                        "ground truth of `{}` trial {} has {} steps; configured step {step_index} does not exist",
                        truth.task,
                        truth.trial,
                        truth.steps.len()
                    )));
                }
            };
            ctx.send("result", &result)?;
        }
        Ok(())
    }
}

impl Operator for IkValidatorOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            "base_pose" => self.pending.push_back(msg.decode()?),
            "ground_truth" => self.truth = Some(msg.decode()?),
            "occupancy" => self.grid = Some(msg.decode()?),
            other => return Err(OperatorError::failed(format!("ik-validator has no input `{other}`"))),
        }
        self.drain(ctx)?;
        Ok(Flow::Continue)
    }

    fn on_upstream_closed(&mut self, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if !self.pending.is_empty() {
            let missing: Vec<&str> = [("ground_truth", self.truth.is_none()), ("occupancy", self.grid.is_none())].into_iter().filter(|(_, m)| *m).map(|(n, _)| n).collect();
            return Err(OperatorError::failed(format!("{} base pose(s) never validated: no {} arrived before the inputs ended", self.pending.len(), missing.join(" / "))));
        }
        Ok(Flow::Finish)
    }
}

/// Config of `ik-reachability`: the validator's model settings plus whether a grid is used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ReachabilityConfig {
    /// Model and IK settings. Default: the validator's, with 6 IK attempts per base pose (about
    /// 0.3 ms at most; the 5 ms budget is a safety net, so answers do not depend on the
    /// machine's speed): a query tries thousands of poses, and poses inside the reach bound whose
    /// orientation is infeasible would otherwise each spend the validator's 100 attempts.
    pub model: ValidatorConfig,
    /// Check solutions against an `occupancy` input too (queries wait for the first grid).
    pub use_occupancy: bool,
}

impl Default for ReachabilityConfig {
    fn default() -> Self {
        let mut model = ValidatorConfig::default();
        model.ik.time_budget_us = 5_000;
        model.ik.max_attempts = 6;
        ReachabilityConfig { model, use_occupancy: false }
    }
}

fn reachability_ports(config: &serde_json::Value) -> Result<Ports, ConfigError> {
    let c: ReachabilityConfig = parse_config(config)?;
    let mut inputs = vec![PortSpec::new("query", &<ReachabilityQuery as Message>::KIND)];
    if c.use_occupancy {
        inputs.push(PortSpec::new("occupancy", &<OccupancyGrid as Message>::KIND));
    }
    Ok(Ports { inputs, outputs: vec![PortSpec::new("result", &<ReachabilityResult as Message>::KIND)] })
}

fn build_reachability(config: &serde_json::Value) -> Result<Box<dyn Operator>, ConfigError> {
    let c: ReachabilityConfig = parse_config(config)?;
    let validator = Validator::new(c.model).map_err(|e| ConfigError(e.to_string()))?;
    Ok(Box::new(IkReachabilityOp { core: Reachability::new(validator), use_occupancy: c.use_occupancy, grid: None, pending: VecDeque::new() }))
}

/// The `ik-reachability` operator.
pub struct IkReachabilityOp {
    pub core: Reachability,
    use_occupancy: bool,
    grid: Option<OccupancyGrid>,
    pending: VecDeque<ReachabilityQuery>,
}

impl IkReachabilityOp {
    pub fn new(core: Reachability, use_occupancy: bool) -> Self {
        IkReachabilityOp { core, use_occupancy, grid: None, pending: VecDeque::new() }
    }
}

impl Operator for IkReachabilityOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            "query" => self.pending.push_back(msg.decode()?),
            "occupancy" if self.use_occupancy => {
                self.grid = Some(msg.decode()?);
                self.core.clear_cache();
            }
            other => return Err(OperatorError::failed(format!("ik-reachability has no input `{other}`"))),
        }
        if self.use_occupancy && self.grid.is_none() {
            return Ok(Flow::Continue);
        }
        while let Some(q) = self.pending.pop_front() {
            let r = self.core.query(&q, self.grid.as_ref()).map_err(|e| OperatorError::failed(format!("query {}: {e}", q.query_id)))?;
            ctx.send("result", &r)?;
        }
        Ok(Flow::Continue)
    }

    fn on_upstream_closed(&mut self, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if !self.pending.is_empty() {
            return Err(OperatorError::failed(format!("{} reachability queries never answered: no occupancy grid arrived", self.pending.len())));
        }
        Ok(Flow::Finish)
    }
}
