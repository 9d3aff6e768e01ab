"""Differential-drive base driven in tick space: encoder counts, slip and the ground-truth path.

At each encoder step the commanded wheel travel (from the motion profile and the *true* wheel
geometry) is turned into integer quadrature counts, carrying the fractional remainder (the
cumulative count is the rounded cumulative travel). The ground-truth base path is the
mid-point integration (``slam.wheel_odometry.planar_step``) of exactly those counts with the
true calibration, so dead-reckoning the counts with the true calibration reproduces it.
Wheel slip, when enabled, changes the real travel of each wheel relative to its counts, and
the ground truth follows the real travel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import numpy.typing as npt

from drivers.sim.config import CalibrationErrorConfig, RobotConfig, WheelNoiseConfig
from drivers.sim.motion import Profile
from slam.wheel_odometry import WheelCalibration, planar_step


def true_calibration(robot: RobotConfig) -> WheelCalibration:
    """The wheel geometry the simulated robot really has."""
    return WheelCalibration(
        ticks_per_rev=robot.ticks_per_rev,
        radius_left_m=robot.wheel_radius_left_m,
        radius_right_m=robot.wheel_radius_right_m,
        track_width_m=robot.track_width_m,
    )


def slip_noise_per_sqrt_m(slip: WheelNoiseConfig, speed_m_s: float) -> float:
    """Std of one wheel's travel error per sqrt(metre) that the slip model produces at a cruise speed.

    A Gauss-Markov fraction (std sigma, correlation time tau) integrated over a drive of D metres at
    speed v has variance sigma^2 * 2 tau * v * D for D >> v tau, so the figure is sigma * sqrt(2 tau v).
    This is what a calibration against a reference run would report as the residual noise.
    """
    if not slip.slip_enabled or slip.slip_sigma <= 0:
        return 1e-4  # tick quantisation only
    return max(1e-4, slip.slip_sigma * math.sqrt(2.0 * slip.slip_tau_s * max(speed_m_s, 1e-3)))


def nominal_calibration(
    robot: RobotConfig, errors: CalibrationErrorConfig, noise_per_sqrt_m: float | None = None
) -> WheelCalibration:
    """The calibration the user is given: the true one with the configured scale errors, and the
    wheel noise figure a calibration run would have measured (``noise_per_sqrt_m``; None keeps the default)."""
    cal = true_calibration(robot).with_errors(1.0 + errors.linear_error, 1.0 + errors.track_error)
    return cal if noise_per_sqrt_m is None else replace(cal, noise_per_sqrt_m=float(noise_per_sqrt_m))


@dataclass(frozen=True)
class DriveRecord:
    """The base's run at encoder rate.

    times_s: (N+1,) seconds from the start, step ``1 / encoder_rate_hz``.
    left_counts, right_counts: (N+1,) int64 cumulative counts (0 at the start).
    odom_xy_yaw: (N+1, 3) ground-truth planar pose of base_link in the odometry frame
    (the start pose is the origin; yaw unwrapped, radians).
    slip: (N, 2) the slip fractions (left, right) applied at each step.
    """

    times_s: npt.NDArray[np.float64]
    left_counts: npt.NDArray[np.int64]
    right_counts: npt.NDArray[np.int64]
    odom_xy_yaw: npt.NDArray[np.float64]
    slip: npt.NDArray[np.float64]


def _gauss_markov(rng: np.random.Generator, n: int, sigma: float, tau_s: float, dt: float) -> npt.NDArray[np.float64]:
    """(n, 2) first-order Gauss-Markov sequences with stationary std ``sigma``."""
    phi = math.exp(-dt / tau_s)
    q = sigma * math.sqrt(1.0 - phi * phi)
    w = rng.standard_normal((n, 2))
    out = np.empty((n, 2))
    e = rng.standard_normal(2) * sigma
    for k in range(n):
        e = phi * e + q * w[k]
        out[k] = e
    return out


def drive(
    profile: Profile,
    robot: RobotConfig,
    slip: WheelNoiseConfig,
    rng: np.random.Generator,
    duration_s: float | None = None,
) -> DriveRecord:
    """Encoder counts and ground-truth path of ``profile`` driven by the true geometry.

    The base follows the profile's path with a steering loop on its true pose (as an operator
    or a path follower would), so slip makes the counts disagree with the path instead of
    sending the robot into a wall.
    """
    cal = true_calibration(robot)
    dt = 1.0 / robot.encoder_rate_hz
    T = profile.duration_s if duration_s is None else min(duration_s, profile.duration_s)
    n = int(math.ceil(T * robot.encoder_rate_hz - 1e-9))
    times = np.arange(n + 1) * dt
    cmd = profile.evaluate(times)
    ds_ref, dth_ref = np.diff(cmd["s"]), np.diff(cmd["theta"])
    slipping = slip.slip_enabled and slip.slip_sigma > 0
    e = _gauss_markov(rng, n, slip.slip_sigma, slip.slip_tau_s, dt) if slipping else np.zeros((n, 2))
    b = cal.track_width_m
    mpt_l, mpt_r = cal.metres_per_tick_left, cal.metres_per_tick_right
    left = np.zeros(n + 1, dtype=np.int64)
    right = np.zeros(n + 1, dtype=np.int64)
    pose = np.zeros((n + 1, 3))
    x = y = phi = 0.0  # true pose
    xr = yr = phr = 0.0  # reference pose
    cum_l = cum_r = 0.0  # commanded cumulative wheel travel
    cl = cr = 0
    k_heading = 2.0 * dt  # heading error decays with a 0.5 s time constant
    k_lateral = 1.0  # 1/m^2: curvature command per metre of lateral error
    for k in range(n):
        ds, dth = float(ds_ref[k]), float(dth_ref[k])
        if slipping:
            e_heading = phi - phr
            e_lat = -math.sin(phr) * (x - xr) + math.cos(phr) * (y - yr)
            dth -= k_heading * e_heading + k_lateral * e_lat * ds
        xr, yr, phr = planar_step(xr, yr, phr, ds - 0.5 * float(dth_ref[k]) * b, ds + 0.5 * float(dth_ref[k]) * b, b)
        cum_l += ds - 0.5 * dth * b
        cum_r += ds + 0.5 * dth * b
        nl, nr = round(cum_l / mpt_l), round(cum_r / mpt_r)
        dl, dr = (nl - cl) * mpt_l, (nr - cr) * mpt_r
        cl, cr = nl, nr
        left[k + 1], right[k + 1] = cl, cr
        if slipping:
            dl *= 1.0 + float(e[k, 0])
            dr *= 1.0 + float(e[k, 1])
        x, y, phi = planar_step(x, y, phi, dl, dr, b)
        pose[k + 1] = (x, y, phi)
    return DriveRecord(times, left, right, pose, e)


def compose_planar(start_xy_yaw: tuple[float, float, float], odom_xy_yaw: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """World planar poses (N, 3) of base_link from poses in the odometry frame that starts at ``start``."""
    x0, y0, p0 = start_xy_yaw
    c, s = math.cos(p0), math.sin(p0)
    out = np.empty_like(odom_xy_yaw)
    out[:, 0] = x0 + c * odom_xy_yaw[:, 0] - s * odom_xy_yaw[:, 1]
    out[:, 1] = y0 + s * odom_xy_yaw[:, 0] + c * odom_xy_yaw[:, 1]
    out[:, 2] = p0 + odom_xy_yaw[:, 2]
    return out


def interpolate_planar(times_s: npt.NDArray[np.float64], xy_yaw: npt.NDArray[np.float64], at_s: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Planar poses at ``at_s``, linear in x, y and (unwrapped) yaw between neighbouring samples."""
    at = np.asarray(at_s, dtype=np.float64)
    return np.stack([np.interp(at, times_s, xy_yaw[:, k]) for k in range(3)], axis=-1)


def planar_to_matrices(xy_yaw: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(N, 4, 4) T_world_base from (N, 3) planar poses (base_link on the floor, z up)."""
    n = len(xy_yaw)
    T = np.tile(np.eye(4), (n, 1, 1))
    c, s = np.cos(xy_yaw[:, 2]), np.sin(xy_yaw[:, 2])
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    T[:, 0, 3], T[:, 1, 3] = xy_yaw[:, 0], xy_yaw[:, 1]
    return T
