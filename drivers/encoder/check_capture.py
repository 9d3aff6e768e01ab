"""Decode a captured encoder byte stream and say whether it is clean.

``python -m drivers.encoder.check_capture FILE`` prints the parser's counts and exits 1 when the
capture has bad lines, sequence gaps or no samples (used by firmware/qemu_check.sh).
"""

from __future__ import annotations

import sys
from pathlib import Path

from drivers.encoder.parser import DecodedSample, ParserStats, StreamParser


def check_capture(data: bytes) -> tuple[ParserStats, list[DecodedSample]]:
    parser = StreamParser()
    samples = [m for m in parser.feed(data) if isinstance(m, DecodedSample)]
    return parser.stats, samples


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m drivers.encoder.check_capture FILE", file=sys.stderr)
        return 2
    data = Path(argv[0]).read_bytes()
    # A capture cut by a timeout may end inside a line: only complete lines count.
    data = data[: data.rfind(b"\n") + 1]
    stats, samples = check_capture(data)
    print(f"decoded: {stats.summary()}")
    if samples:
        first, last = samples[0], samples[-1]
        span_s = (last.time_us - first.time_us) / 1e6
        print(
            f"seq {first.seq}..{last.seq}, device time {span_s:.2f} s, "
            f"left {first.left}..{last.left}, right {first.right}..{last.right}"
        )
    clean = bool(samples) and stats.bad_lines == 0 and stats.seq_gaps == 0
    if not clean:
        print(f"capture is not clean: {stats.last_error or 'no samples'}", file=sys.stderr)
    return 0 if clean else 1


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
