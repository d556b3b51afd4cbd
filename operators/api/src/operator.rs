//! The operator contract: an [`Operator`] receives frames on named inputs and sends messages on
//! named outputs through a [`Context`]. The runtime owns the transport; operators never see it,
//! so every operator is unit-testable with an in-memory [`Outputs`] (see [`testing`]).
//!
//! An operator type is one [`BuiltinOperator`] impl: its YAML name, its typed config (parsed and
//! [`Validate`]d once), its [`Ports`] for that config, its constructor. `Registry::add::<T>()`
//! registers it; `dataflow check` parses, validates and constructs every built-in node exactly
//! as `dataflow run` does before it starts anything. Output ports are typed constants
//! ([`Output`]), declared once and used by `ports` and by [`Context::send`] alike; input names are
//! `&str` constants used by `ports` and by the `match` in `on_input`.
//!
//! Life cycle, driven by the runtime in the operator's own process:
//! 1. [`BuiltinOperator::new`] from the node's typed config (`config:` in YAML);
//! 2. `on_start`, once, after every edge is connected;
//! 3. sources (no inputs): `on_tick` repeatedly until it returns [`Flow::Finish`];
//!    others: `on_input` per message, in arrival order per input;
//! 4. `on_upstream_closed` once all inputs from outside the node's cycle have ended;
//! 5. the node finishes when it returns `Flow::Finish`, or when all its inputs have ended.
//!    Its outputs are then closed (end-of-stream), which lets downstream nodes finish.
//!
//! In a cycle (the sampler <-> VLM loop) one member must decide when the loop's work is done:
//! it returns `Finish` from `on_upstream_closed` (or later from `on_input`) when it has nothing
//! pending; the others end when their inputs end.

use std::collections::BTreeMap;
use std::marker::PhantomData;

use serde::de::DeserializeOwned;
use thiserror::Error;

use crate::frame::FrameHeader;
use crate::message::{Decode, DecodeError, EncodeAs, EncodeError, KindInfo, Message, View, expect_kind};

/// What an operator wants after a callback.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    Finish,
}

/// An operator's failure. The runtime stops the graph and names the node.
#[derive(Debug, Error)]
pub enum OperatorError {
    #[error("input `{input}`: {source}")]
    Decode { input: String, source: DecodeError },
    #[error(transparent)]
    Send(#[from] SendError),
    #[error("{0}")]
    Failed(String),
}

impl OperatorError {
    pub fn failed(msg: impl Into<String>) -> Self {
        OperatorError::Failed(msg.into())
    }
}

/// Why a message could not be sent.
#[derive(Debug, Error)]
pub enum SendError {
    #[error("operator has no output named `{0}`")]
    UnknownOutput(String),
    #[error("output `{output}` carries {expected}, not {found}")]
    WrongKind { output: String, expected: &'static str, found: &'static str },
    #[error(transparent)]
    Encode(#[from] EncodeError),
    #[error("transport failed on output `{output}`: {reason}")]
    Transport { output: String, reason: String },
}

/// A port: a name and the kind of message it carries (`None` = any kind, for generic
/// operators such as relays and recorders). An input is required unless declared optional:
/// `dataflow check` refuses a graph that leaves a required input unbound, since the node would
/// wait on it for ever.
#[derive(Debug, Clone, PartialEq)]
pub struct PortSpec {
    pub name: String,
    pub kind: Option<&'static KindInfo>,
    /// Inputs only: the operator works (differently, as its docs say) without it.
    pub optional: bool,
}

impl PortSpec {
    pub fn new(name: &str, kind: &'static KindInfo) -> Self {
        PortSpec { name: name.to_string(), kind: Some(kind), optional: false }
    }
    pub fn any(name: &str) -> Self {
        PortSpec { name: name.to_string(), kind: None, optional: false }
    }
    /// The same port, optional.
    pub fn optional(self) -> Self {
        PortSpec { optional: true, ..self }
    }
}

/// The typed inputs and outputs of an operator, as built from its config.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Ports {
    pub inputs: Vec<PortSpec>,
    pub outputs: Vec<PortSpec>,
}

impl Ports {
    pub fn new() -> Self {
        Self::default()
    }
    /// Adds a required input named by the operator's input constant, carrying `M`.
    pub fn input<M: Message>(mut self, name: &str) -> Self {
        self.inputs.push(PortSpec::new(name, &M::KIND));
        self
    }
    /// Adds an optional input: the operator runs without it (say what it does then).
    pub fn optional_input<M: Message>(mut self, name: &str) -> Self {
        self.inputs.push(PortSpec::new(name, &M::KIND).optional());
        self
    }
    /// Adds a required input, or an optional one when `required` is false (inputs whose need
    /// depends on the config).
    pub fn input_if<M: Message>(self, name: &str, required: bool) -> Self {
        if required { self.input::<M>(name) } else { self.optional_input::<M>(name) }
    }
    /// Adds an output from its typed constant.
    pub fn output<M: Message>(mut self, port: &Output<M>) -> Self {
        self.outputs.push(port.spec());
        self
    }
}

/// A typed output port, declared once as a constant and used by the operator's `ports` and by
/// [`Context::send`]: a message of another type cannot be sent on it, and a misspelt port
/// name is a compile error rather than a run-time one.
pub struct Output<M> {
    pub name: &'static str,
    message: PhantomData<fn(M)>,
}

impl<M> Output<M> {
    pub const fn new(name: &'static str) -> Self {
        Output { name, message: PhantomData }
    }
}

impl<M: Message> Output<M> {
    /// The port as declared in [`Ports`].
    pub fn spec(&self) -> PortSpec {
        PortSpec::new(self.name, &M::KIND)
    }
}

impl<M> std::fmt::Debug for Output<M> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Output({})", self.name)
    }
}

