"""Depth-camera models of the simulator: intrinsics, range and depth-noise law per sensor.

Depth noise follows ``sigma(z) = a + b * (z - z0)^2`` (metres, z the depth along the optical
axis). The constants:

* ``kinect2`` (time of flight, 512x424): 2 mm at 1 m growing to 5 mm at 4 m, the 2-5 mm the
  original thesis measured over the central field (a = 1.9375 mm, b = 0.25 mm/m^2, z0 = 0.5 m).
* ``kinect1`` (structured light, 640x480): Nguyen, Izadi and Lovell's axial model
  (a = 1.2 mm, b = 1.9 mm/m^2, z0 = 0.4 m): 1.9 mm at 1 m, 5.5 mm at 2 m, 25 mm at 4 m.
* ``d435`` (active stereo, 640x480): stereo error ``z^2 * d / (f * B)`` with 0.08 px sub-pixel
  disparity error, f = 617.2 px and B = 0.0745 m, i.e. a = 0, b = 1.74 mm/m^2, z0 = 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from drivers.sim.config import CameraName, DepthNoiseConfig, RobotConfig, SimError
from slam.types import CameraIntrinsics


@dataclass(frozen=True)
class CameraModel:
    """One depth camera: registered colour + depth share these intrinsics."""

    name: str
    intrinsics: CameraIntrinsics
    min_range_m: float
    max_range_m: float
    sigma_a_m: float
    sigma_b_per_m: float
    sigma_z0_m: float

    def sigma_m(self, z_m: npt.ArrayLike) -> npt.NDArray[np.float64]:
        """Depth noise std (metres) at depth ``z_m``."""
        z = np.asarray(z_m, dtype=np.float64)
        return self.sigma_a_m + self.sigma_b_per_m * (z - self.sigma_z0_m) ** 2

    def scaled(self, factor: float) -> "CameraModel":
        """The same sensor delivering images resized by ``factor``."""
        if not (0.05 < factor <= 1.0):
            raise SimError(f"image scale must be in (0.05, 1], got {factor}; use 0.5 for half resolution")
        if factor == 1.0:
            return self
        return CameraModel(
            self.name, self.intrinsics.scaled(factor), self.min_range_m, self.max_range_m,
            self.sigma_a_m, self.sigma_b_per_m, self.sigma_z0_m,
        )

    def with_noise_override(self, cfg: DepthNoiseConfig) -> "CameraModel":
        """Apply the noise constants set explicitly in ``cfg`` (None keeps the camera's own)."""
        return CameraModel(
            self.name, self.intrinsics, self.min_range_m, self.max_range_m,
            self.sigma_a_m if cfg.sigma_a_m is None else cfg.sigma_a_m,
            self.sigma_b_per_m if cfg.sigma_b_per_m is None else cfg.sigma_b_per_m,
            self.sigma_z0_m if cfg.sigma_z0_m is None else cfg.sigma_z0_m,
        )

    @property
    def fov_deg(self) -> tuple[float, float]:
        """Horizontal and vertical field of view in degrees."""
        k = self.intrinsics
        return (
            math.degrees(2 * math.atan(0.5 * k.width / k.fx)),
            math.degrees(2 * math.atan(0.5 * k.height / k.fy)),
        )


CAMERAS: dict[str, CameraModel] = {
    "kinect2": CameraModel(
        "kinect2", CameraIntrinsics(512, 424, 364.97, 365.52, 257.19, 210.77), 0.5, 4.5, 0.0019375, 0.00025, 0.5
    ),
    "kinect1": CameraModel(
        "kinect1", CameraIntrinsics(640, 480, 517.306408, 516.469215, 318.643040, 255.313989), 0.5, 4.0, 0.0012, 0.0019, 0.4
    ),
    "d435": CameraModel(
        "d435", CameraIntrinsics(640, 480, 617.201, 617.362, 324.637, 242.462), 0.3, 6.0, 0.0, 0.00174, 0.0
    ),
}


def camera_model(name: CameraName | str) -> CameraModel:
    try:
        return CAMERAS[name]
    except KeyError:
        raise SimError(f"unknown camera {name!r}; choose one of {', '.join(CAMERAS)}") from None


def base_camera_transform(robot: RobotConfig) -> npt.NDArray[np.float64]:
    """``T_base_camera``: the optical frame (z forward, x right, y down) on base_link (x forward, z up)."""
    # Optical axes expressed in base_link: x_c = -y_b, y_c = -z_b, z_c = +x_b.
    R_level = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    p = math.radians(robot.camera_pitch_down_deg)
    # Pitching the camera down is a positive rotation about base_link's y axis.
    R_pitch = np.array([[math.cos(p), 0.0, math.sin(p)], [0.0, 1.0, 0.0], [-math.sin(p), 0.0, math.cos(p)]])
    T = np.eye(4)
    T[:3, :3] = R_pitch @ R_level
    T[:3, 3] = robot.camera_xyz_m
    return T


def base_imu_transform(robot: RobotConfig) -> npt.NDArray[np.float64]:
    """``T_base_imu``: the IMU at ``robot.imu_xyz_m`` with axes rotated by ``robot.imu_rpy_deg``
    (extrinsic x-y-z roll, pitch, yaw; zeros = aligned with base_link)."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", robot.imu_rpy_deg, degrees=True).as_matrix()
    T[:3, 3] = robot.imu_xyz_m
    return T
