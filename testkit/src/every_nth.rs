//! `every-nth`: forwards every n-th Counter message. The complete example of ARCHITECTURE.md
//! ("Writing an operator"); adding it to this crate touched this file and one line of `lib.rs`.

use dataflow_api::Validate;
use dataflow_api::messages::test::Counter;
use dataflow_api::{BuiltinOperator, ConfigError, Context, Flow, Operator, OperatorError, Output, Ports, Received};
use serde::Deserialize;

/// The operator's config, `config:` in YAML. A missing `config:` is `{}`: every field defaulted.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EveryNthConfig {
    /// Forward one message in `n`.
    pub n: u64,
}

impl Default for EveryNthConfig {
    fn default() -> Self {
        EveryNthConfig { n: 2 }
    }
}

/// Rules beyond the types; `dataflow check` reports them at the offending value's line:col.
impl Validate for EveryNthConfig {
    fn validate(&self) -> Result<(), ConfigError> {
        if self.n == 0 {
            return Err(ConfigError::at("n", "must be >= 1, got 0"));
        }
        Ok(())
    }
}

/// The ports, declared once: `ports` and the code below use these names.
pub const IN: &str = "in";
pub const OUT: Output<Counter> = Output::new("out");

pub struct EveryNth {
    n: u64,
    seen: u64,
}

impl BuiltinOperator for EveryNth {
    const NAME: &'static str = "every-nth";
    const SUMMARY: &'static str = "forwards every n-th Counter message (the example operator)";
    type Config = EveryNthConfig;

    fn ports(_config: &EveryNthConfig) -> Ports {
        Ports::new().input::<Counter>(IN).output(&OUT)
    }

    fn new(config: EveryNthConfig) -> Result<Self, ConfigError> {
        Ok(EveryNth { n: config.n, seen: 0 })
    }
}

impl Operator for EveryNth {
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        match msg.input {
            IN => {
                let counter: Counter = msg.decode()?;
                self.seen += 1;
                if self.seen.is_multiple_of(self.n) {
                    ctx.send(&OUT, &counter)?;
                }
                Ok(Flow::Continue)
            }
            other => Err(OperatorError::failed(format!("every-nth has no input `{other}`"))),
        }
    }
}

#[cfg(test)]
mod tests {
    use dataflow_api::message::{Encode, Message};
    use dataflow_api::operator::testing::{Captured, received};
    use dataflow_api::{OperatorDescriptor, Registry};

    use super::*;

    #[test]
    fn forwards_every_nth_and_check_refuses_n_0() {
        let mut out = Captured::default();
        let mut op = EveryNth::new(EveryNthConfig { n: 3 }).unwrap();
        for value in 1..=7 {
            let body = Counter { value, hops: 0 }.encode_body().unwrap().to_vec();
            let mut ctx = Context::new("nth", 0, &mut out);
            op.on_input(received(IN, &Counter::KIND, &body), &mut ctx).unwrap();
        }
        let values: Vec<u64> = out.decoded::<Counter>("out").iter().map(|c| c.value).collect();
        assert_eq!(values, [3, 6]);
        let e = (OperatorDescriptor::of::<EveryNth>().ports)(&serde_json::json!({"n": 0})).unwrap_err();
        assert_eq!((e.path.as_str(), e.message.as_str()), ("n", "must be >= 1, got 0"));
        let mut registry = Registry::new();
        crate::register(&mut registry);
        assert!(registry.get("every-nth").is_some());
    }

    /// ARCHITECTURE.md shows this file's code (above the tests), so the example there compiles and is tested.
    #[test]
    fn architecture_md_shows_this_operator() {
        let source = include_str!("every_nth.rs");
        let code = source.split("#[cfg(test)]").next().unwrap();
        let code = code.split_once("\n\n").unwrap().1.trim(); // without the module comment
        let doc = include_str!("../../ARCHITECTURE.md");
        assert!(doc.contains(code), "ARCHITECTURE.md's \"Writing an operator\" is not this file's code");
    }
}
