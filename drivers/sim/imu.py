"""IMU model: gyroscope and accelerometer of a planar base, with bias, bias walk and white noise.

The IMU frame is rigidly mounted on base_link (``T_base_imu``, axes aligned by default); the
true rates and specific force are computed in base_link and rotated into the IMU axes, where
bias and noise are added.

* Gyro (rad/s): the true body rate is (0, 0, yaw rate). Each sample holds the ground-truth yaw
  change of the encoder interval that contains the sample time, divided by its length, so
  integrating noise-free gyro samples reproduces the ground-truth yaw.
* Accelerometer (m/s^2): specific force ``a - g`` of the IMU point, g = (0, 0, -9.80665) in the
  world: at rest it reads +9.80665 on z. The motion part comes from the commanded profile
  (tangential acceleration, centripetal ``v * w``, and the lever-arm terms of the mount).
* Errors: ``measured = true + bias + white``, bias = constant + random walk, white noise std =
  density * sqrt(rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from drivers.sim.camera import base_imu_transform
from drivers.sim.config import ImuNoiseConfig, RobotConfig
from drivers.sim.motion import Profile
from drivers.sim.robot import DriveRecord

GRAVITY_M_S2 = 9.80665


@dataclass(frozen=True)
class ImuRecord:
    """times_s (M,); gyro, accel (M, 3) measured; gyro_bias, accel_bias (M, 3) their true biases."""

    times_s: npt.NDArray[np.float64]
    gyro: npt.NDArray[np.float64]
    accel: npt.NDArray[np.float64]
    gyro_bias: npt.NDArray[np.float64]
    accel_bias: npt.NDArray[np.float64]


def _bias(rng: np.random.Generator, m: int, constant: tuple[float, float, float], walk: float, dt: float) -> npt.NDArray[np.float64]:
    steps = rng.standard_normal((m, 3)) * (walk * math.sqrt(dt))
    steps[0] = 0.0
    return np.asarray(constant, dtype=np.float64) + np.cumsum(steps, axis=0)


def simulate_imu(
    profile: Profile, record: DriveRecord, robot: RobotConfig, noise: ImuNoiseConfig, rng: np.random.Generator
) -> ImuRecord:
    """IMU samples at ``robot.imu_rate_hz`` over the drive's time span."""
    dt = 1.0 / robot.imu_rate_hz
    end = record.times_s[-1]
    m = int(math.floor(end * robot.imu_rate_hz + 1e-9)) + 1
    t = np.arange(m) * dt
    enc_dt = record.times_s[1] - record.times_s[0] if len(record.times_s) > 1 else 1.0
    yaw = record.odom_xy_yaw[:, 2]
    rates = np.diff(yaw) / enc_dt if len(yaw) > 1 else np.zeros(1)
    k = np.clip(np.floor(t / enc_dt + 1e-9).astype(np.int64), 0, len(rates) - 1)
    gyro_true = np.zeros((m, 3))
    gyro_true[:, 2] = rates[k]

    cmd = profile.evaluate(t)
    w, alpha = cmd["w"], cmd["alpha"]
    rx, ry, _ = robot.imu_xyz_m
    acc = np.zeros((m, 3))
    acc[:, 0] = cmd["a"] - alpha * ry - w * w * rx
    acc[:, 1] = cmd["v"] * w + alpha * rx - w * w * ry
    acc[:, 2] = GRAVITY_M_S2
    R_imu_base = base_imu_transform(robot)[:3, :3].T
    gyro_true = gyro_true @ R_imu_base.T
    acc = acc @ R_imu_base.T

    if noise.enabled:
        gb = _bias(rng, m, noise.gyro_bias_rad_s, noise.gyro_bias_walk_rad_s_sqrt_s, dt)
        ab = _bias(rng, m, noise.accel_bias_m_s2, noise.accel_bias_walk_m_s3_sqrt_s, dt)
        sg = noise.gyro_noise_density_rad_s_sqrt_hz * math.sqrt(robot.imu_rate_hz)
        sa = noise.accel_noise_density_m_s2_sqrt_hz * math.sqrt(robot.imu_rate_hz)
        gyro = gyro_true + gb + rng.standard_normal((m, 3)) * sg
        accel = acc + ab + rng.standard_normal((m, 3)) * sa
    else:
        gb = np.zeros((m, 3))
        ab = np.zeros((m, 3))
        gyro, accel = gyro_true, acc
    return ImuRecord(t, gyro, accel, gb, ab)
