"""The driven simulated rig: commands move the true base, the ticks follow, the dead-man stops it."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from drivers.sim.config import SimError
from drivers.sim.teleop import DrivenRig
from slam.types import ImuSample, RgbdFrame, WheelTicks
from slam.wheel_odometry import dead_reckon


class _Consumer:
    """Iterates a rig's events on a thread, as a session would."""

    def __init__(self, rig: DrivenRig) -> None:
        self.rig, self.events = rig, []
        self._thread = threading.Thread(target=lambda: self.events.extend(rig.events()), daemon=True)
        self._thread.start()

    def stop(self) -> list:
        self.rig.close()
        self._thread.join(timeout=10)
        return list(self.events)


def _hold(rig: DrivenRig, v: float, w: float, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        rig.command(v, w)
        time.sleep(0.1)


def _xy(T: np.ndarray) -> np.ndarray:
    return T[:2, 3].copy()


def _yaw(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


def test_forward_command_moves_the_base_at_the_commanded_speed_and_the_ticks_follow():
    rig = DrivenRig("lab", seed=1, scale=0.2, fps=5)
    start = rig.pose()
    c = _Consumer(rig)
    _hold(rig, 0.4, 0.0, 2.5)
    time.sleep(2.0)  # dead-man: the robot stops by itself
    events = c.stop()
    ticks = [e for e in events if isinstance(e, WheelTicks)]
    assert [e.stamp_ns for e in events] == sorted(e.stamp_ns for e in events)
    # one second of cruise, read from the true path at tick stamps: v * 1 s
    stamps = np.array([t.stamp_ns for t in ticks])
    xy = np.array([_xy(rig.pose(int(s))) for s in stamps])
    step = np.linalg.norm(np.diff(xy, axis=0), axis=1)
    moving = np.nonzero(step > 1e-5)[0]
    i0 = moving[0] + 100  # 1 s after the start of motion the ramp (0.8 s at 0.5 m/s^2) is over
    one_second = np.linalg.norm(xy[i0 + 100] - xy[i0])
    assert one_second == pytest.approx(0.4, rel=0.03)
    # along the start heading, no turn
    heading = np.array([np.cos(_yaw(start)), np.sin(_yaw(start))])
    travel = _xy(rig.pose()) - _xy(start)
    assert np.dot(travel, heading) > 0.8 and abs(heading[0] * travel[1] - heading[1] * travel[0]) < 0.02
    assert abs(_yaw(rig.pose()) - _yaw(start)) < 0.01
    # the ticks, dead-reckoned with the nominal calibration, give that motion
    odo = dead_reckon(rig.rig().calibration, ticks)[-1].T_frame_child
    assert np.linalg.norm(odo[:2, 3]) == pytest.approx(np.linalg.norm(travel), rel=0.01)
    # IMU at twice the tick rate; frames at the configured size
    imu = [e for e in events if isinstance(e, ImuSample)]
    frames = [e for e in events if isinstance(e, RgbdFrame)]
    assert len(imu) == pytest.approx(2 * len(ticks), abs=3)
    assert frames and frames[0].colour.shape == (rig.intrinsics.height, rig.intrinsics.width, 3)
    assert frames[0].depth_scale == rig.depth_scale and (frames[0].depth > 0).mean() > 0.5


def test_no_command_no_motion():
    rig = DrivenRig("lab", seed=2, scale=0.2, fps=5)
    start = rig.pose()
    c = _Consumer(rig)
    time.sleep(1.5)
    events = c.stop()
    ticks = [e for e in events if isinstance(e, WheelTicks)]
    assert len(ticks) > 50
    assert {(t.left, t.right) for t in ticks} == {(0, 0)}
    assert np.array_equal(rig.pose(), start)
    gyro = np.array([e.gyro for e in events if isinstance(e, ImuSample)])
    assert abs(gyro[:, 2].mean() - rig.config.noise.imu.gyro_bias_rad_s[2]) < 5e-4  # only the bias at rest


def test_a_command_older_than_half_a_second_stops_the_robot():
    rig = DrivenRig("lab", seed=3, scale=0.2, fps=5)
    c = _Consumer(rig)
    time.sleep(0.3)
    rig.command(0.6, 0.5)  # once, then silence
    time.sleep(2.5)
    still_from = rig.pose()
    time.sleep(1.0)
    c.stop()
    assert np.array_equal(rig.pose(), still_from)
    assert rig.velocity() == (0.0, 0.0)
    # it did move, but no further than 0.5 s of command plus braking allow
    moved = np.linalg.norm(_xy(still_from) - _xy(DrivenRig("lab").pose()))
    assert 0.01 < moved < 0.6 * (0.5 + 0.2) + 0.6**2 / 2


def test_commands_are_clamped_and_bad_ones_refused():
    rig = DrivenRig("lab", max_linear_m_s=0.5, max_angular_rad_s=1.0)
    assert rig.command(3.0, -7.0) == (0.5, -1.0)
    with pytest.raises(SimError, match="finite"):
        rig.command(float("nan"), 0.0)
    with pytest.raises(SimError, match="positive"):
        DrivenRig("lab", max_linear_m_s=0.0)
    r = rig.rig()
    assert r.has_wheels and r.T_base_camera.shape == (4, 4)


def test_the_robot_stops_at_a_wall_instead_of_passing_through():
    # in the corridor, the start faces the near end wall about 1.15 m ahead
    rig = DrivenRig("corridor", seed=4, scale=0.2, fps=5)
    start = rig.pose()
    c = _Consumer(rig)
    _hold(rig, 0.6, 0.0, 4.0)
    c.stop()
    end = rig.pose()
    forwards = np.array([np.cos(_yaw(start)), np.sin(_yaw(start))])
    moved = float(np.dot(_xy(end) - _xy(start), forwards))
    wall_x = rig.world.bounds_m[0][0]
    assert moved > 0.3  # it did drive
    assert end[0, 3] - wall_x > 0.2  # and stopped short of the end wall
    assert rig.velocity()[0] == 0.0
