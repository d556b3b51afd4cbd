"""Frame encoding of the Python node library, checked against the Rust layout."""

import struct

import pytest

from dataflow_node.wire import FLAG_END_OF_STREAM, HEADER_LEN, decode_frame, encode_frame


def test_header_layout_matches_the_rust_frame():
    f = encode_frame(900, b'{"value":1}', seq=7, publish_time_ns=123456789)
    assert HEADER_LEN == 24
    assert f[:4] == b"DFW1"
    assert struct.unpack_from("<HHQQ", f, 4) == (900, 0, 7, 123456789)
    back = decode_frame(f, input="in")
    assert (back.kind, back.seq, back.publish_time_ns, back.body, back.input) == (900, 7, 123456789, b'{"value":1}', "in")
    assert not back.end_of_stream
    assert decode_frame(encode_frame(900, b"", flags=FLAG_END_OF_STREAM)).end_of_stream


@pytest.mark.parametrize("data, message", [
    (b"DFW1", "truncated"),
    (b"XXXX" + bytes(20), "bad frame magic"),
    (b"DFW1" + struct.pack("<HHQQ", 1, 0x10, 0, 0), "unknown frame flags"),
])
def test_bad_frames_are_errors(data, message):
    with pytest.raises(ValueError, match=message):
        decode_frame(data)


def test_kind_out_of_range():
    with pytest.raises(ValueError):
        encode_frame(70000, b"")
