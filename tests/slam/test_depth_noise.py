"""Depth-noise maps of a static scene the simulator's noise model renders: the measured per-pixel
standard deviation and the fitted sigma(z) match the simulator's parameters within 10 %; the CLI
writes the maps and the summary from a recorded folder."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from drivers.sim.camera import camera_model
from drivers.sim.config import DepthNoiseConfig
from drivers.sim.noise import apply_depth_noise
from slam.depth_noise import depth_noise

CAMERA = camera_model("kinect2")


def static_scene() -> np.ndarray:
    """(H, W) metres: a wall slanted from 1.0 m (left) to 4.2 m (right), a box in front of it."""
    K = CAMERA.intrinsics
    z = np.tile(np.linspace(1.0, 4.2, K.width, dtype=np.float32), (K.height, 1))
    z[150:250, 100:180] = 0.8
    return z


def frames(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    clean = static_scene()
    cos = np.ones_like(clean)
    cfg = DepthNoiseConfig(flying_probability=0.0)
    for _ in range(n):
        yield apply_depth_noise(clean, cos, CAMERA, cfg, rng)


def test_noise_maps_match_the_simulators_model():
    stats = depth_noise(frames(100))
    assert stats.frames == 100
    ok = ~stats.invalid
    z = stats.mean_m[ok]
    assert np.abs(z - static_scene()[ok]).max() < 0.01  # the mean is the scene
    # per-pixel std against the model's sigma at that depth: within 10 % in every depth band
    want = CAMERA.sigma_m(z)
    got = stats.std_m[ok]
    for lo in (1.0, 1.8, 2.6, 3.4):
        band = (z >= lo) & (z < lo + 0.8)
        assert np.median(got[band]) == pytest.approx(np.median(want[band]), rel=0.1)
    a, b, z0 = stats.fit_sigma()
    for zz in (1.0, 2.0, 3.0, 4.0):
        assert a + b * (zz - z0) ** 2 == pytest.approx(CAMERA.sigma_m(zz), rel=0.1)
    s = stats.summary()
    assert s["invalid_fraction"] < 0.01  # 0.2 % random dropouts do not make a pixel invalid


def test_pixels_without_readings_are_masked():
    def with_hole():
        for d in frames(10):
            d = d.copy()
            d[:20, :30] = 0
            yield d

    stats = depth_noise(with_hole())
    assert stats.invalid[:20, :30].all() and np.isnan(stats.std_m[:20, :30]).all()
    assert not stats.invalid[100:, 100:].any()


def test_cli_writes_maps_and_summary(tmp_path):
    from app.cli import app

    root = tmp_path / "static"
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    K = CAMERA.intrinsics
    rgb_lines, depth_lines = [], []
    for k, d in enumerate(frames(30, seed=5)):
        t = f"{1000 + k * 0.033:.6f}"
        cv2.imwrite(str(root / "rgb" / f"{k}.png"), np.full((K.height, K.width, 3), 128, np.uint8))
        cv2.imwrite(str(root / "depth" / f"{k}.png"), np.round(d * 5000).astype(np.uint16))
        rgb_lines.append(f"{t} rgb/{k}.png")
        depth_lines.append(f"{t} depth/{k}.png")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    (root / "camera.yaml").write_text(
        f"camera:\n  width: {K.width}\n  height: {K.height}\n  fx: {K.fx}\n  fy: {K.fy}\n  cx: {K.cx}\n  cy: {K.cy}\n"
        "  depth_scale: 5000\n")
    out = tmp_path / "noise"
    r = CliRunner().invoke(app, ["calibrate", "depth-noise", str(root), "--frames", "30", "--out", str(out)])
    assert r.exit_code == 0, r.output
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] == 30
    assert s["principal_std_median_m"] == pytest.approx(float(CAMERA.sigma_m(s["principal_mean_median_m"])), rel=0.15)
    for name in ("mean.png", "std.png", "invalid.png"):
        img = cv2.imread(str(out / name))
        assert img is not None and img.shape[:2] == (K.height, K.width)
