//! Message traits and the registry of message kinds.
//!
//! A message kind has a stable numeric id (in the frame header), a name (used in YAML port
//! types and as the MCAP schema name), and a body encoding: `Json` (UTF-8 JSON, with a JSON
//! schema derived from the Rust type) or `Binary` (a fixed little-endian layout, for tensors
//! that are read in place from shared memory).
//!
//! Id ranges per module keep the registry conflict-free: sensor 1-99, sim 100-149,
//! perception 150-199, planning 200-249, vlm 250-299, kinematics 300-349, test 900-999.

use std::borrow::Cow;

use thiserror::Error;

/// How a kind's body is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BodyEncoding {
    /// UTF-8 JSON object; `KindInfo::json_schema` gives its schema.
    Json,
    /// A fixed little-endian binary layout documented on the type.
    Binary,
}

/// Static description of one message kind.
#[derive(Debug, Clone, Copy)]
pub struct KindInfo {
    pub id: u16,
    pub name: &'static str,
    pub encoding: BodyEncoding,
    /// JSON schema of the body for `Json` kinds; `None` for binary kinds.
    pub json_schema: fn() -> Option<serde_json::Value>,
}

impl PartialEq for KindInfo {
    fn eq(&self, other: &Self) -> bool {
        self.id == other.id
    }
}

/// A message type with a kind.
pub trait Message {
    const KIND: KindInfo;
}

/// A message body to be written: one or more byte parts, concatenated on the wire.
/// Parts borrow from the message where they can, so a tensor is copied once, straight into
/// the transport's buffer.
#[derive(Debug, Default)]
pub struct Body<'a> {
    pub parts: Vec<Cow<'a, [u8]>>,
}

impl<'a> Body<'a> {
    pub fn len(&self) -> usize {
        self.parts.iter().map(|p| p.len()).sum()
    }
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Writes all parts into `out`, which must be exactly `self.len()` long.
    pub fn write_into(&self, out: &mut [u8]) {
        let mut at = 0;
        for part in &self.parts {
            out[at..at + part.len()].copy_from_slice(part);
            at += part.len();
        }
        debug_assert_eq!(at, out.len());
    }
    pub fn to_vec(&self) -> Vec<u8> {
        let mut out = vec![0; self.len()];
        self.write_into(&mut out);
        out
    }
}

/// A message that can be encoded into a body.
pub trait Encode: Message {
    fn encode_body(&self) -> Result<Body<'_>, EncodeError>;
}

/// What can be sent as message `M`: `M` itself, and borrowed forms of it (an [`ImageView`] or a
/// [`DepthView`] of a sensor's buffer), so that a driver's pixels go into the transport's
/// buffer without an owned copy first. The body is `M`'s.
///
/// [`ImageView`]: crate::messages::sensor::ImageView
/// [`DepthView`]: crate::messages::sensor::DepthView
pub trait EncodeAs<M: Message> {
    fn encode_as(&self) -> Result<Body<'_>, EncodeError>;
}

impl<M: Encode> EncodeAs<M> for M {
    fn encode_as(&self) -> Result<Body<'_>, EncodeError> {
        Encode::encode_body(self)
    }
}

/// A message that can be decoded (copied) out of a body.
pub trait Decode: Message + Sized {
    fn decode_body(body: &[u8]) -> Result<Self, DecodeError>;
}

/// A borrowed, zero-copy view of a body (images, depth, masks read in place).
pub trait View<'a>: Sized {
    const KIND: KindInfo;
    fn view_body(body: &'a [u8]) -> Result<Self, DecodeError>;
}

