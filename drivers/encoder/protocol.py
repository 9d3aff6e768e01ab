"""The encoder board's line protocol, version 1 (see firmware/PROTOCOL.md).

One line is decoded or encoded at a time, without state; ``parser.py`` cuts a
byte stream into lines and extends the 32-bit fields.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

from drivers import DriverError

PROTOCOL_VERSION = 1
MAX_LINE = 80  # bytes from '$' to '\n' inclusive
MAX_BODY_LINE = MAX_LINE - 2  # the line without "\r\n"
RATE_MIN_HZ = 1
RATE_MAX_HZ = 200
COMMANDS = ("PING", "RST", "RATE")
U32_MAX = 0xFFFFFFFF

# Status bits of a sample line.
STATUS_BOOT = 0x01
STATUS_COUNTS_RESET = 0x02
STATUS_TX_OVERFLOW = 0x04
STATUS_SAMPLE_OVERRUN = 0x08
STATUS_RATE_CHANGED = 0x10

# Error codes of an ERR reply.
ERR_CHECKSUM = 1
ERR_UNKNOWN_COMMAND = 2
ERR_RANGE = 3
ERR_MALFORMED = 4

_HEX = frozenset(b"0123456789ABCDEF")
_DEC = frozenset(b"0123456789")


class ErrorKind(str, Enum):
    """Why a line was rejected; the values are the names used in vectors.txt and the C enum."""

    NO_START = "no_start"
    TRUNCATED = "truncated"
    TOO_LONG = "too_long"
    BAD_CHAR = "bad_char"
    NON_HEX = "non_hex"
    BAD_WIDTH = "bad_width"
    BAD_CHECKSUM = "bad_checksum"
    UNKNOWN_TYPE = "unknown_type"
    FIELD_COUNT = "field_count"
    BAD_NUMBER = "bad_number"
    OUT_OF_ORDER = "out_of_order"  # stream level only: a sample's seq is behind the previous one


_HINTS = {
    ErrorKind.NO_START: "bytes outside a '$...' line; normal right after connecting, otherwise check the baud rate (115200 8N1)",
    ErrorKind.TRUNCATED: "the line was cut short (link dropped or bytes lost); the next line carries the cumulative counts",
    ErrorKind.TOO_LONG: f"no newline within {MAX_LINE} bytes; check the baud rate (115200 8N1) and that the device is a fusemap encoder board",
    ErrorKind.BAD_CHAR: "non-printable byte inside a line; check the baud rate and the cable (noise on the serial line)",
    ErrorKind.NON_HEX: "a hex field holds a character other than 0-9A-F; the board only sends upper-case hex, so the line was corrupted",
    ErrorKind.BAD_WIDTH: "a field has the wrong number of digits; the board firmware may speak another protocol version",
    ErrorKind.BAD_CHECKSUM: "CRC-16 mismatch, the line was corrupted on the link; if every line fails, check the baud rate",
    ErrorKind.UNKNOWN_TYPE: "line type not in protocol version 1; update the host driver or the board firmware so they match",
    ErrorKind.FIELD_COUNT: "wrong number of fields for the line type; the board firmware may speak another protocol version",
    ErrorKind.BAD_NUMBER: "a decimal field is empty, not 0-9, or too large for 32 bits",
    ErrorKind.OUT_OF_ORDER: "the sample was dropped; two boards on one link, or a bridge replaying old data?",
}


class ProtocolError(DriverError):
    """A line does not follow the encoder protocol; ``kind`` says which rule it broke."""

    def __init__(self, kind: ErrorKind, line: bytes, detail: str) -> None:
        self.kind = kind
        self.line = line
        self.detail = detail
        shown = line[:40] + (b"..." if len(line) > 40 else b"")
        super().__init__(f"{kind.value}: {detail} in line {shown!r}; {_HINTS[kind]}")


@dataclass(frozen=True)
class Sample:
    """One ``E`` line as sent: seq and time_us are 0..2^32-1, left and right are signed 32-bit."""

    seq: int
    time_us: int
    left: int
    right: int
    status: int = 0


@dataclass(frozen=True)
class Reply:
    """An ``OK`` or ``ERR`` line: value is the OK value or the ERR code."""

    ok: bool
    command: str
    value: int


@dataclass(frozen=True)
class Command:
    """A host command: PING, RST, or RATE with arg = rate in Hz."""

    name: str
    arg: int | None = None


Message = Sample | Reply | Command


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final XOR)."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def _frame(body: str) -> bytes:
    raw = body.encode("ascii")
    return b"$" + raw + b"*" + f"{crc16(raw):04X}".encode() + b"\r\n"


def _u32(value: int) -> int:
    return value & U32_MAX


def encode_sample(s: Sample) -> bytes:
    """The exact bytes the board sends for a sample (counts are taken modulo 2^32)."""
    return _frame(f"E,{_u32(s.seq):08X},{_u32(s.time_us):08X},{_u32(s.left):08X},{_u32(s.right):08X},{s.status & 0xFF:02X}")


def encode_reply(r: Reply) -> bytes:
    return _frame(f"{'OK' if r.ok else 'ERR'},{r.command},{r.value}")


def encode_command(c: Command) -> bytes:
    if c.name not in COMMANDS:
        raise ValueError(f"unknown command {c.name!r}; the board understands {', '.join(COMMANDS)}")
    if c.name == "RATE":
        if c.arg is None or not (RATE_MIN_HZ <= c.arg <= RATE_MAX_HZ):
            raise ValueError(f"RATE needs a rate of {RATE_MIN_HZ} to {RATE_MAX_HZ} Hz, got {c.arg}")
        return _frame(f"RATE,{c.arg}")
    return _frame(c.name)


def _hex_field(field: bytes, width: int, name: str, line: bytes) -> int:
    if not field or any(b not in _HEX for b in field):
        raise ProtocolError(ErrorKind.NON_HEX, line, f"field {name} {field!r} is not upper-case hex")
    if len(field) != width:
        raise ProtocolError(ErrorKind.BAD_WIDTH, line, f"field {name} has {len(field)} digits, needs {width}")
    return int(field, 16)


def _dec_field(field: bytes, name: str, line: bytes) -> int:
    if not field or len(field) > 10 or any(b not in _DEC for b in field) or int(field) > U32_MAX:
        raise ProtocolError(ErrorKind.BAD_NUMBER, line, f"field {name} {field!r} is not a 32-bit decimal number")
    return int(field)


def _signed32(value: int) -> int:
    return value - (1 << 32) if value & 0x80000000 else value


_FIELD_COUNTS = {b"E": 6, b"OK": 3, b"ERR": 3, b"PING": 1, b"RST": 1, b"RATE": 2}


def decode_line(line: bytes) -> Message:
    """Decode one line (without its '\\n'; one trailing '\\r' is allowed). Raises ProtocolError."""
    if line.endswith(b"\r"):
        line = line[:-1]
    if len(line) > MAX_BODY_LINE:
        raise ProtocolError(ErrorKind.TOO_LONG, line, f"{len(line)} bytes, at most {MAX_BODY_LINE} before \\r\\n")
    if not line.startswith(b"$"):
        raise ProtocolError(ErrorKind.NO_START, line, "does not start with '$'")
    if b"$" in line[1:]:
        raise ProtocolError(ErrorKind.TRUNCATED, line, "a new '$' starts before this line ended")
    bad = next((b for b in line if not 0x21 <= b <= 0x7E), None)
    if bad is not None:
        raise ProtocolError(ErrorKind.BAD_CHAR, line, f"byte 0x{bad:02X} is not printable ASCII")
    star = line.find(b"*")
    if star < 0:
        raise ProtocolError(ErrorKind.TRUNCATED, line, "no '*' before the checksum")
    body, crc_text = line[1:star], line[star + 1 :]
    if any(b not in _HEX for b in crc_text):
        raise ProtocolError(ErrorKind.NON_HEX, line, f"checksum {crc_text!r} is not upper-case hex")
    if len(crc_text) < 4:
        raise ProtocolError(ErrorKind.TRUNCATED, line, f"checksum has {len(crc_text)} of 4 digits")
    if len(crc_text) > 4:
        raise ProtocolError(ErrorKind.BAD_WIDTH, line, f"checksum has {len(crc_text)} digits, needs 4")
    expected = crc16(body)
    if int(crc_text, 16) != expected:
        raise ProtocolError(ErrorKind.BAD_CHECKSUM, line, f"checksum {crc_text.decode()} but the body gives {expected:04X}")
    fields = body.split(b",")
    kind = fields[0]
    if kind not in _FIELD_COUNTS:
        raise ProtocolError(ErrorKind.UNKNOWN_TYPE, line, f"line type {kind!r}")
    if len(fields) != _FIELD_COUNTS[kind]:
        raise ProtocolError(
            ErrorKind.FIELD_COUNT, line, f"{kind.decode()} line has {len(fields)} fields, needs {_FIELD_COUNTS[kind]}"
        )
    if kind == b"E":
        return Sample(
            seq=_hex_field(fields[1], 8, "seq", line),
            time_us=_hex_field(fields[2], 8, "time_us", line),
            left=_signed32(_hex_field(fields[3], 8, "left", line)),
            right=_signed32(_hex_field(fields[4], 8, "right", line)),
            status=_hex_field(fields[5], 2, "status", line),
        )
    if kind in (b"OK", b"ERR"):
        command = fields[1].decode("ascii")
        if command not in COMMANDS and command != "?":
            raise ProtocolError(ErrorKind.UNKNOWN_TYPE, line, f"reply to unknown command {command!r}")
        return Reply(ok=kind == b"OK", command=command, value=_dec_field(fields[2], "value", line))
    if kind == b"RATE":
        return Command("RATE", _dec_field(fields[1], "rate", line))
    return Command(kind.decode("ascii"))