/// A received frame, borrowed from the transport (shared memory for local edges).
#[derive(Debug, Clone, Copy)]
pub struct Received<'a> {
    pub input: &'a str,
    pub header: FrameHeader,
    pub body: &'a [u8],
}

impl<'a> Received<'a> {
    /// Decodes (copies) the message, checking its kind.
    pub fn decode<M: Decode>(&self) -> Result<M, OperatorError> {
        expect_kind(&M::KIND, self.header.kind)
            .and_then(|_| M::decode_body(self.body))
            .map_err(|source| OperatorError::Decode { input: self.input.to_string(), source })
    }
    /// A zero-copy view of the message, checking its kind.
    pub fn view<V: View<'a>>(&self) -> Result<V, OperatorError> {
        expect_kind(&V::KIND, self.header.kind)
            .and_then(|_| V::view_body(self.body))
            .map_err(|source| OperatorError::Decode { input: self.input.to_string(), source })
    }
}

/// Where an operator's messages go. Implemented by the runtime's transports and by
/// [`testing::Captured`].
pub trait Outputs {
    /// Publishes one message of `kind` with a body of exactly `len` bytes, written by `write`
    /// straight into the transport's buffer (a loaned shared-memory sample for local edges).
    fn publish(
        &mut self,
        output: &str,
        kind: &'static KindInfo,
        len: usize,
        write: &mut dyn FnMut(&mut [u8]),
    ) -> Result<(), SendError>;
}

/// What an operator can do during a callback.
pub struct Context<'a> {
    pub node_id: &'a str,
    /// The run's seed (`dataflow run --seed`), mixed with the node id by [`Context::node_seed`].
    pub seed: u64,
    outputs: &'a mut dyn Outputs,
}

impl<'a> Context<'a> {
    pub fn new(node_id: &'a str, seed: u64, outputs: &'a mut dyn Outputs) -> Self {
        Context { node_id, seed, outputs }
    }

    /// Encodes and sends a message on a typed output; the body is copied once, into the
    /// transport's buffer.
    pub fn send<M: Message>(&mut self, output: &Output<M>, msg: &impl EncodeAs<M>) -> Result<(), SendError> {
        let body = msg.encode_as()?;
        let len = body.len();
        self.outputs.publish(output.name, &M::KIND, len, &mut |buf| body.write_into(buf))
    }

