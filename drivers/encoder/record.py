"""Recording and watching an encoder stream: the work behind ``fusemap odom record`` / ``listen``."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TextIO

from drivers.encoder.source import EncoderSource
from slam.types import WheelTicks

# Same first three columns as the simulator's wheel.txt ("# stamp left right"), two more after them.
WHEEL_HEADER = "# stamp left right seq device_time_us\n"


def format_wheel_row(t: WheelTicks) -> str:
    """stamp in seconds (host clock, 9 decimals), cumulative left and right counts, seq, device time."""
    return f"{t.stamp_ns // 1_000_000_000}.{t.stamp_ns % 1_000_000_000:09d} {t.left} {t.right} {t.seq} {t.device_time_us}\n"


@dataclass
class StreamReport:
    samples: int = 0
    seconds: float = 0.0

    @property
    def rate_hz(self) -> float:
        return self.samples / self.seconds if self.seconds > 0 else 0.0


def stream(
    source: EncoderSource,
    seconds: float | None,
    on_tick: Callable[[WheelTicks], None],
    on_second: Callable[[StreamReport], None] | None = None,
    monotonic: Callable[[], float] = time.monotonic,
) -> StreamReport:
    """Poll the source for ``seconds`` (None: until interrupted), calling on_tick for every tick."""
    start = monotonic()
    report = StreamReport()
    next_report = start + 1.0
    try:
        while seconds is None or monotonic() - start < seconds:
            for t in source.poll(0.05):
                report.samples += 1
                on_tick(t)
            now = monotonic()
            report.seconds = now - start
            if on_second is not None and now >= next_report:
                on_second(report)
                next_report += 1.0
    except KeyboardInterrupt:
        report.seconds = monotonic() - start
    return report


def record(
    source: EncoderSource,
    out: Path,
    seconds: float | None,
    out_file: TextIO | None = None,
    on_second: Callable[[StreamReport], None] | None = None,
) -> StreamReport:
    """Write every tick to ``out`` (wheel.txt layout), flushing each second (then on_second)."""

    with out.open("w", encoding="ascii") as f:
        f.write(WHEEL_HEADER)

        def second(r: StreamReport) -> None:
            f.flush()
            if on_second is not None:
                on_second(r)

        return stream(source, seconds, lambda t: f.write(format_wheel_row(t)), second)
