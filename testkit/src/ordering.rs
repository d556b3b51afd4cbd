//! `test-alternator` and `test-merge-sink`: one producer that sends 0, 1, 2, ... alternately on
//! two outputs, and a consumer of both that requires them back in that order. The consumer
//! declares the odd input first and starts late, so that both queues are full when it begins:
//! a runtime that hands a node its inputs one after another (in declaration order) gives it
//! 1, 3, 5, ... first; one that hands them on in publish order gives 0, 1, 2, ...

use dataflow_api::messages::test::Counter;
use dataflow_api::operator::{
    BuiltinOperator, ConfigError, Context, Flow, Operator, OperatorError, Output, Ports, Received, Validate,
};
use serde::Deserialize;

/// Ports of `test-alternator` and `test-merge-sink`.
pub mod port {
    use super::{Counter, Output};

    /// Counters 0, 2, 4, ...
    pub const EVEN: Output<Counter> = Output::new("even");
    /// Counters 1, 3, 5, ...
    pub const ODD: Output<Counter> = Output::new("odd");
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AlternatorConfig {
    /// Number of counters over both outputs.
    count: u64,
}

impl Default for AlternatorConfig {
    fn default() -> Self {
        AlternatorConfig { count: 100 }
    }
}

impl Validate for AlternatorConfig {}

pub struct Alternator {
    count: u64,
    next: u64,
}

impl BuiltinOperator for Alternator {
    const NAME: &'static str = "test-alternator";
    const SUMMARY: &'static str = "sends Counter 0, 1, 2, ... alternately on `even` and `odd`";
    type Config = AlternatorConfig;

    fn ports(_config: &AlternatorConfig) -> Ports {
        Ports::new().output(&port::EVEN).output(&port::ODD)
    }

    fn new(config: AlternatorConfig) -> Result<Self, ConfigError> {
        Ok(Alternator { count: config.count, next: 0 })
    }
}

impl Operator for Alternator {
    fn on_tick(&mut self, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        if self.next >= self.count {
            return Ok(Flow::Finish);
        }
        let output = if self.next.is_multiple_of(2) { &port::EVEN } else { &port::ODD };
        ctx.send(output, &Counter { value: self.next, hops: 0 })?;
        self.next += 1;
        Ok(Flow::Continue)
    }
    fn on_input(&mut self, _: Received<'_>, _: &mut Context<'_>) -> Result<Flow, OperatorError> {
        Ok(Flow::Continue)
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MergeSinkConfig {
    /// How many counters must arrive over both inputs.
    expect: u64,
    /// Pause before reading anything, ms (so that both queues fill).
    start_delay_ms: u64,
}

impl Default for MergeSinkConfig {
    fn default() -> Self {
        MergeSinkConfig { expect: 100, start_delay_ms: 300 }
    }
}

impl Validate for MergeSinkConfig {}

pub struct MergeSink {
    config: MergeSinkConfig,
    next: u64,
    open: u32,
}

impl BuiltinOperator for MergeSink {
    const NAME: &'static str = "test-merge-sink";
    const SUMMARY: &'static str = "requires the Counters of `odd` and `even` in publish order, 0, 1, 2, ...";
    type Config = MergeSinkConfig;

    fn ports(_config: &MergeSinkConfig) -> Ports {
        // `odd` first: declaration order is not publish order.
        Ports::new().input::<Counter>(port::ODD.name).input::<Counter>(port::EVEN.name)
    }

    fn new(config: MergeSinkConfig) -> Result<Self, ConfigError> {
        Ok(MergeSink { config, next: 0, open: 2 })
    }
}

impl Operator for MergeSink {
    fn on_start(&mut self, _: &mut Context<'_>) -> Result<Flow, OperatorError> {
        std::thread::sleep(std::time::Duration::from_millis(self.config.start_delay_ms));
        Ok(Flow::Continue)
    }
    fn on_input(&mut self, msg: Received<'_>, _: &mut Context<'_>) -> Result<Flow, OperatorError> {
        let c: Counter = msg.decode()?;
        if c.value != self.next {
            return Err(OperatorError::failed(format!(
                "input `{}` gave counter {} where {} was published before it: inputs not in publish order",
                msg.input, c.value, self.next
            )));
        }
        self.next += 1;
        Ok(Flow::Continue)
    }
    fn on_input_closed(&mut self, _: &str, _: &mut Context<'_>) -> Result<Flow, OperatorError> {
        self.open -= 1;
        if self.open > 0 {
            return Ok(Flow::Continue);
        }
        if self.next != self.config.expect {
            return Err(OperatorError::failed(format!(
                "inputs ended after {} counters, expected {}",
                self.next, self.config.expect
            )));
        }
        Ok(Flow::Finish)
    }
}