    /// Sends a message on a typed output whose body the caller writes in place (`len` bytes:
    /// a tensor straight into shared memory).
    pub fn send_with<M: Message>(
        &mut self,
        output: &Output<M>,
        len: usize,
        write: &mut dyn FnMut(&mut [u8]),
    ) -> Result<(), SendError> {
        self.outputs.publish(output.name, &M::KIND, len, write)
    }

    /// Sends an already-encoded body of `kind` on an output named at run time: for generic
    /// operators only (relays, recorded sources), whose ports come from their config. The
    /// runtime refuses an output the node did not declare, naming the node.
    pub fn send_raw(
        &mut self,
        output: &str,
        kind: &'static KindInfo,
        len: usize,
        write: &mut dyn FnMut(&mut [u8]),
    ) -> Result<(), SendError> {
        self.outputs.publish(output, kind, len, write)
    }

    /// A seed for this node's random generator: the run seed mixed with the node id, so nodes
    /// draw independent streams and a replay draws the same ones.
    pub fn node_seed(&self) -> u64 {
        mix_seed(self.seed, self.node_id)
    }
}

/// Mixes a seed with a name (FNV-1a of the name, then splitmix64).
pub fn mix_seed(seed: u64, name: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    let mut z = seed ^ h;
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// An operator: a thin wrapper that moves messages in and out of a pure core.
pub trait Operator: Send {
    fn on_start(&mut self, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        Ok(Flow::Continue)
    }
    /// Sources only: produce the next messages. Called repeatedly until `Finish`.
    fn on_tick(&mut self, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        Ok(Flow::Finish)
    }
    fn on_input(&mut self, msg: Received<'_>, ctx: &mut Context<'_>) -> Result<Flow, OperatorError>;
    /// All inputs from outside this node's cycle have ended (called at most once).
    fn on_upstream_closed(&mut self, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        Ok(Flow::Continue)
    }
    /// One input ended (its producer finished).
    fn on_input_closed(&mut self, _input: &str, _ctx: &mut Context<'_>) -> Result<Flow, OperatorError> {
        Ok(Flow::Continue)
    }
}

/// Error in a node's `config:`, reported by `dataflow check` at the line and column of the
/// offending key (`path`, e.g. `sampler.r_star` or `episodes[0].task`; empty = the config as a
/// whole).
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{}", self.describe())]
pub struct ConfigError {
    pub path: String,
    pub message: String,
}

impl ConfigError {
    /// An error about the config as a whole.
    pub fn new(message: impl Into<String>) -> Self {
        ConfigError { path: String::new(), message: message.into() }
    }
    /// An error about the value at `path` (`a.b[2].c`).
    pub fn at(path: impl Into<String>, message: impl Into<String>) -> Self {
        ConfigError { path: path.into(), message: message.into() }
    }
    /// The same error inside the config's field `prefix` (for nested configs that validate
    /// themselves: `c.sampler.validate().map_err(|e| e.within("sampler"))`).
    pub fn within(mut self, prefix: &str) -> Self {
        self.path = match (prefix.is_empty(), self.path.is_empty(), self.path.starts_with('[')) {
            (true, _, _) => self.path,
            (false, true, _) => prefix.to_string(),
            (false, false, true) => format!("{prefix}{}", self.path),
            (false, false, false) => format!("{prefix}.{}", self.path),
        };
        self
    }
    fn describe(&self) -> String {
        if self.path.is_empty() { self.message.clone() } else { format!("`{}`: {}", self.path, self.message) }
    }
}

/// A config's own rules beyond its types (ranges, consistency between fields). `dataflow check`
/// runs them, so a config that validates builds; an error names the field
/// ([`ConfigError::at`]).
pub trait Validate {
    fn validate(&self) -> Result<(), ConfigError> {
        Ok(())
    }
}

/// A built-in operator type: the one contract between an operator crate and the runtime.
///
/// `Config` is parsed from the node's `config:` (a missing `config:` is an empty mapping, so
/// fields take their serde defaults) and validated once; `ports` and `new` see only a
/// validated config. `new` may still fail for what only construction can know (a file named by
/// the config, a robot model); `dataflow check` constructs every built-in node, so those errors
/// surface before anything starts too.
pub trait BuiltinOperator: Operator + Sized + 'static {
    /// The name in YAML: `operator: <NAME>`.
    const NAME: &'static str;
    /// One line for `dataflow operators`.
    const SUMMARY: &'static str;
    type Config: DeserializeOwned + Validate;
    fn ports(config: &Self::Config) -> Ports;
    fn new(config: Self::Config) -> Result<Self, ConfigError>;
}

