"""Fusion modes: which motion prior each mode builds for a rig.

``visual`` (constant-velocity prior, vision only), ``wheel`` (dead reckoning), ``fused`` (the
error-state EKF over wheels, IMU, vision and external poses) and ``thesis`` (the original thesis's
three 1-D Kalman filters forced every N frames). ``auto`` stands for ``fused`` on a rig with
wheels and ``visual`` otherwise.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from slam.fusion import FusionConfig
from slam.geometry import transform_or_identity
from slam.motion import ConstantVelocityPrior, MotionPrior
from slam.priors import FusedPrior, GravityAidedPrior, ThesisPrior, WheelPrior
from slam.rig import HANDHELD, Rig

MODES = ("visual", "wheel", "fused", "thesis")
AUTO = "auto"


def resolve_mode(mode: str, rig: Rig | None) -> str:
    """The concrete mode ``mode`` stands for on this rig (``auto`` -> fused with wheels, else visual)."""
    if mode == AUTO:
        return "fused" if rig is not None and rig.has_wheels else "visual"
    if mode not in MODES:
        raise ValueError(f"unknown fusion mode {mode!r}; choose one of {AUTO}, {', '.join(MODES)}")
    return mode


def make_prior(
    mode: str,
    rig: Rig | None,
    T_world_camera0: npt.NDArray[np.float64] | None = None,
    fusion_config: FusionConfig | None = None,
    force_every: int = 2,
    R_camera_imu: npt.NDArray[np.float64] | None = None,
    fusion_settings: dict[str, Any] | None = None,
) -> MotionPrior:
    """The motion prior of one mode. Without wheels (hand-held camera), ``fused`` is vision levelled
    by the accelerometer when its mount (``rig.R_camera_imu``, or ``R_camera_imu``) is known, else
    vision alone. ``fusion_settings``: ``FusionConfig`` fields for the fused mode (the settings'
    ``fusion`` section). ``T_world_camera0``: the first camera pose; by default, on a rig with
    wheels, the base stands at the world's origin on the floor (z up, so gravity and the floor plane
    are where the filter expects them), and a hand-held camera starts at the identity."""
    rig = rig or HANDHELD
    mode = resolve_mode(mode, rig)
    wheels = rig.calibration
    if T_world_camera0 is None and wheels is not None:
        T_world_camera0 = rig.T_base_camera
    T0 = transform_or_identity(T_world_camera0)
    if mode == "visual":
        return ConstantVelocityPrior(T0)
    if wheels is None:
        if mode != "fused":
            raise ValueError(f"mode {mode!r} needs wheel odometry; this recording has none (use visual or fused)")
        # No wheel odometry. The full filter's vision-only constant-velocity path loses hand-held
        # fast rotations that the visual prior keeps, so a hand-held camera keeps the visual
        # prediction and uses its accelerometer (when the mount is known) for tilt only.
        R = rig.R_camera_imu if rig.R_camera_imu is not None else R_camera_imu
        return GravityAidedPrior(R, T0) if R is not None else ConstantVelocityPrior(T0)
    if mode == "wheel":
        return WheelPrior(wheels, rig.T_base_camera, T0)
    if mode == "fused":
        cfg = fusion_config or FusionConfig.from_dict(
            {"wheel_noise_per_sqrt_m": wheels.noise_per_sqrt_m, **(fusion_settings or {})}
        )
        return FusedPrior(wheels, rig.T_base_camera, rig.T_base_imu, T0, cfg, visual_at_keyframes_only=True)
    return ThesisPrior(wheels, rig.T_base_camera, T0, force_every=force_every)
