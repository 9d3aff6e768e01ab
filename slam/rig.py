"""The sensors around the camera, as a source describes them: wheels, mounts, the IMU's axes.

A source provides one ``Rig`` (``source.rig()``); the run factory (``app.runs``) reads it to
choose the motion prior. A hand-held camera is a rig without wheels.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from slam.types import InputError
from slam.wheel_odometry import WheelCalibration


def _eye() -> npt.NDArray[np.float64]:
    return np.eye(4)


@dataclass(frozen=True)
class Rig:
    """What a user of the robot knows: nominal wheel calibration and sensor mounts.

    ``calibration``: the wheels' nominal calibration, ``None`` for a camera without wheel odometry.
    ``T_base_camera`` / ``T_base_imu``: (4, 4) mounts on the robot's base (REP-105 ``base_link``).
    ``R_camera_imu``: (3, 3) the accelerometer's axes in the camera's optical frame, for a
    hand-held camera with a built-in accelerometer (TUM's Kinect v1); ``None`` when unknown.
    """

    calibration: WheelCalibration | None = None
    T_base_camera: npt.NDArray[np.float64] = field(default_factory=_eye)
    T_base_imu: npt.NDArray[np.float64] = field(default_factory=_eye)
    R_camera_imu: npt.NDArray[np.float64] | None = None

    @property
    def has_wheels(self) -> bool:
        return self.calibration is not None

    @classmethod
    def from_yaml(cls, path: str | Path) -> "Rig":
        """A ``calibration.yaml`` (the simulator's layout): a ``wheel`` section and the mounts."""
        import yaml

        try:
            d = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as e:
            raise InputError(f"cannot read the rig description {path}: {e}") from e
        if not isinstance(d, dict):
            raise InputError(f"{path} must hold a mapping (wheel:, T_base_camera:, T_base_imu:)")
        return cls(
            WheelCalibration.from_yaml(path) if "wheel" in d else None,
            _matrix(d.get("T_base_camera"), path, "T_base_camera"),
            _matrix(d.get("T_base_imu"), path, "T_base_imu"),
        )


HANDHELD = Rig()


def _matrix(value: object, path: str | Path, name: str) -> npt.NDArray[np.float64]:
    if value is None:
        return np.eye(4)
    try:
        T = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{path}: {name} must be a 4x4 matrix of numbers") from None
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"{path}: {name} must be a finite 4x4 matrix, got shape {T.shape}")
    return T


def rig_in_folder(root: str | Path) -> Rig | None:
    """The rig described by ``calibration.yaml`` in a recording folder, if it has a wheel section."""
    p = Path(root) / "calibration.yaml"
    if not p.is_file():
        return None
    rig = Rig.from_yaml(p)
    return rig if rig.has_wheels else None
