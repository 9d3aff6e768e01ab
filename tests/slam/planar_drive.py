"""A ground-truth planar drive with its true cumulative wheel ticks, shared by the fusion tests."""

import math

import numpy as np

from slam.geometry import make_T
from slam.types import WheelTicks
from slam.wheel_odometry import WheelCalibration

T_BC = make_T(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]), [0.15, 0.0, 0.4])
INFO = np.diag([1 / 0.003**2] * 3 + [1 / 0.002**2] * 3)


def planar_drive(seconds: float = 8.0, rate: float = 100.0, turn_rad_s: float = 0.4):
    """Straight at 0.5 m/s from 0.5 s, a left arc at ``turn_rad_s`` from 4 s; (t, (x, y, phi) per
    sample, turn rate per sample, ticks) at ``rate``."""
    cal = WheelCalibration()
    n = int(seconds * rate)
    dt = 1.0 / rate
    t = np.arange(n + 1) * dt
    v = np.where(t > 0.5, 0.5, 0.0)
    w = np.where(t > 4.0, turn_rad_s, 0.0)
    x = y = phi = 0.0
    X = [(0.0, 0.0, 0.0)]
    b = cal.track_width_m
    L = R = 0.0
    ticks = [WheelTicks(0, 0, 0)]
    for i in range(n):
        h = phi + 0.5 * w[i] * dt
        x += v[i] * dt * math.cos(h)
        y += v[i] * dt * math.sin(h)
        phi += w[i] * dt
        X.append((x, y, phi))
        L += (v[i] - w[i] * b / 2) * dt / cal.metres_per_tick_left
        R += (v[i] + w[i] * b / 2) * dt / cal.metres_per_tick_right
        ticks.append(WheelTicks(int(round(t[i + 1] * 1e9)), int(round(L)), int(round(R))))
    return t, np.array(X), w, ticks
