"""Differential-drive dead reckoning from quadrature tick counts.

The pose update is the mid-point model (equation 6.18 of the original thesis):

    ds   = (ds_r + ds_l) / 2
    dphi = (ds_r - ds_l) / b
    x   += ds * cos(phi + dphi / 2)
    y   += ds * sin(phi + dphi / 2)
    phi += dphi

with ds_{l,r} = 2*pi*r_{l,r} * dticks / ticks_per_rev and b the track width.
The planar pose is lifted to SE(3) as ``T_odom_base`` (z up, REP-103).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import numpy.typing as npt

from slam.types import InputError, PoseStamped, WheelTicks


@dataclass(frozen=True)
class WheelCalibration:
    """Wheel geometry. ticks_per_rev counts quadrature edges (x4): 5000 ppr -> 20000."""

    ticks_per_rev: int = 20000
    radius_left_m: float = 0.1
    radius_right_m: float = 0.1
    track_width_m: float = 0.5
    # Odometry noise: std of a wheel's travel per metre travelled (sqrt(m)), grows with travel.
    noise_per_sqrt_m: float = 0.002

    def __post_init__(self) -> None:
        if self.ticks_per_rev <= 0:
            raise InputError(f"ticks_per_rev must be positive (5000-ppr encoder counted x4 = 20000), got {self.ticks_per_rev}")
        for name in ("radius_left_m", "radius_right_m", "track_width_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a positive length in metres, got {v}")

    @property
    def metres_per_tick_left(self) -> float:
        return 2.0 * math.pi * self.radius_left_m / self.ticks_per_rev

    @property
    def metres_per_tick_right(self) -> float:
        return 2.0 * math.pi * self.radius_right_m / self.ticks_per_rev

    def with_errors(self, linear_scale: float = 1.0, track_scale: float = 1.0) -> "WheelCalibration":
        """A copy with both radii scaled by ``linear_scale`` and the track width by ``track_scale``."""
        return replace(
            self,
            radius_left_m=self.radius_left_m * linear_scale,
            radius_right_m=self.radius_right_m * linear_scale,
            track_width_m=self.track_width_m * track_scale,
        )

    def to_yaml(self, path: str | Path) -> None:
        import yaml

        Path(path).write_text(yaml.safe_dump({"wheel": self.__dict__.copy()}, sort_keys=False))

    @classmethod
    def from_yaml(cls, path: str | Path) -> "WheelCalibration":
        import yaml

        try:
            data = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as e:
            raise InputError(f"cannot read wheel calibration {path}: {e}") from e
        section = data.get("wheel", data)
        try:
            return cls(**section)
        except TypeError as e:
            raise InputError(
                f"wheel calibration {path} has unknown or missing keys ({e}); expected "
                "ticks_per_rev, radius_left_m, radius_right_m, track_width_m"
            ) from e


def planar_step(
    x: float, y: float, phi: float, ds_left: float, ds_right: float, track_width_m: float
) -> tuple[float, float, float]:
    """One mid-point dead-reckoning step (eq. 6.18). Returns the new (x, y, phi)."""
    ds = 0.5 * (ds_right + ds_left)
    dphi = (ds_right - ds_left) / track_width_m
    heading = phi + 0.5 * dphi
    return x + ds * math.cos(heading), y + ds * math.sin(heading), phi + dphi


def planar_to_se3(x: float, y: float, phi: float) -> npt.NDArray[np.float64]:
    """(x, y, yaw) on the ground plane to a 4x4 T_odom_base."""
    c, s = math.cos(phi), math.sin(phi)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[0, 3], T[1, 3] = x, y
    return T


class DiffDriveOdometry:
    """Incremental dead reckoning: feed cumulative WheelTicks, read T_odom_base with covariance."""

    def __init__(self, calibration: WheelCalibration) -> None:
        self.calibration = calibration
        self._last: WheelTicks | None = None
        self.x = self.y = self.phi = 0.0
        self.distance_m = 0.0
        # planar covariance of (x, y, phi)
        self._P = np.zeros((3, 3))

    def reset(self) -> None:
        self.__init__(self.calibration)  # type: ignore[misc]

    def update(self, ticks: WheelTicks) -> PoseStamped:
        """Integrate the motion since the previous sample; the first sample sets the origin."""
        c = self.calibration
        if self._last is not None:
            if ticks.stamp_ns < self._last.stamp_ns:
                raise InputError(
                    f"wheel ticks went back in time ({ticks.stamp_ns} < {self._last.stamp_ns} ns); "
                    "feed samples in time order"
                )
            dl = (ticks.left - self._last.left) * c.metres_per_tick_left
            dr = (ticks.right - self._last.right) * c.metres_per_tick_right
            self._propagate_covariance(dl, dr)
            self.x, self.y, self.phi = planar_step(self.x, self.y, self.phi, dl, dr, c.track_width_m)
            self.distance_m += 0.5 * (abs(dl) + abs(dr))
        self._last = ticks
        return self.pose(ticks.stamp_ns)

    def _propagate_covariance(self, dl: float, dr: float) -> None:
        b = self.calibration.track_width_m
        ds = 0.5 * (dl + dr)
        h = self.phi + 0.5 * (dr - dl) / b
        ch, sh = math.cos(h), math.sin(h)
        F = np.array([[1.0, 0.0, -ds * sh], [0.0, 1.0, ds * ch], [0.0, 0.0, 1.0]])
        # Jacobian of (x, y, phi) with respect to (dl, dr)
        G = np.array(
            [
                [0.5 * ch + ds * sh / (2 * b), 0.5 * ch - ds * sh / (2 * b)],
                [0.5 * sh - ds * ch / (2 * b), 0.5 * sh + ds * ch / (2 * b)],
                [-1.0 / b, 1.0 / b],
            ]
        )
        k2 = self.calibration.noise_per_sqrt_m**2
        Q = np.diag([k2 * abs(dl) + 1e-12, k2 * abs(dr) + 1e-12])
        self._P = F @ self._P @ F.T + G @ Q @ G.T

    @property
    def planar_covariance(self) -> npt.NDArray[np.float64]:
        """(3, 3) covariance of (x, y, yaw)."""
        return self._P.copy()

    def pose(self, stamp_ns: int) -> PoseStamped:
        cov = np.zeros((6, 6))
        idx = [0, 1, 5]
        cov[np.ix_(idx, idx)] = self._P
        cov[2, 2] = cov[3, 3] = cov[4, 4] = 1e-6  # planar robot: z, roll, pitch held near zero
        cov = 0.5 * (cov + cov.T)
        return PoseStamped(stamp_ns, planar_to_se3(self.x, self.y, self.phi), cov, "odom", "base_link")


def dead_reckon(calibration: WheelCalibration, ticks: list[WheelTicks]) -> list[PoseStamped]:
    """T_odom_base at every tick sample, starting at the identity."""
    odo = DiffDriveOdometry(calibration)
    return [odo.update(t) for t in ticks]