/// A registered operator type, erased: what the runtime calls. Made only by
/// [`OperatorDescriptor::of`], so ports and construction always parse and validate the config
/// the same way.
#[derive(Clone, Copy)]
pub struct OperatorDescriptor {
    pub name: &'static str,
    pub summary: &'static str,
    /// Parses and validates a config and gives the ports it implies.
    pub ports: fn(&serde_json::Value) -> Result<Ports, ConfigError>,
    /// Parses and validates a config and constructs the operator.
    pub build: fn(&serde_json::Value) -> Result<Box<dyn Operator>, ConfigError>,
}

impl OperatorDescriptor {
    pub fn of<T: BuiltinOperator>() -> Self {
        OperatorDescriptor {
            name: T::NAME,
            summary: T::SUMMARY,
            ports: |v| Ok(T::ports(&validated_config::<T::Config>(v)?)),
            build: |v| Ok(Box::new(T::new(validated_config::<T::Config>(v)?)?)),
        }
    }
}

impl std::fmt::Debug for OperatorDescriptor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OperatorDescriptor").field("name", &self.name).finish()
    }
}

/// Parses an operator config (a JSON value; `null`, no `config:`, is an empty mapping) into its
/// typed struct, naming the path of the offending value.
pub fn parse_config<C: DeserializeOwned>(value: &serde_json::Value) -> Result<C, ConfigError> {
    let empty = serde_json::Value::Object(Default::default());
    let value = if value.is_null() { &empty } else { value };
    serde_path_to_error::deserialize(value).map_err(|e| {
        let mut path = String::new();
        for segment in e.path() {
            use serde_path_to_error::Segment;
            match segment {
                Segment::Seq { index } => path.push_str(&format!("[{index}]")),
                Segment::Map { key } => {
                    if !path.is_empty() {
                        path.push('.');
                    }
                    path.push_str(key);
                }
                Segment::Enum { .. } => {}
                Segment::Unknown => break,
            }
        }
        // For an unknown key the path ends with that key (the plan then points at the key).
        ConfigError::at(path, e.into_inner().to_string())
    })
}

/// [`parse_config`], then [`Validate::validate`].
pub fn validated_config<C: DeserializeOwned + Validate>(value: &serde_json::Value) -> Result<C, ConfigError> {
    let c: C = parse_config(value)?;
    c.validate()?;
    Ok(c)
}

/// The set of built-in operators known to the runtime.
#[derive(Debug, Default, Clone)]
pub struct Registry {
    operators: BTreeMap<&'static str, OperatorDescriptor>,
}

impl Registry {
    pub fn new() -> Self {
        Self::default()
    }
    /// Registers an operator type.
    ///
    /// # Panics
    /// If the name is already taken (a build-time wiring bug, not user input).
    pub fn add<T: BuiltinOperator>(&mut self) {
        let d = OperatorDescriptor::of::<T>();
        assert!(self.operators.insert(d.name, d).is_none(), "operator `{}` registered twice", d.name);
    }
    pub fn get(&self, name: &str) -> Option<&OperatorDescriptor> {
        self.operators.get(name)
    }
    pub fn names(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.operators.keys().copied()
    }
}

