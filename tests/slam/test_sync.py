"""Time buffers: ordering, interpolation to frame time, bounded memory."""

import numpy as np
import pytest

from slam.sync import ImuBuffer, SensorSync, TimeBuffer, WheelBuffer
from slam.types import ImuSample, PoseStamped, WheelTicks


def test_out_of_order_samples_are_placed_in_time_order():
    buf: TimeBuffer[PoseStamped] = TimeBuffer()
    for t in (30, 10, 20, 50, 40):
        T = np.eye(4)
        T[0, 3] = t
        buf.add(PoseStamped(t, T))
    assert buf.stamps == [10, 20, 30, 40, 50]
    assert [p.T_frame_child[0, 3] for p in buf] == [10, 20, 30, 40, 50]
    assert [p.stamp_ns for p in buf.between(15, 40)] == [20, 30, 40]


def test_duplicate_stamp_replaces_the_older_sample():
    buf: TimeBuffer[WheelTicks] = TimeBuffer()
    buf.add(WheelTicks(5, 1, 1))
    buf.add(WheelTicks(5, 2, 2))
    assert len(buf) == 1 and next(iter(buf)).left == 2


def test_memory_is_bounded_by_age_and_count():
    buf: TimeBuffer[WheelTicks] = TimeBuffer(max_age_ns=1000, maxlen=50)
    for t in range(0, 100_000, 10):
        buf.add(WheelTicks(t, t, t))
    assert len(buf) <= 50
    assert buf.newest_ns - buf.oldest_ns <= 1000


def test_wheel_counts_are_interpolated_to_frame_time():
    w = WheelBuffer()
    w.add(WheelTicks(0, 0, 0))
    w.add(WheelTicks(100, 100, 300))
    w.add(WheelTicks(200, 200, 600))
    assert np.allclose(w.counts_at(150), [150, 450])
    steps = w.steps(50, 150)
    assert [(s.t0_ns, s.t1_ns) for s in steps] == [(50, 100), (100, 150)]
    assert sum(s.left_ticks for s in steps) == pytest.approx(100)
    assert sum(s.right_ticks for s in steps) == pytest.approx(300)
    assert w.steps(150, 250) == []  # not covered yet


def test_gyro_integral_of_constant_rate():
    imu = ImuBuffer()
    for i in range(11):
        imu.add(ImuSample(i * 10_000_000, gyro=np.array([0.0, 0.0, 0.5]), accel=np.array([0, 0, 9.8])))
    g = imu.gyro_integral(5_000_000, 95_000_000)
    assert g[2] == pytest.approx(0.5 * 0.09)
    assert imu.gyro_integral(0, 200_000_000) is None


def test_late_samples_are_flagged():
    s = SensorSync()
    s.filter_time_ns = 1000
    assert s.add_wheel_ticks(WheelTicks(500, 0, 0))
    assert not s.add_wheel_ticks(WheelTicks(1500, 0, 0))
    assert s.late_count == 1
