//! The contract between the `dataflow` runtime and every operator.
//!
//! * [`frame`]: the wire frame every message travels in, on every transport and in recordings.
//! * [`message`]: the [`Message`]/[`Encode`]/[`Decode`] traits and the registry of message kinds.
//! * [`messages`]: the message types (sensor tensors, poses, grids, tasks, candidates, VLM traffic).
//! * [`operator`]: the [`Operator`] trait, typed ports and the operator registry.
//! * [`step`]: which step of a task is current, the one rule every operator follows.
//!
//! Nothing here does I/O: the runtime moves frames, operators turn frames into frames.
//! The byte layouts are specified in `docs/wire-format.md` and pinned by golden vectors
//! (`operators/api/tests/golden/`) that the Python side checks too.

pub mod frame;
pub mod geometry;
pub mod message;
pub mod messages;
pub mod operator;
pub mod rng;
pub mod step;

pub use frame::{FRAME_HEADER_LEN, FrameHeader};
pub use message::{Body, BodyEncoding, Decode, DecodeError, Encode, EncodeAs, KindInfo, Message, View};
pub use operator::{
    BuiltinOperator, ConfigError, Context, Flow, Operator, OperatorDescriptor, OperatorError, Output, Outputs,
    PortSpec, Ports, Received, Registry, SendError, Validate,
};
