"""The hand-held fused mode: vision's pose levelled towards the accelerometer's gravity."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from slam.fusion import GRAVITY
from slam.geometry import so3_exp
from slam.priors import GravityAidedPrior
from slam.types import ImuSample, InputError, TrackingResult

R_CI = np.diag([-1.0, -1.0, 1.0])  # accelerometer axes in the camera frame (TUM's Kinect)
FRAME_NS = 33_333_333


def _tilt_deg(R: np.ndarray, up_world: np.ndarray, up_camera: np.ndarray) -> float:
    c = float(np.clip((R @ up_camera) @ up_world, -1, 1))
    return math.degrees(math.acos(c))


def _run(prior: GravityAidedPrior, accel_camera: np.ndarray, n: int, drift_deg_per_frame: float) -> list[np.ndarray]:
    """Tracked poses whose roll drifts; the accelerometer keeps reading ``accel_camera`` (camera frame)."""
    a_imu = R_CI.T @ accel_camera
    out = []
    for i in range(n):
        t = i * FRAME_NS
        for k in range(10):
            prior.add_imu(ImuSample(t - FRAME_NS + (k + 1) * FRAME_NS // 10, accel=a_imu))
        guess = prior.predict(t)
        R = so3_exp([0.0, 0.0, math.radians(drift_deg_per_frame)]) @ guess[:3, :3]  # roll about the optical axis
        T = guess.copy()
        T[:3, :3] = R
        status = "first" if i == 0 else "ok"
        out.append(prior.correct(TrackingResult(t, T, guess, 0.9, 0.01, np.eye(6) * 1e6, status)))
    return out


def test_gravity_removes_a_slow_roll_drift_and_keeps_positions():
    up_cam = np.array([0.0, -1.0, 0.0])  # camera level: "up" is -y in the optical frame
    aided = GravityAidedPrior(R_CI, visual_floor_rad=0.01)
    plain = GravityAidedPrior(R_CI, visual_floor_rad=0.01, norm_gate_m_s2=0.0)  # gate shut: vision alone
    a = up_cam * GRAVITY
    poses = _run(aided, a, 300, 0.05)
    poses_plain = _run(plain, a, 300, 0.05)
    tilt = _tilt_deg(poses[-1][:3, :3], up_cam, up_cam)
    tilt_plain = _tilt_deg(poses_plain[-1][:3, :3], up_cam, up_cam)
    assert tilt_plain > 10.0  # 300 frames x 0.05 deg of uncorrected roll
    assert tilt < 0.3 * tilt_plain
    assert aided.used_intervals >= 298 and plain.used_intervals == 0
    assert np.allclose([p[:3, 3] for p in poses], 0.0)  # rotation about the camera centre only


def test_accelerating_intervals_are_not_used():
    prior = GravityAidedPrior(R_CI)
    _run(prior, np.array([5.0, -GRAVITY, 0.0]), 5, 0.0)  # first interval fixes "up"; later ones |a| = 11.0
    assert prior.used_intervals == 0 and prior.skipped_intervals == 4


def test_bad_mount_is_refused():
    with pytest.raises(InputError, match="rotation"):
        GravityAidedPrior(np.ones((3, 3)))


DATA = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "tum_fr1_rpy_head"


@pytest.mark.skipif(not DATA.is_dir(), reason=f"real data not found at {DATA} (needs ../shared/data)")
def test_fused_with_the_accelerometer_is_not_worse_than_visual_on_tum():
    from app.settings import load_settings
    from drivers.tum import TumFolderSource
    from slam.evaluation import ate
    from slam.modes import make_prior
    from slam.pipeline import MappingPipeline
    from slam.trajectory_io import Trajectory

    src = TumFolderSource.open(DATA)
    assert src.accelerometer_in_camera is not None
    settings = load_settings(None, {})
    errors = {}
    for mode in ("visual", "fused"):
        prior = make_prior(mode, None, R_camera_imu=src.accelerometer_in_camera)
        p = MappingPipeline.from_config(src.intrinsics, settings.engine(), prior)
        r = p.run(src, (), src.imu())
        errors[mode] = ate(src.groundtruth(), Trajectory(r.stamps_ns(), r.poses())).rmse
        if mode == "fused":
            assert isinstance(prior, GravityAidedPrior) and prior.used_intervals > 50
    assert errors["fused"] <= errors["visual"] * 1.05, errors  # run-to-run spread of multi-threaded tracking