#[cfg(test)]
mod config_tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Default, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    struct Inner {
        radius: f64,
    }

    #[derive(Debug, Default, Deserialize)]
    #[serde(deny_unknown_fields, default)]
    struct Outer {
        count: u32,
        inner: Inner,
        list: Vec<Inner>,
    }

    impl Validate for Outer {
        fn validate(&self) -> Result<(), ConfigError> {
            if self.inner.radius < 0.0 {
                return Err(ConfigError::at("radius", "must be >= 0").within("inner"));
            }
            Ok(())
        }
    }

    #[test]
    fn config_errors_name_the_path_of_the_offending_value() {
        let cases = [
            (serde_json::json!({"count": "many"}), "count", "invalid type: string \"many\", expected u32"),
            (serde_json::json!({"inner": {"radius": true}}), "inner.radius", "invalid type: boolean"),
            (serde_json::json!({"list": [{}, {"radius": "x"}]}), "list[1].radius", "invalid type: string"),
            (serde_json::json!({"colour": 1}), "colour", "unknown field `colour`"),
            (serde_json::json!({"inner": {"radiu": 1}}), "inner.radiu", "unknown field `radiu`"),
            (serde_json::json!({"inner": {"radius": -1.0}}), "inner.radius", "must be >= 0"),
            (serde_json::json!(3), "", "invalid type: integer `3`"),
        ];
        for (value, path, message) in cases {
            let e = validated_config::<Outer>(&value).expect_err(&value.to_string());
            assert_eq!(e.path, path, "{value}: {e}");
            assert!(e.message.starts_with(message), "{value}: {e}");
        }
        // No `config:` is an empty mapping: every field takes its default.
        let c = validated_config::<Outer>(&serde_json::Value::Null).unwrap();
        assert_eq!((c.count, c.inner.radius, c.list.len()), (0, 0.0, 0));
        assert_eq!(ConfigError::at("[2].x", "m").within("list").path, "list[2].x");
        assert_eq!(ConfigError::new("m").within("a").to_string(), "`a`: m");
    }
}

/// In-memory outputs for unit tests of operators.
pub mod testing {
    use super::*;

    /// Every message an operator sent, in order: (output, kind id, body bytes).
    #[derive(Debug, Default)]
    pub struct Captured {
        pub sent: Vec<(String, u16, Vec<u8>)>,
    }

    impl Captured {
        /// Decodes every message sent on `output`.
        pub fn decoded<M: Decode>(&self, output: &str) -> Vec<M> {
            self.sent
                .iter()
                .filter(|(o, k, _)| o == output && *k == M::KIND.id)
                .map(|(_, _, b)| M::decode_body(b).expect("captured message decodes"))
                .collect()
        }
    }

    impl Outputs for Captured {
        fn publish(
            &mut self,
            output: &str,
            kind: &'static KindInfo,
            len: usize,
            write: &mut dyn FnMut(&mut [u8]),
        ) -> Result<(), SendError> {
            let mut buf = vec![0; len];
            write(&mut buf);
            self.sent.push((output.to_string(), kind.id, buf));
            Ok(())
        }
    }

    /// A task whose steps look for `objects` in order (pick-and-place wording; steps at (1, 0)).
    pub fn task(objects: &[&str]) -> crate::messages::sim::Task {
        use crate::messages::sim::{Task, TaskStep};
        Task {
            task: "pick_and_place".into(),
            trial: 0,
            seed: 1,
            instruction: "put the can in the bin".into(),
            steps: objects
                .iter()
                .map(|o| TaskStep {
                    object: o.to_string(),
                    sub_instruction: format!("go to the {o}"),
                    position: [1.0, 0.0],
                })
                .collect(),
        }
    }

    /// Builds a [`Received`] for feeding an operator in a test.
    pub fn received<'a>(input: &'a str, kind: &KindInfo, body: &'a [u8]) -> Received<'a> {
        Received { input, header: FrameHeader { kind: kind.id, flags: 0, seq: 0, publish_time_ns: 0 }, body }
    }
}
