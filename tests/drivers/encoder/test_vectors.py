"""The Python protocol code against the vectors the C tests also read."""

from __future__ import annotations

import pytest

from drivers.encoder.parser import DecodedSample, StreamParser
from drivers.encoder.protocol import (
    Command,
    ProtocolError,
    Reply,
    Sample,
    crc16,
    decode_line,
    encode_command,
    encode_reply,
    encode_sample,
)

from ._vectors import load_vectors

VECTORS = load_vectors()
VALID = [v for v in VECTORS if v.valid]
INVALID = [v for v in VECTORS if not v.valid]


def describe(msg: Sample | Reply | Command) -> str:
    """The DECODED column's text for a message."""
    if isinstance(msg, Sample):
        return f"E seq={msg.seq} time_us={msg.time_us} left={msg.left} right={msg.right} status={msg.status}"
    if isinstance(msg, Reply):
        return f"{'OK' if msg.ok else 'ERR'} command={msg.command} value={msg.value}"
    return msg.name + (f" rate={msg.arg}" if msg.arg is not None else "")


def encode(msg: Sample | Reply | Command) -> bytes:
    if isinstance(msg, Sample):
        return encode_sample(msg)
    if isinstance(msg, Reply):
        return encode_reply(msg)
    return encode_command(msg)


def test_vectors_cover_every_rule() -> None:
    assert len(VALID) >= 15 and len(INVALID) >= 30
    kinds = {v.expected for v in INVALID}
    assert kinds >= {
        "no_start", "truncated", "too_long", "bad_char", "non_hex", "bad_width",
        "bad_checksum", "unknown_type", "field_count", "bad_number",
    }


def test_crc16_check_value() -> None:
    assert crc16(b"123456789") == 0x29B1  # the CCITT-FALSE catalogue check value


@pytest.mark.parametrize("v", VALID, ids=lambda v: f"line{v.number}")
def test_valid_vector_decodes_and_reencodes_byte_exact(v) -> None:
    msg = decode_line(v.line)
    assert describe(msg) == v.expected
    assert encode(msg) == v.line + b"\r\n"


@pytest.mark.parametrize("v", INVALID, ids=lambda v: f"line{v.number}-{v.expected}")
def test_invalid_vector_gives_its_error(v) -> None:
    with pytest.raises(ProtocolError) as info:
        decode_line(v.line)
    assert info.value.kind.value == v.expected
    assert v.expected in str(info.value) and ";" in str(info.value)  # says what and how to fix


@pytest.mark.parametrize("v", VECTORS, ids=lambda v: f"line{v.number}")
def test_stream_parser_agrees_with_line_decoder(v) -> None:
    parser = StreamParser()
    out = parser.feed(v.line + b"\r\n")
    if v.valid:
        assert parser.stats.bad_lines == 0
        assert len(out) == 1
        msg = out[0].wire if isinstance(out[0], DecodedSample) else out[0]
        assert describe(msg) == v.expected
    else:
        assert parser.recent_errors[0].kind.value == v.expected
        # the only thing that may come out is a complete valid line embedded after a '$'
        assert all(isinstance(m, DecodedSample) for m in out)
