"""Device-to-host clock mapping for the encoder board.

Each sample carries the board's microsecond clock; the host notes when its line arrived. Arrival =
device time mapped to host time + a delay that is never negative (transmission, USB/WiFi, the OS),
so the mapping is the *lower envelope* of (device time, arrival - device time): per block of
samples take the one that arrived soonest, and fit a line (offset + drift) through those minima.
Late arrivals never pull the mapping; only the earliest ones in each block count.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True)
class ClockEstimate:
    offset_ns: float  # host_ns - device_ns at device time ref_us
    drift_ppm: float  # host clock gains this many ppm over the device clock
    ref_us: int
    points: int  # block minima used


class ClockMapper:
    """Maps device microseconds to host nanoseconds.

    block: samples per block (50 = 0.5 s at 100 Hz); blocks: how many block minima the fit keeps
    (60 blocks = the last 30 s, so a drifting crystal is followed). latency_ns: the least possible
    delay (a 48-byte line takes 4.2 ms at 115200 baud); it is subtracted so stamps say when the
    board sampled, not when the first possible byte could arrive.
    """

    def __init__(self, block: int = 50, blocks: int = 60, latency_ns: int = 0) -> None:
        if block < 1 or blocks < 2:
            raise ValueError(f"ClockMapper needs block >= 1 and blocks >= 2, got block={block} blocks={blocks}")
        self.block = block
        self.latency_ns = latency_ns
        self._minima: deque[tuple[int, int]] = deque(maxlen=blocks)  # (device_us, arrival_ns - device_ns)
        self._current: tuple[int, int] | None = None
        self._in_block = 0
        self._estimate: ClockEstimate | None = None

    def reset(self) -> None:
        """Forget everything: the board rebooted and its clock restarted."""
        self._minima.clear()
        self._current = None
        self._in_block = 0
        self._estimate = None

    def add(self, device_us: int, arrival_ns: int) -> None:
        delay = arrival_ns - device_us * 1000
        if self._current is None or delay < self._current[1]:
            self._current = (device_us, delay)
        self._in_block += 1
        if self._in_block >= self.block:
            self._minima.append(self._current)
            self._current = None
            self._in_block = 0
        self._estimate = None

    def estimate(self) -> ClockEstimate | None:
        if self._estimate is None:
            pts = list(self._minima) + ([self._current] if self._current is not None else [])
            if not pts:
                return None
            ref = pts[-1][0]
            if len(pts) < 2 or pts[-1][0] == pts[0][0]:
                self._estimate = ClockEstimate(float(min(d for _, d in pts)), 0.0, ref, len(pts))
            else:
                xs = [x - ref for x, _ in pts]
                ys = [y for _, y in pts]
                n = len(pts)
                mx, my = sum(xs) / n, sum(ys) / n
                sxx = sum((x - mx) ** 2 for x in xs)
                slope = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sxx  # ns per us
                # Put the line under every minimum: the envelope, not the mean, of the earliest arrivals.
                intercept = min(y - slope * x for x, y in zip(xs, ys))
                self._estimate = ClockEstimate(intercept, slope * 1000.0, ref, n)
        return self._estimate

    def to_host_ns(self, device_us: int) -> int:
        """Host time (ns) at which the board took the sample stamped device_us."""
        est = self.estimate()
        if est is None:
            raise ValueError("ClockMapper has no samples yet: call add() with the first sample before mapping")
        offset = est.offset_ns + est.drift_ppm / 1000.0 * (device_us - est.ref_us)
        return int(round(device_us * 1000 + offset)) - self.latency_ns
