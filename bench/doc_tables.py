"""Tables the benches keep current in the README and docs/, between a begin and an end marker."""

from __future__ import annotations

from pathlib import Path


def write_between_markers(doc: Path, begin: str, end: str, lines: list[str]) -> None:
    """Replace what lies between ``begin`` and ``end`` in ``doc`` with ``lines``."""
    text = doc.read_text()
    if begin not in text or end not in text:
        raise SystemExit(f"{doc.name} has no table markers ({begin!r} ... {end!r}); add them where the table goes")
    head, rest = text.split(begin, 1)
    _, tail = rest.split(end, 1)
    doc.write_text(head + begin + "\n" + "\n".join(lines) + "\n" + end + tail)
