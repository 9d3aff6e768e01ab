"""Offline wheel-odometry calibration by least squares.

Given a run's cumulative tick counts and a reference trajectory of base_link (ground truth,
a motion-capture log or a good SLAM run), find the left and right wheel radii and the track
width that make dead reckoning reproduce the reference's relative motions over short
windows. Windows, not the whole run, so that one heading error early on does not dominate:
each residual is the difference between the reference's and the odometry's motion over the
window, expressed in the base frame at the window's start (dx, dy, and dyaw scaled by the
track width so that all three are metres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
import numpy.typing as npt
from scipy.optimize import least_squares

from slam.types import InputError, PoseStamped, WheelTicks
from slam.wheel_odometry import WheelCalibration, planar_step


@dataclass(frozen=True)
class CalibrationResult:
    calibration: WheelCalibration
    rms_m: float  # residual RMS after the fit
    windows: int
    cost_before: float
    cost_after: float


def _planar(T: npt.NDArray[np.float64]) -> tuple[float, float, float]:
    return float(T[0, 3]), float(T[1, 3]), math.atan2(T[1, 0], T[0, 0])


def _relative(a: tuple[float, float, float], b: tuple[float, float, float]) -> npt.NDArray[np.float64]:
    """Motion from planar pose a to b in a's frame: (dx, dy, dyaw)."""
    c, s = math.cos(a[2]), math.sin(a[2])
    dx, dy = b[0] - a[0], b[1] - a[1]
    dyaw = (b[2] - a[2] + math.pi) % (2 * math.pi) - math.pi
    return np.array([c * dx + s * dy, -s * dx + c * dy, dyaw])


def calibrate_wheels(
    ticks: Sequence[WheelTicks],
    reference: Sequence[PoseStamped] | tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]],
    nominal: WheelCalibration,
    window_s: float = 2.0,
) -> CalibrationResult:
    """Least-squares radii and track width.

    ticks: cumulative counts in time order. reference: T_world_base poses, either PoseStamped
    or (stamps_ns (N,), poses (N, 4, 4)); interpolated (linearly in x, y, yaw) at the tick times.
    """
    if len(ticks) < 3:
        raise InputError("calibration needs at least three wheel tick samples spanning some motion")
    if isinstance(reference, tuple):
        ref_t, ref_T = np.asarray(reference[0], dtype=np.int64), np.asarray(reference[1], dtype=np.float64)
    else:
        ref_t = np.array([p.stamp_ns for p in reference], dtype=np.int64)
        ref_T = np.array([p.T_frame_child for p in reference], dtype=np.float64)
    if len(ref_t) < 2:
        raise InputError("calibration needs a reference trajectory with at least two poses")
    ref = np.array([_planar(T) for T in ref_T])
    ref[:, 2] = np.unwrap(ref[:, 2])
    t = np.array([k.stamp_ns for k in ticks], dtype=np.int64)
    inside = (t >= ref_t[0]) & (t <= ref_t[-1])
    if inside.sum() < 3:
        raise InputError("the wheel ticks and the reference trajectory do not overlap in time")
    t = t[inside]
    L = np.array([k.left for k, keep in zip(ticks, inside) if keep], dtype=np.float64)
    R = np.array([k.right for k, keep in zip(ticks, inside) if keep], dtype=np.float64)
    tr = (t - ref_t[0]).astype(np.float64)
    rt = (ref_t - ref_t[0]).astype(np.float64)
    refi = np.column_stack([np.interp(tr, rt, ref[:, i]) for i in range(3)])
    # window boundaries
    starts = [0]
    w_ns = window_s * 1e9
    for i in range(1, len(t)):
        if t[i] - t[starts[-1]] >= w_ns:
            starts.append(i)
    if len(starts) < 2:
        raise InputError(f"the run is shorter than one {window_s} s window; use a longer run or a shorter window")
    dL, dR = np.diff(L), np.diff(R)
    b0 = nominal.track_width_m
    targets = [_relative(tuple(refi[a]), tuple(refi[b])) for a, b in zip(starts[:-1], starts[1:])]

    def residuals(params: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        rl, rr, b = params
        ml, mr = 2 * math.pi * rl / nominal.ticks_per_rev, 2 * math.pi * rr / nominal.ticks_per_rev
        out = []
        for (a, e), tgt in zip(zip(starts[:-1], starts[1:]), targets):
            x = y = phi = 0.0
            for i in range(a, e):
                x, y, phi = planar_step(x, y, phi, dL[i] * ml, dR[i] * mr, b)
            out.extend([x - tgt[0], y - tgt[1], (phi - tgt[2]) * b0])
        return np.array(out)

    x0 = np.array([nominal.radius_left_m, nominal.radius_right_m, nominal.track_width_m])
    r0 = residuals(x0)
    sol = least_squares(residuals, x0, x_scale=x0, method="lm")
    cal = replace(nominal, radius_left_m=float(sol.x[0]), radius_right_m=float(sol.x[1]), track_width_m=float(sol.x[2]))
    return CalibrationResult(cal, float(np.sqrt(np.mean(sol.fun**2))), len(targets), float(0.5 * r0 @ r0), float(sol.cost))
