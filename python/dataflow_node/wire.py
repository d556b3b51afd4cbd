"""Frames: the 24-byte little-endian header every message travels in (docs/wire-format.md).

offset 0 magic b"DFW1", 4 kind u16, 6 flags u16 (bit 0 end of stream), 8 seq u64,
16 publish_time_ns u64, 24 body.
"""

from __future__ import annotations

import struct
import time
from dataclasses import dataclass

MAGIC = b"DFW1"
HEADER = struct.Struct("<4sHHQQ")
HEADER_LEN = HEADER.size  # 24
FLAG_END_OF_STREAM = 1


def now_ns() -> int:
    return time.time_ns()


@dataclass(frozen=True)
class Frame:
    input: str
    kind: int
    flags: int
    seq: int
    publish_time_ns: int
    body: bytes

    @property
    def end_of_stream(self) -> bool:
        return bool(self.flags & FLAG_END_OF_STREAM)


def encode_frame(kind: int, body: bytes, seq: int = 0, flags: int = 0, publish_time_ns: int | None = None) -> bytes:
    if not 0 <= kind < 1 << 16:
        raise ValueError(f"kind {kind} out of u16 range")
    t = now_ns() if publish_time_ns is None else publish_time_ns
    return HEADER.pack(MAGIC, kind, flags, seq, t) + bytes(body)


def decode_frame(data: bytes, input: str = "") -> Frame:
    if len(data) < HEADER_LEN:
        raise ValueError(f"truncated frame header: needed {HEADER_LEN} bytes, got {len(data)}")
    magic, kind, flags, seq, t = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ValueError(f"bad frame magic {magic!r}, expected {MAGIC!r}")
    if flags & ~FLAG_END_OF_STREAM:
        raise ValueError(f"unknown frame flags {flags:#06x}")
    return Frame(input=input, kind=kind, flags=flags, seq=seq, publish_time_ns=t, body=data[HEADER_LEN:])
