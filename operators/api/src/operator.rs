//! The operator contract: an [`Operator`] receives frames on named inputs and sends messages on
//! named outputs through a [`Context`]. The runtime owns the transport; operators never see it,
//! so every operator is unit-testable with an in-memory [`Outputs`] (see [`testing`]).
//!
//! Life cycle, driven by the runtime in the operator's own process:
//! 1. `OperatorDescriptor::build` from the node's typed config (`config:` in YAML);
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

use thiserror::Error;

use crate::frame::FrameHeader;
use crate::message::{Decode, DecodeError, Encode, EncodeError, KindInfo, View, expect_kind};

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
/// operators such as relays and recorders).
#[derive(Debug, Clone, PartialEq)]
pub struct PortSpec {
    pub name: String,
    pub kind: Option<&'static KindInfo>,
}

impl PortSpec {
    pub fn new(name: &str, kind: &'static KindInfo) -> Self {
        PortSpec { name: name.to_string(), kind: Some(kind) }
    }
    pub fn any(name: &str) -> Self {
        PortSpec { name: name.to_string(), kind: None }
    }
}

/// The typed inputs and outputs of an operator, as built from its config.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Ports {
    pub inputs: Vec<PortSpec>,
    pub outputs: Vec<PortSpec>,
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

    /// Encodes and sends a message; the body is copied once, into the transport's buffer.
    pub fn send<M: Encode>(&mut self, output: &str, msg: &M) -> Result<(), SendError> {
        let body = msg.encode_body()?;
        let len = body.len();
        self.outputs.publish(output, &M::KIND, len, &mut |buf| body.write_into(buf))
    }

    /// Sends a message of `kind` whose body the caller writes in place (`len` bytes).
    pub fn send_with(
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

/// Error in a node's `config:`, reported by `dataflow check` with the node's location.
#[derive(Debug, Error)]
#[error("{0}")]
pub struct ConfigError(pub String);

/// A built-in operator: its name in YAML (`operator: <name>`), its ports for a config, and a
/// constructor. Configs arrive as JSON values (transcoded from the YAML); operators parse them
/// into a typed struct with `deny_unknown_fields`.
#[derive(Clone, Copy)]
pub struct OperatorDescriptor {
    pub name: &'static str,
    pub summary: &'static str,
    pub ports: fn(&serde_json::Value) -> Result<Ports, ConfigError>,
    pub build: fn(&serde_json::Value) -> Result<Box<dyn Operator>, ConfigError>,
}

impl std::fmt::Debug for OperatorDescriptor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OperatorDescriptor").field("name", &self.name).finish()
    }
}

/// Parses an operator config (JSON value, `null` = all defaults) into its typed struct.
pub fn parse_config<C: serde::de::DeserializeOwned + Default>(value: &serde_json::Value) -> Result<C, ConfigError> {
    if value.is_null() {
        return Ok(C::default());
    }
    serde_json::from_value(value.clone()).map_err(|e| ConfigError(e.to_string()))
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
    /// Adds an operator.
    ///
    /// # Panics
    /// If the name is already taken (a build-time wiring bug, not user input).
    pub fn add(&mut self, d: OperatorDescriptor) {
        assert!(self.operators.insert(d.name, d).is_none(), "operator `{}` registered twice", d.name);
    }
    pub fn get(&self, name: &str) -> Option<&OperatorDescriptor> {
        self.operators.get(name)
    }
    pub fn names(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.operators.keys().copied()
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

    /// Builds a [`Received`] for feeding an operator in a test.
    pub fn received<'a>(input: &'a str, kind: &KindInfo, body: &'a [u8]) -> Received<'a> {
        Received { input, header: FrameHeader { kind: kind.id, flags: 0, seq: 0, publish_time_ns: 0 }, body }
    }
}