/// Why a body could not be encoded.
#[derive(Debug, Error)]
pub enum EncodeError {
    #[error("cannot encode {kind}: {reason}")]
    Invalid { kind: &'static str, reason: String },
}

/// Why bytes could not be decoded. Every variant names what was wrong.
#[derive(Debug, Error, PartialEq)]
pub enum DecodeError {
    #[error("truncated {what}: needed {needed} bytes, got {got}")]
    Truncated { what: &'static str, needed: usize, got: usize },
    #[error("bad frame magic {found:?}, expected b\"DFW1\"")]
    BadMagic { found: [u8; 4] },
    #[error("expected message kind {expected} ({expected_id}), got kind id {found_id}")]
    WrongKind { expected: &'static str, expected_id: u16, found_id: u16 },
    #[error("invalid JSON body for {kind}: {reason}")]
    Json { kind: &'static str, reason: String },
    #[error("invalid body: {0}")]
    Invalid(String),
}

/// Implements [`Message`], [`Encode`] and [`Decode`] for a serde + schemars type whose body
/// is JSON.
#[macro_export]
macro_rules! json_message {
    ($ty:ty, $id:expr, $name:expr) => {
        impl $crate::message::Message for $ty {
            const KIND: $crate::message::KindInfo = $crate::message::KindInfo {
                id: $id,
                name: $name,
                encoding: $crate::message::BodyEncoding::Json,
                json_schema: || Some(::serde_json::to_value(::schemars::schema_for!($ty)).expect("schema is JSON")),
            };
        }
        impl $crate::message::Encode for $ty {
            fn encode_body(&self) -> Result<$crate::message::Body<'_>, $crate::message::EncodeError> {
                let bytes = ::serde_json::to_vec(self)
                    .map_err(|e| $crate::message::EncodeError::Invalid { kind: $name, reason: e.to_string() })?;
                Ok($crate::message::Body { parts: vec![::std::borrow::Cow::Owned(bytes)] })
            }
        }
        impl $crate::message::Decode for $ty {
            fn decode_body(body: &[u8]) -> Result<Self, $crate::message::DecodeError> {
                ::serde_json::from_slice(body)
                    .map_err(|e| $crate::message::DecodeError::Json { kind: $name, reason: e.to_string() })
            }
        }
    };
}

/// Every registered message kind, in id order.
pub fn kinds() -> Vec<&'static KindInfo> {
    let mut all: Vec<&'static KindInfo> = crate::messages::sensor::KINDS
        .iter()
        .chain(crate::messages::sim::KINDS)
        .chain(crate::messages::perception::KINDS)
        .chain(crate::messages::planning::KINDS)
        .chain(crate::messages::projection::KINDS)
        .chain(crate::messages::vlm::KINDS)
        .chain(crate::messages::kinematics::KINDS)
        .chain(crate::messages::executor::KINDS)
        .chain(crate::messages::test::KINDS)
        .collect();
    all.sort_by_key(|k| k.id);
    all
}

/// Looks a kind up by its name (as written in YAML port types).
pub fn kind_by_name(name: &str) -> Option<&'static KindInfo> {
    kinds().into_iter().find(|k| k.name == name)
}

/// Looks a kind up by its id (as found in a frame header).
pub fn kind_by_id(id: u16) -> Option<&'static KindInfo> {
    kinds().into_iter().find(|k| k.id == id)
}

/// Checks that a frame's kind id is the one a decoder expects.
pub fn expect_kind(expected: &KindInfo, found_id: u16) -> Result<(), DecodeError> {
    if expected.id == found_id {
        Ok(())
    } else {
        Err(DecodeError::WrongKind { expected: expected.name, expected_id: expected.id, found_id })
    }
}

/// Little-endian field readers for binary layouts, with truncation errors naming the field.
pub(crate) struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
    what: &'static str,
}

impl<'a> Reader<'a> {
    pub(crate) fn new(bytes: &'a [u8], what: &'static str) -> Self {
        Self { bytes, at: 0, what }
    }
    pub(crate) fn take(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len()).ok_or(DecodeError::Truncated {
            what: self.what,
            needed: self.at.saturating_add(n),
            got: self.bytes.len(),
        })?;
        let out = &self.bytes[self.at..end];
        self.at = end;
        Ok(out)
    }
    pub(crate) fn u32(&mut self) -> Result<u32, DecodeError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }
    pub(crate) fn f32(&mut self) -> Result<f32, DecodeError> {
        Ok(f32::from_le_bytes(self.take(4)?.try_into().expect("4 bytes")))
    }
    pub(crate) fn f64(&mut self) -> Result<f64, DecodeError> {
        Ok(f64::from_le_bytes(self.take(8)?.try_into().expect("8 bytes")))
    }
    pub(crate) fn rest(&mut self) -> &'a [u8] {
        let out = &self.bytes[self.at..];
        self.at = self.bytes.len();
        out
    }
}
