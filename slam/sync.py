"""Time synchronisation of wheel ticks, IMU samples and external poses with camera frames.

Sensors arrive on their own clocks and threads, sometimes out of order. Each stream
goes into a :class:`TimeBuffer`, a list kept sorted by ``stamp_ns`` (an out-of-order
sample is inserted at its place, a duplicate stamp replaces the older entry) and
bounded both in age and in count, so memory stays constant on an endless run.

What the fusion filter asks of the buffers:

* wheel travel between two instants, split at the tick samples, with the cumulative
  counts linearly interpolated to the end points (so a frame between two tick
  samples gets the travel up to its own time stamp);
* the gyro rotation and the mean specific force over an interval (trapezoidal
  integration, samples interpolated at the end points);
* the external poses inside an interval.

Late data (older than the filter's time) is detected here (:meth:`SensorSync.is_late`)
and handled by the filter's owner, see :class:`slam.priors.FusedPrior`.
"""

from __future__ import annotations

import bisect
from dataclasses import dataclass
from typing import Generic, Iterator, TypeVar

import numpy as np
import numpy.typing as npt

from slam.types import ImuSample, InputError, PoseStamped, WheelTicks

T = TypeVar("T", WheelTicks, ImuSample, PoseStamped)


class TimeBuffer(Generic[T]):
    """Samples sorted by ``stamp_ns``; keeps at most ``maxlen`` and none older than ``max_age_ns`` behind the newest."""

    def __init__(self, max_age_ns: int = 10_000_000_000, maxlen: int = 20000) -> None:
        if max_age_ns <= 0 or maxlen < 2:
            raise InputError("a time buffer needs a positive max_age_ns and room for at least two samples")
        self.max_age_ns = int(max_age_ns)
        self.maxlen = int(maxlen)
        self._stamps: list[int] = []
        self._items: list[T] = []

    def __len__(self) -> int:
        return len(self._items)

    def __iter__(self) -> Iterator[T]:
        return iter(list(self._items))

    @property
    def stamps(self) -> list[int]:
        return list(self._stamps)

    @property
    def newest_ns(self) -> int | None:
        return self._stamps[-1] if self._stamps else None

    @property
    def oldest_ns(self) -> int | None:
        return self._stamps[0] if self._stamps else None

    def add(self, item: T) -> None:
        """Insert at the item's time position; a sample with an existing stamp replaces the old one."""
        t = int(item.stamp_ns)
        i = bisect.bisect_left(self._stamps, t)
        if i < len(self._stamps) and self._stamps[i] == t:
            self._items[i] = item
        else:
            self._stamps.insert(i, t)
            self._items.insert(i, item)
        self._trim()

    def _trim(self) -> None:
        cutoff = self._stamps[-1] - self.max_age_ns
        drop = bisect.bisect_left(self._stamps, cutoff)
        drop = max(drop, len(self._stamps) - self.maxlen)
        if drop > 0:
            del self._stamps[:drop]
            del self._items[:drop]

    def between(self, t0_ns: int, t1_ns: int) -> list[T]:
        """Samples with t0 < stamp <= t1."""
        i = bisect.bisect_right(self._stamps, t0_ns)
        j = bisect.bisect_right(self._stamps, t1_ns)
        return self._items[i:j]

    def bracket(self, t_ns: int) -> tuple[T | None, T | None]:
        """The newest sample at or before t and the oldest after t."""
        j = bisect.bisect_right(self._stamps, t_ns)
        before = self._items[j - 1] if j > 0 else None
        after = self._items[j] if j < len(self._items) else None
        return before, after


@dataclass(frozen=True)
class WheelStep:
    """Wheel travel in encoder ticks over (t0, t1]; fractional where an end point was interpolated."""

    t0_ns: int
    t1_ns: int
    left_ticks: float
    right_ticks: float


def _lerp(t: int, t0: int, t1: int, a: npt.ArrayLike, b: npt.ArrayLike) -> npt.NDArray[np.float64]:
    if t1 == t0:
        return np.asarray(b, dtype=np.float64)
    w = (t - t0) / (t1 - t0)
    return (1.0 - w) * np.asarray(a, dtype=np.float64) + w * np.asarray(b, dtype=np.float64)


