"""Dead reckoning of known arcs and spins, and the offline calibrator."""

import math

import numpy as np
import pytest

from slam.wheel_calibration import calibrate_wheels
from slam.wheel_odometry import WheelCalibration, dead_reckon, planar_to_se3
from slam.types import PoseStamped, WheelTicks

CAL = WheelCalibration()


def _ticks_for(v_left: np.ndarray, v_right: np.ndarray, dt: float, cal: WheelCalibration) -> list[WheelTicks]:
    """Cumulative counts of wheels moving at the given speeds (m/s) under calibration ``cal``."""
    L = np.concatenate([[0.0], np.cumsum(v_left * dt)]) / cal.metres_per_tick_left
    R = np.concatenate([[0.0], np.cumsum(v_right * dt)]) / cal.metres_per_tick_right
    return [WheelTicks(int(i * dt * 1e9), int(round(l)), int(round(r))) for i, (l, r) in enumerate(zip(L, R))]


def test_straight_line_ends_at_its_length():
    n = 500
    ticks = _ticks_for(np.full(n, 0.5), np.full(n, 0.5), 0.01, CAL)
    T = dead_reckon(CAL, ticks)[-1].T_frame_child
    assert T[0, 3] == pytest.approx(2.5, abs=1e-4)
    assert abs(T[1, 3]) < 1e-9


def test_quarter_arc_ends_where_geometry_says():
    # radius 1 m arc: v_c = 0.5 m/s, omega = 0.5 rad/s -> pi/2 after pi seconds
    b = CAL.track_width_m
    dt, n = 0.001, int(round(math.pi / 0.001))
    w = (math.pi / 2) / (n * dt)
    vl, vr = np.full(n, w * (1 - b / 2)), np.full(n, w * (1 + b / 2))
    T = dead_reckon(CAL, _ticks_for(vl, vr, dt, CAL))[-1].T_frame_child
    assert T[0, 3] == pytest.approx(1.0, abs=2e-3)
    assert T[1, 3] == pytest.approx(1.0, abs=2e-3)
    assert math.atan2(T[1, 0], T[0, 0]) == pytest.approx(math.pi / 2, abs=1e-3)


def test_spin_in_place_turns_without_moving():
    b = CAL.track_width_m
    n = 1000
    v = (2 * math.pi * b / 2) / (n * 0.01)  # one full turn
    T = dead_reckon(CAL, _ticks_for(np.full(n, -v), np.full(n, v), 0.01, CAL))[-1].T_frame_child
    assert np.linalg.norm(T[:2, 3]) < 1e-6
    assert T[0, 0] == pytest.approx(1.0, abs=1e-6)


def test_calibrator_recovers_a_known_miscalibration():
    true = CAL
    nominal = CAL.with_errors(1.002, 1.01)
    # a drive with straights, arcs and a spin, in true geometry
    dt = 0.01
    t = np.arange(0, 60, dt)
    v = 0.4 + 0.2 * np.sin(0.3 * t)
    w = 0.6 * np.sin(0.17 * t) + 0.3 * (np.sin(0.05 * t) > 0.6)
    b = true.track_width_m
    ticks = _ticks_for(v - w * b / 2, v + w * b / 2, dt, true)
    ref = [PoseStamped(p.stamp_ns, p.T_frame_child, frame_id="world", child_frame_id="base_link") for p in dead_reckon(true, ticks)]
    res = calibrate_wheels(ticks, ref, nominal, window_s=2.0)
    c = res.calibration
    assert c.radius_left_m == pytest.approx(true.radius_left_m, rel=2e-4)
    assert c.radius_right_m == pytest.approx(true.radius_right_m, rel=2e-4)
    assert c.track_width_m == pytest.approx(true.track_width_m, rel=1e-3)
    assert res.cost_after < res.cost_before


def test_calibration_yaml_round_trip(tmp_path):
    c = CAL.with_errors(1.001, 0.99)
    c.to_yaml(tmp_path / "w.yaml")
    assert WheelCalibration.from_yaml(tmp_path / "w.yaml") == c


def test_planar_to_se3_is_rigid():
    T = planar_to_se3(1.0, 2.0, 0.7)
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3))
