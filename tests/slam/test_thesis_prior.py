"""The original method kept as a baseline: per-axis filters, fused pose forced every N frames."""

from __future__ import annotations

import math

import numpy as np

from slam.priors import ThesisPrior
from slam.types import TrackingResult, WheelTicks
from slam.wheel_odometry import WheelCalibration

CAL = WheelCalibration()
T_BC = np.array([[0, 0, 1, 0.15], [-1, 0, 0, 0], [0, -1, 0, 0.4], [0, 0, 0, 1]], dtype=np.float64)  # optical on base
FRAME_NS = 66_666_667
TICKS_PER_FRAME = 1061  # 2 pi 0.1 m / 20000 per tick -> 3.33 cm per frame at 0.5 m/s


def _drive(prior: ThesisPrior, n: int, vision) -> list[np.ndarray]:
    out = []
    for i in range(n):
        t = i * FRAME_NS
        prior.add_wheel_ticks(WheelTicks(t, i * TICKS_PER_FRAME, i * TICKS_PER_FRAME, seq=i))
        guess = prior.predict(t)
        status, T = vision(i, guess)
        out.append(prior.correct(TrackingResult(t, T, guess, 0.9 if status != "lost" else 0.0, 0.0, np.eye(6), status)))
    return out


def test_lost_vision_falls_back_on_the_wheels_on_the_start_plane():
    prior = ThesisPrior(CAL, T_BC, T_BC, force_every=2)
    poses = _drive(prior, 60, lambda i, g: ("first" if i == 0 else "lost", g))
    base = [T @ np.linalg.inv(T_BC) for T in poses]
    travel = 59 * TICKS_PER_FRAME * 2 * math.pi * CAL.radius_left_m / CAL.ticks_per_rev
    assert abs(base[-1][0, 3] - travel) < 1e-6 and abs(base[-1][1, 3]) < 1e-9
    assert all(abs(B[2, 3]) < 1e-12 and np.allclose(B[:3, 2], [0, 0, 1]) for B in base)  # height and level kept
    assert prior.stats()["tracking_lost_frames"] == 59


def test_tilted_drifting_vision_does_not_tilt_the_forced_pose():
    # vision reports a pose pitched 2 degrees and 5 cm high: the planar robot's forced pose stays level
    def vision(i, guess):
        if i == 0:
            return "first", guess
        T = guess.copy()
        c, s = math.cos(math.radians(2)), math.sin(math.radians(2))
        T[:3, :3] = T[:3, :3] @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
        T[2, 3] += 0.05
        return "ok", T

    poses = _drive(ThesisPrior(CAL, T_BC, T_BC, force_every=1), 20, vision)
    B = poses[-1] @ np.linalg.inv(T_BC)
    assert abs(B[2, 3]) < 1e-12 and np.allclose(B[:3, 2], [0, 0, 1])
    tilted = _drive(ThesisPrior(CAL, T_BC, T_BC, force_every=1, planar=False), 20, vision)
    assert (tilted[-1] @ np.linalg.inv(T_BC))[2, 3] > 0.04  # z from vision when not planar
