//! CDR payloads as ROS 2 writes them (rmw over DDS, rosbag2's `cdr` message encoding): a
//! 4-byte encapsulation header, then the message in XCDR1 ("plain CDR"): every primitive aligned
//! to its size (at most 8) counted from the end of the header, strings as a u32 length that
//! includes the terminating NUL, sequences as a u32 count, fixed arrays without one.
//!
//! The body is read and written by `cdr-encoding` (serde); this module owns the header, the
//! byte order it names, and the errors, which name the message type.

use cdr_encoding::{from_bytes, to_vec};
use serde::{Deserialize, Serialize};

/// The byte order of a payload, as its encapsulation header names it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Endianness {
    Little,
    Big,
}

/// Encapsulation identifiers (OMG DDS-XTypes 1.3, 7.6.3.1.2): plain CDR big / little endian.
const CDR_BE: [u8; 2] = [0x00, 0x00];
const CDR_LE: [u8; 2] = [0x00, 0x01];

/// Why a payload could not be read.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CdrError {
    #[error("{type_name}: {len} bytes, shorter than the 4-byte CDR encapsulation header")]
    NoHeader { type_name: &'static str, len: usize },
    #[error(
        "{type_name}: encapsulation {id:02x?} is not plain CDR (00 00 big endian, 00 01 little endian); \
         parameter lists (PL_CDR) and XCDR2 are not read"
    )]
    Encapsulation { type_name: &'static str, id: [u8; 2] },
    #[error("{type_name}: {reason} (payload of {len} bytes)")]
    Body { type_name: &'static str, reason: String, len: usize },
    #[error("{type_name}: {extra} bytes after the message, more than the 3 of alignment padding")]
    Trailing { type_name: &'static str, extra: usize },
    #[error("{type_name}: {reason}")]
    Invalid { type_name: &'static str, reason: String },
}

/// A ROS 2 message type: its full name (`sensor_msgs/msg/Image`), as in rosbag2 schemas and
/// rmw_zenoh key expressions.
pub trait RosMessage {
    const TYPE_NAME: &'static str;
}

/// Reads a CDR payload (header + body) as `T`, borrowing byte sequences from `payload`.
pub fn decode<'a, T: Deserialize<'a> + RosMessage>(payload: &'a [u8]) -> Result<T, CdrError> {
    let type_name = T::TYPE_NAME;
    if payload.len() < 4 {
        return Err(CdrError::NoHeader { type_name, len: payload.len() });
    }
    let id = [payload[0], payload[1]];
    let body = &payload[4..];
    let read = match id {
        CDR_LE => from_bytes::<T, byteorder::LittleEndian>(body),
        CDR_BE => from_bytes::<T, byteorder::BigEndian>(body),
        _ => return Err(CdrError::Encapsulation { type_name, id }),
    };
    let (message, used) = read.map_err(|e| CdrError::Body { type_name, reason: e.to_string(), len: payload.len() })?;
    // Writers pad the body to a multiple of 4; anything beyond that is not this message.
    let extra = body.len() - used.min(body.len());
    if extra > 3 {
        return Err(CdrError::Trailing { type_name, extra });
    }
    Ok(message)
}

/// Writes `message` as a CDR payload (header + body) in `order`.
pub fn encode<T: Serialize + RosMessage>(message: &T, order: Endianness) -> Result<Vec<u8>, CdrError> {
    let type_name = T::TYPE_NAME;
    let body = match order {
        Endianness::Little => to_vec::<T, byteorder::LittleEndian>(message),
        Endianness::Big => to_vec::<T, byteorder::BigEndian>(message),
    }
    .map_err(|e| CdrError::Invalid { type_name, reason: e.to_string() })?;
    let id = match order {
        Endianness::Little => CDR_LE,
        Endianness::Big => CDR_BE,
    };
    let mut out = Vec::with_capacity(4 + body.len());
    out.extend_from_slice(&[id[0], id[1], 0, 0]);
    out.extend_from_slice(&body);
    Ok(out)
}
