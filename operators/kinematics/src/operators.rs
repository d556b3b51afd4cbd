//! Thin `Operator` impls around [`Validator`] and [`Reachability`].
//!
//! * `ik-validator`: inputs `request` (ValidationRequest) and `occupancy` (OccupancyGrid, the
//!   obstacle map with heights; the latest is kept); output `result` (ValidationResult, echoing
//!   the request's id), and `robot` (RobotShapes: the collision bodies posed at the grasp or
//!   release configuration of each trajectory found, for the 3-D view). Requests that arrive
//!   before the first map wait, in order.
//! * `ik-reachability`: input `query` (ReachabilityQuery), plus `occupancy` when
//!   `use_occupancy` is set; output `result` (ReachabilityResult). A new grid clears the cache.

use std::collections::VecDeque;

use dataflow_api::messages::kinematics::{
    ReachabilityQuery, ReachabilityResult, RobotShapes, ValidationRequest, ValidationResult,
};
use dataflow_api::messages::sensor::OccupancyGrid;
use dataflow_api::{
    BuiltinOperator, ConfigError, Context, Flow, Operator, OperatorError, Output, Ports, Received, Registry, Validate,
};
use serde::{Deserialize, Serialize};

use crate::reachability::Reachability;
use crate::validator::{Validator, ValidatorConfig};

/// Registers `ik-validator` and `ik-reachability`.
pub fn register(registry: &mut Registry) {
    registry.add::<IkValidatorOp>();
    registry.add::<IkReachabilityOp>();
}

/// Builds the validator of a node's config, naming the field at fault.
fn build_validator(config: ValidatorConfig) -> Result<Validator, ConfigError> {
    let urdf_configured = config.urdf_path.is_some();
    Validator::new(config).map_err(|e| e.into_config_error(urdf_configured))
}

/// Ports of `ik-validator`.
pub mod validator_port {
    use super::{Output, RobotShapes, ValidationResult};

    /// ValidationRequest: answered in arrival order once a map has come.
    pub const REQUEST: &str = "request";
    /// OccupancyGrid with heights; the latest is kept.
    pub const OCCUPANCY: &str = "occupancy";
    /// ValidationResult, echoing the request's id.
    pub const RESULT: Output<ValidationResult> = Output::new("result");
    /// RobotShapes: the robot at the trajectory's grasp (or release), after each result that
    /// has a trajectory.
    pub const ROBOT: Output<RobotShapes> = Output::new("robot");
}

/// The `ik-validator` operator.
pub struct IkValidatorOp {
    pub validator: Validator,
    grid: Option<OccupancyGrid>,
    pending: VecDeque<ValidationRequest>,
}

impl IkValidatorOp {
    /// The operator around an already built validator (tests, benchmarks).
    pub fn with_validator(validator: Validator) -> Self {
        IkValidatorOp { validator, grid: None, pending: VecDeque::new() }
    }

    fn drain(&mut self, ctx: &mut Context<'_>) -> Result<(), OperatorError> {
        let Some(grid) = &self.grid else { return Ok(()) };
        while let Some(request) = self.pending.pop_front() {
            let result = self.validator.validate(&request, Some(grid));
            ctx.send(&validator_port::RESULT, &result)?;
            if let Some(trajectory) = &result.trajectory {
                let robot = crate::shapes::robot_shapes(
                    &self.validator.solver.model,
                    &self.validator.collision,
                    result.request,
                    &result.base_pose,
                    trajectory,
                )
                .map_err(|e| OperatorError::failed(format!("the robot of request {}: {e}", result.request)))?;
                ctx.send(&validator_port::ROBOT, &robot)?;
            }
        }
        Ok(())
    }
}

impl BuiltinOperator for IkValidatorOp {
    const NAME: &'static str = "ik-validator";
    const SUMMARY: &'static str = "TIAGo++ torso + left arm IK validator: validation request (base pose, step, objects, arm start, held object) + obstacle map with heights -> a trajectory the simulator executes without contact, or the first failing reason";
    type Config = ValidatorConfig;

    fn ports(_config: &ValidatorConfig) -> Ports {
        Ports::new()
            .input::<ValidationRequest>(validator_port::REQUEST)
            .input::<OccupancyGrid>(validator_port::OCCUPANCY)
            .output(&validator_port::RESULT)
            .output(&validator_port::ROBOT)
    }

    fn new(config: ValidatorConfig) -> Result<Self, ConfigError> {
        Ok(IkValidatorOp::with_validator(build_validator(config)?))
    }
}

impl Operator for IkValidatorOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            validator_port::REQUEST => self.pending.push_back(msg.decode()?),
            validator_port::OCCUPANCY => self.grid = Some(msg.decode()?),
            other => return Err(OperatorError::failed(format!("{} has no input `{other}`", Self::NAME))),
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

impl Validate for ReachabilityConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        self.model.validate().map_err(|e| e.within("model"))
    }
}

/// Ports of `ik-reachability`.
pub mod reachability_port {
    use super::{Output, ReachabilityResult};

    /// ReachabilityQuery: answered in arrival order (once a grid has come, with `use_occupancy`).
    pub const QUERY: &str = "query";
    /// OccupancyGrid with heights, only with `use_occupancy`; a new grid clears the cache.
    pub const OCCUPANCY: &str = "occupancy";
    pub const RESULT: Output<ReachabilityResult> = Output::new("result");
}

/// The `ik-reachability` operator.
pub struct IkReachabilityOp {
    pub core: Reachability,
    use_occupancy: bool,
    grid: Option<OccupancyGrid>,
    pending: VecDeque<ReachabilityQuery>,
}

impl IkReachabilityOp {
    /// The operator around an already built query core (tests, benchmarks).
    pub fn with_core(core: Reachability, use_occupancy: bool) -> Self {
        IkReachabilityOp { core, use_occupancy, grid: None, pending: VecDeque::new() }
    }
}

impl BuiltinOperator for IkReachabilityOp {
    const NAME: &'static str = "ik-reachability";
    const SUMMARY: &'static str =
        "which base poses of a grid admit a collision-free IK solution for a grasp (cached per query)";
    type Config = ReachabilityConfig;

    fn ports(config: &ReachabilityConfig) -> Ports {
        let ports = Ports::new().input::<ReachabilityQuery>(reachability_port::QUERY);
        let ports =
            if config.use_occupancy { ports.input::<OccupancyGrid>(reachability_port::OCCUPANCY) } else { ports };
        ports.output(&reachability_port::RESULT)
    }

    fn new(config: ReachabilityConfig) -> Result<Self, ConfigError> {
        // The model's errors are its fields' (`model.urdf_path`); the environment's stay the
        // config's as a whole.
        let validator =
            build_validator(config.model).map_err(|e| if e.path.is_empty() { e } else { e.within("model") })?;
        Ok(IkReachabilityOp::with_core(Reachability::new(validator), config.use_occupancy))
    }
}

impl Operator for IkReachabilityOp {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            reachability_port::QUERY => self.pending.push_back(msg.decode()?),
            reachability_port::OCCUPANCY if self.use_occupancy => {
                self.grid = Some(msg.decode()?);
                self.core.clear_cache();
            }
            other => return Err(OperatorError::failed(format!("{} has no input `{other}`", Self::NAME))),
        }
        if self.use_occupancy && self.grid.is_none() {
            return Ok(Flow::Continue);
        }
        while let Some(q) = self.pending.pop_front() {
            let r = self
                .core
                .query(&q, self.grid.as_ref())
                .map_err(|e| OperatorError::failed(format!("query {}: {e}", q.query_id)))?;
            ctx.send(&reachability_port::RESULT, &r)?;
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
