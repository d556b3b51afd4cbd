//! Thin `Operator` impls around [`Validator`] and [`Reachability`].
//!
//! * `ik-validator`: inputs `request` (ValidationRequest) and `occupancy` (OccupancyGrid, the
//!   obstacle map with heights; the latest is kept); output `result` (ValidationResult, echoing
//!   the request's id). Requests that arrive before the first map wait, in order.
//! * `ik-reachability`: input `query` (ReachabilityQuery), plus `occupancy` when
//!   `use_occupancy` is set; output `result` (ReachabilityResult). A new grid clears the cache.

use std::collections::VecDeque;

use dataflow_api::messages::kinematics::{ReachabilityQuery, ReachabilityResult, ValidationRequest, ValidationResult};
use dataflow_api::messages::sensor::OccupancyGrid;
use dataflow_api::operator::{ConfigError, parse_config};
use dataflow_api::{
    Context, Flow, Message, Operator, OperatorDescriptor, OperatorError, PortSpec, Ports, Received, Registry,
};
use serde::{Deserialize, Serialize};

use crate::reachability::Reachability;
use crate::validator::{Validator, ValidatorConfig};

/// Registers `ik-validator` and `ik-reachability`.
pub fn register(registry: &mut Registry) {
    registry.add(OperatorDescriptor {
        name: "ik-validator",
        summary: "TIAGo++ torso + left arm IK validator: validation request (base pose, step, objects, arm start, held object) + obstacle map with heights -> a trajectory the simulator executes without contact, or the first failing reason",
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
            PortSpec::new("request", &<ValidationRequest as Message>::KIND),
            PortSpec::new("occupancy", &<OccupancyGrid as Message>::KIND),
        ],
        outputs: vec![PortSpec::new("result", &<ValidationResult as Message>::KIND)],
    })
}

fn build_validator(config: &serde_json::Value) -> Result<Box<dyn Operator>, ConfigError> {
    let config: ValidatorConfig = parse_config(config)?;
    let validator = Validator::new(config).map_err(|e| ConfigError(e.to_string()))?;
    Ok(Box::new(IkValidatorOp::new(validator)))
}

/// The `ik-validator` operator.
pub struct IkValidatorOp {
    pub validator: Validator,
    grid: Option<OccupancyGrid>,
    pending: VecDeque<ValidationRequest>,
}

impl IkValidatorOp {
    pub fn new(validator: Validator) -> Self {
        IkValidatorOp { validator, grid: None, pending: VecDeque::new() }
    }

    fn drain(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let Some(grid) = &self.grid else { return Ok(()) };
        while let Some(request) = self.pending.pop_front() {
            let result = self.validator.validate(&request, Some(grid));
            ctx.send("result", &result)?;
        }
        Ok(())
    }
}

impl Operator for IkValidatorOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            "request" => self.pending.push_back(msg.decode()?),
            "occupancy" => self.grid = Some(msg.decode()?),
            other => return Err(OperatorError::failed(format!("ik-validator has no input `{other}`"))),
        }
        self.drain(ctx)?;
        Ok(Flow::Continue)
    }

    fn on_upstream_closed(&mut self, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if !self.pending.is_empty() {
            return Err(OperatorError::failed(format!(
                "{} validation request(s) never answered: no occupancy grid arrived before the inputs ended",
                self.pending.len()
            )));
        }
        Ok(Flow::Finish)
    }
}

/// Config of `ik-reachability`: the validator's model settings plus whether a grid is used.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields, default)]
pub struct ReachabilityConfig {
    /// Model and IK settings. Default: the validator's, with 6 IK attempts per base pose (about
    /// 0.3 ms at most; no time budget, so answers do not depend on the machine's speed): a
    /// query tries thousands of poses, and poses inside the reach bound whose orientation is
    /// infeasible would otherwise each spend the validator's 100 attempts.
    pub model: ValidatorConfig,
    /// Check solutions against an `occupancy` input too (queries wait for the first grid).
    pub use_occupancy: bool,
}

impl Default for ReachabilityConfig {
    fn default() -> Self {
        let mut model = ValidatorConfig::default();
        model.ik.time_budget_us = None;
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
    Ok(Box::new(IkReachabilityOp {
        core: Reachability::new(validator),
        use_occupancy: c.use_occupancy,
        grid: None,
        pending: VecDeque::new(),
    }))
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
            let r = self
                .core
                .query(&q, self.grid.as_ref())
                .map_err(|e| OperatorError::failed(format!("query {}: {e}", q.query_id)))?;
            ctx.send("result", &r)?;
        }
        Ok(Flow::Continue)
    }

    fn on_upstream_closed(&mut self, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if !self.pending.is_empty() {
            return Err(OperatorError::failed(format!(
                "{} reachability queries never answered: no occupancy grid arrived",
                self.pending.len()
            )));
        }
        Ok(Flow::Finish)
    }
}
