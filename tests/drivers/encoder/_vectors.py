"""Reader of the shared protocol vectors (firmware/protocol/vectors.txt)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

VECTORS = Path(__file__).resolve().parents[3] / "firmware" / "protocol" / "vectors.txt"


@dataclass(frozen=True)
class Vector:
    number: int  # line number in vectors.txt
    valid: bool
    line: bytes  # without "\r\n"
    expected: str  # DECODED text for valid vectors, error name for invalid ones


def unescape(text: str) -> bytes:
    out = bytearray()
    i = 0
    while i < len(text):
        c = text[i]
        if c == "\\" and text[i + 1] == "\\":
            out.append(0x5C)
            i += 2
        elif c == "\\" and text[i + 1] == "x":
            out.append(int(text[i + 2 : i + 4], 16))
            i += 4
        else:
            out.append(ord(c))
            i += 1
    return bytes(out)


def load_vectors() -> list[Vector]:
    vectors = []
    for number, raw in enumerate(VECTORS.read_text(encoding="ascii").splitlines(), start=1):
        if not raw or raw.startswith("#"):
            continue
        kind, line, expected = raw.split("\t")
        assert kind in ("valid", "invalid"), f"vectors.txt:{number}: first column must be valid or invalid"
        vectors.append(Vector(number, kind == "valid", unescape(line), expected))
    return vectors
