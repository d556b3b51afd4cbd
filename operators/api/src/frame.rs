//! The wire frame: a fixed 24-byte little-endian header followed by the message body.
//!
//! ```text
//! offset  size  field
//! 0       4     magic  b"DFW1"
//! 4       2     kind   u16  message kind id (see `message::kinds()`)
//! 6       2     flags  u16  bit 0 = end of stream (body empty); other bits zero
//! 8       8     seq    u64  per-output sequence number, from 0
//! 16      8     publish_time_ns u64 unix epoch nanoseconds when the producer published
//! 24      ...   body
//! ```
//! The header is a multiple of 8 bytes so that tensor data in the body keeps its alignment.

use crate::message::DecodeError;

/// Length of the frame header in bytes.
pub const FRAME_HEADER_LEN: usize = 24;
/// Magic bytes at the start of every frame.
pub const FRAME_MAGIC: [u8; 4] = *b"DFW1";
/// Flag bit: this frame closes the stream of its output (no body).
pub const FLAG_END_OF_STREAM: u16 = 1;

/// The decoded fixed header of a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameHeader {
    pub kind: u16,
    pub flags: u16,
    pub seq: u64,
    pub publish_time_ns: u64,
}

impl FrameHeader {
    /// Writes the header into the first [`FRAME_HEADER_LEN`] bytes of `out`.
    ///
    /// # Panics
    /// If `out` is shorter than the header (a caller bug, not an input error).
    pub fn write(&self, out: &mut [u8]) {
        out[0..4].copy_from_slice(&FRAME_MAGIC);
        out[4..6].copy_from_slice(&self.kind.to_le_bytes());
        out[6..8].copy_from_slice(&self.flags.to_le_bytes());
        out[8..16].copy_from_slice(&self.seq.to_le_bytes());
        out[16..24].copy_from_slice(&self.publish_time_ns.to_le_bytes());
    }

    /// Splits a frame into its header and body.
    pub fn parse(frame: &[u8]) -> Result<(FrameHeader, &[u8]), DecodeError> {
        if frame.len() < FRAME_HEADER_LEN {
            return Err(DecodeError::Truncated { what: "frame header", needed: FRAME_HEADER_LEN, got: frame.len() });
        }
        if frame[0..4] != FRAME_MAGIC {
            return Err(DecodeError::BadMagic { found: [frame[0], frame[1], frame[2], frame[3]] });
        }
        let u16_at = |i: usize| u16::from_le_bytes([frame[i], frame[i + 1]]);
        let u64_at = |i: usize| u64::from_le_bytes(frame[i..i + 8].try_into().expect("8 bytes"));
        let header = FrameHeader { kind: u16_at(4), flags: u16_at(6), seq: u64_at(8), publish_time_ns: u64_at(16) };
        if header.flags & !FLAG_END_OF_STREAM != 0 {
            return Err(DecodeError::Invalid(format!("unknown frame flags {:#06x}", header.flags)));
        }
        Ok((header, &frame[FRAME_HEADER_LEN..]))
    }

    /// Whether this frame marks the end of its output's stream.
    pub fn is_end_of_stream(&self) -> bool {
        self.flags & FLAG_END_OF_STREAM != 0
    }
}

/// Builds a complete frame (header + body) in a fresh buffer. Transports that loan shared
/// memory write the header and body in place instead; this is for tests and small messages.
pub fn encode_frame(header: &FrameHeader, body: &[u8]) -> Vec<u8> {
    let mut out = vec![0u8; FRAME_HEADER_LEN + body.len()];
    header.write(&mut out);
    out[FRAME_HEADER_LEN..].copy_from_slice(body);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_round_trips() {
        let h = FrameHeader { kind: 7, flags: FLAG_END_OF_STREAM, seq: 42, publish_time_ns: 1 << 40 };
        let frame = encode_frame(&h, b"abc");
        let (back, body) = FrameHeader::parse(&frame).unwrap();
        assert_eq!(back, h);
        assert_eq!(body, b"abc");
        assert!(back.is_end_of_stream());
    }

    #[test]
    fn short_frame_bad_magic_and_unknown_flags_are_errors() {
        assert!(matches!(FrameHeader::parse(&[0; 5]), Err(DecodeError::Truncated { .. })));
        let mut f = encode_frame(&FrameHeader { kind: 1, flags: 0, seq: 0, publish_time_ns: 0 }, &[]);
        f[0] = b'X';
        assert!(matches!(FrameHeader::parse(&f), Err(DecodeError::BadMagic { .. })));
        let f = encode_frame(&FrameHeader { kind: 1, flags: 0x10, seq: 0, publish_time_ns: 0 }, &[]);
        assert!(matches!(FrameHeader::parse(&f), Err(DecodeError::Invalid(_))));
    }
}