class WheelBuffer(TimeBuffer[WheelTicks]):
    def counts_at(self, t_ns: int) -> npt.NDArray[np.float64] | None:
        """Cumulative (left, right) counts at t, interpolated; None outside the buffered span."""
        before, after = self.bracket(t_ns)
        if before is None:
            return None
        if before.stamp_ns == t_ns or after is None:
            return None if before.stamp_ns != t_ns else np.array([before.left, before.right], dtype=np.float64)
        return _lerp(t_ns, before.stamp_ns, after.stamp_ns, (before.left, before.right), (after.left, after.right))

    def covers(self, t_ns: int) -> bool:
        return self.counts_at(t_ns) is not None

    def steps(self, t0_ns: int, t1_ns: int) -> list[WheelStep]:
        """Travel over (t0, t1] split at tick samples; [] if the buffer does not cover both ends."""
        c0 = self.counts_at(t0_ns)
        c1 = self.counts_at(t1_ns)
        if c0 is None or c1 is None or t1_ns <= t0_ns:
            return []
        out: list[WheelStep] = []
        t_prev, c_prev = t0_ns, c0
        for s in self.between(t0_ns, t1_ns):
            if s.stamp_ns >= t1_ns:
                break
            c = np.array([s.left, s.right], dtype=np.float64)
            out.append(WheelStep(t_prev, s.stamp_ns, float(c[0] - c_prev[0]), float(c[1] - c_prev[1])))
            t_prev, c_prev = s.stamp_ns, c
        out.append(WheelStep(t_prev, t1_ns, float(c1[0] - c_prev[0]), float(c1[1] - c_prev[1])))
        return out


class ImuBuffer(TimeBuffer[ImuSample]):
    def _series(self, t0_ns: int, t1_ns: int, field: str) -> tuple[np.ndarray, np.ndarray] | None:
        """Times (s, relative to t0) and values of ``field`` over [t0, t1], interpolated at the ends."""
        if len(self._items) < 2 or self._stamps[0] > t0_ns or self._stamps[-1] < t1_ns:
            return None
        i = bisect.bisect_right(self._stamps, t0_ns) - 1
        j = bisect.bisect_left(self._stamps, t1_ns)
        sel = [s for s in self._items[i : j + 1] if getattr(s, field) is not None]
        if len(sel) < 2 or sel[0].stamp_ns > t0_ns or sel[-1].stamp_ns < t1_ns:
            return None
        ts = np.array([s.stamp_ns for s in sel], dtype=np.int64)
        vs = np.array([getattr(s, field) for s in sel], dtype=np.float64)
        v0 = _lerp(t0_ns, int(ts[0]), int(ts[1]), vs[0], vs[1]) if len(ts) > 1 else vs[0]
        v1 = _lerp(t1_ns, int(ts[-2]), int(ts[-1]), vs[-2], vs[-1]) if len(ts) > 1 else vs[-1]
        inner = (ts > t0_ns) & (ts < t1_ns)
        t = np.concatenate([[t0_ns], ts[inner], [t1_ns]]).astype(np.float64)
        v = np.vstack([v0, vs[inner], v1])
        return (t - t0_ns) * 1e-9, v

    def gyro_integral(self, t0_ns: int, t1_ns: int) -> npt.NDArray[np.float64] | None:
        """Integral of the gyro rate over [t0, t1] (rad, IMU frame, small-angle), or None without coverage."""
        s = self._series(t0_ns, t1_ns, "gyro")
        if s is None:
            return None
        t, v = s
        return np.trapezoid(v, t, axis=0) if hasattr(np, "trapezoid") else np.trapz(v, t, axis=0)

    def mean_accel(self, t0_ns: int, t1_ns: int) -> tuple[npt.NDArray[np.float64], float] | None:
        """Mean specific force (m/s^2, IMU frame) over [t0, t1] and its sample spread (std of the norm)."""
        items = [s.accel for s in self.between(t0_ns, t1_ns) if s.accel is not None]
        if not items:
            before, _ = self.bracket(t1_ns)
            if before is None or before.accel is None or t1_ns - before.stamp_ns > 50_000_000:
                return None
            items = [before.accel]
        a = np.array(items, dtype=np.float64)
        return a.mean(axis=0), float(np.linalg.norm(a, axis=1).std())


class SensorSync:
    """The three input streams of the fusion filter and the filter's time watermark."""

    def __init__(self, max_age_ns: int = 10_000_000_000) -> None:
        self.wheels = WheelBuffer(max_age_ns, maxlen=20000)
        self.imu = ImuBuffer(max_age_ns, maxlen=40000)
        self.poses: TimeBuffer[PoseStamped] = TimeBuffer(max_age_ns, maxlen=2000)
        self.filter_time_ns: int | None = None
        self.late_count = 0

    def is_late(self, stamp_ns: int) -> bool:
        """True when a sample is older than what the filter has already processed."""
        return self.filter_time_ns is not None and stamp_ns < self.filter_time_ns

    def add_wheel_ticks(self, ticks: WheelTicks) -> bool:
        late = self.is_late(ticks.stamp_ns)
        self.wheels.add(ticks)
        self.late_count += late
        return late

    def add_imu(self, sample: ImuSample) -> bool:
        late = self.is_late(sample.stamp_ns)
        self.imu.add(sample)
        self.late_count += late
        return late

    def add_pose(self, pose: PoseStamped) -> bool:
        late = self.is_late(pose.stamp_ns)
        self.poses.add(pose)
        self.late_count += late
        return late
