//! Messages of the runtime's built-in test operators (kind ids 900-999).

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::json_message;
use crate::message::{KindInfo, Message};

pub(crate) const KINDS: &[KindInfo] = &[<Counter as Message>::KIND, <FrameDigest as Message>::KIND];

/// A numbered message used to check ordering and completeness.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Counter {
    pub value: u64,
    /// How many hops (relays) the message has passed.
    #[serde(default)]
    pub hops: u32,
}
json_message!(Counter, 900, "Counter");

/// What a frame sink saw: a digest of a received tensor, to compare with the sender's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FrameDigest {
    pub index: u64,
    pub bytes: u64,
    /// FNV-1a 64 of the payload bytes.
    pub fnv1a: u64,
    /// Whether the receiver read the payload in place (true) or had to copy it.
    pub zero_copy: bool,
}
json_message!(FrameDigest, 901, "FrameDigest");
