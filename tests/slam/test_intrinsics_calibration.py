"""Checkerboard calibration recovers a known camera from images rendered through it (with its
distortion); a view with a wrongly placed corner is rejected; the CLI writes a camera.yaml that
sources accept."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from slam.intrinsics_calibration import calibrate_intrinsics
from slam.types import CameraIntrinsics, InputError

TRUE = CameraIntrinsics(640, 480, 600.0, 606.0, 322.5, 238.0, (-0.21, 0.07, 0.0008, -0.0005, 0.0))
BOARD, SQUARE = (9, 6), 0.025


_RAYS: dict[CameraIntrinsics, np.ndarray] = {}


def _rays(K: CameraIntrinsics, s: int) -> np.ndarray:
    """Rays through the sub-pixels of the distorted image (computed once per camera)."""
    if K not in _RAYS:
        ys, xs = np.mgrid[0 : K.height * s, 0 : K.width * s]
        pix = np.stack([(xs + 0.5) / s - 0.5, (ys + 0.5) / s - 0.5], axis=-1).reshape(-1, 1, 2).astype(np.float64)
        xy = cv2.undistortPoints(pix, K.matrix, np.array(K.distortion), None, None, None,
                                 (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-9)).reshape(-1, 2)
        _RAYS[K] = np.column_stack([xy, np.ones(len(xy))])
    return _RAYS[K]


def render_board(K: CameraIntrinsics, R: np.ndarray, t: np.ndarray, supersample: int = 2) -> np.ndarray:
    """(H, W) uint8 image of a 10x7-square board (one square of white margin) at pose (R, t)
    (board -> camera), through the camera's distortion, antialiased by supersampling."""
    s = supersample
    rays = _rays(K, s)
    n = R[:, 2]  # board normal in the camera frame; the board plane passes through t
    lam = (n @ t) / (rays @ n)
    P = rays * lam[:, None] - t
    b = P @ R  # board coordinates
    u, v = b[:, 0] / SQUARE + 1, b[:, 1] / SQUARE + 1  # one square of margin before the first corner
    inside = (u >= 0) & (u < BOARD[0] + 1) & (v >= 0) & (v < BOARD[1] + 1) & (lam > 0)
    black = ((np.floor(u) + np.floor(v)) % 2 == 0) & inside
    margin = (u >= -1) & (u < BOARD[0] + 2) & (v >= -1) & (v < BOARD[1] + 2) & (lam > 0)
    img = np.where(black, 20.0, np.where(margin, 235.0, 120.0)).reshape(K.height * s, K.width * s)
    return cv2.resize(img, (K.width, K.height), interpolation=cv2.INTER_AREA).astype(np.uint8)


def views(K: CameraIntrinsics, n: int = 14, seed: int = 3) -> list[tuple[str, np.ndarray]]:
    rng = np.random.default_rng(seed)
    centre = np.array([(BOARD[0] - 1) * SQUARE / 2, (BOARD[1] - 1) * SQUARE / 2, 0])
    out = []
    for k in range(n):
        R = Rotation.from_euler("xyz", [rng.uniform(-35, 35), rng.uniform(-35, 35), rng.uniform(-20, 20)],
                                degrees=True).as_matrix()
        z = rng.uniform(0.35, 0.6)
        c = np.array([rng.uniform(-0.12, 0.12) * z, rng.uniform(-0.08, 0.08) * z, z])
        t = c - R @ centre
        out.append((f"view{k:02d}.png", render_board(K, R, t)))
    return out


@pytest.fixture(scope="module")
def images():
    return views(TRUE)


def test_recovers_the_camera_that_rendered_the_board(images):
    cal = calibrate_intrinsics(images, BOARD, SQUARE)
    K = cal.intrinsics
    for got, want in ((K.fx, TRUE.fx), (K.fy, TRUE.fy), (K.cx, TRUE.cx), (K.cy, TRUE.cy)):
        assert abs(got - want) / want < 0.005
    assert abs(K.distortion[0] - TRUE.distortion[0]) < 0.02
    assert cal.rms_px < 0.3 and len(cal.used) >= 12


def test_a_view_whose_corners_do_not_fit_is_rejected(images):
    # the same board seen by a different lens: its corners disagree with every other view
    odd = CameraIntrinsics(640, 480, 480.0, 480.0, 300.0, 250.0, (0.3, 0.0, 0.0, 0.0, 0.0))
    bad = views(odd, n=1, seed=11)[0]
    cal = calibrate_intrinsics([*images, ("odd.png", bad[1])], BOARD, SQUARE)
    rejected = [i for i in cal.images if i.found and not i.used]
    assert [i.name for i in rejected] == ["odd.png"] and "outlier" in rejected[0].reason
    assert abs(cal.intrinsics.fx - TRUE.fx) / TRUE.fx < 0.005


def test_too_few_boards_says_what_to_check():
    blank = [(f"b{k}.png", np.full((480, 640), 128, np.uint8)) for k in range(5)]
    with pytest.raises(InputError, match="found in 0 of 5 images"):
        calibrate_intrinsics(blank, BOARD, SQUARE)


def test_cli_writes_a_calibration_every_source_accepts(images, tmp_path):
    from app.cli import app
    from drivers.registry import _calibration

    paths = []
    for name, img in images[:10]:
        cv2.imwrite(str(tmp_path / name), img)
        paths.append(str(tmp_path / name))
    out = tmp_path / "camera.yaml"
    r = CliRunner().invoke(app, ["calibrate", "intrinsics", *paths, "--board", "9x6", "--square", "0.025",
                                 "--out", str(out), "--report", str(tmp_path / "r.json")])
    assert r.exit_code == 0, r.output
    assert "RMS" in r.output and "view00.png" in r.output
    K, _ = _calibration(out)
    assert abs(K.fx - TRUE.fx) / TRUE.fx < 0.01 and len(K.distortion) == 5
