"""Tracking-resolution images keep the rays of the pixels they keep."""

import numpy as np
import pytest

from slam.resample import downsample, integer_factor, tracking_intrinsics
from slam.types import CameraIntrinsics, InputError

K = CameraIntrinsics(640, 480, 525.0, 524.0, 319.7, 241.3)


def _ray(K: CameraIntrinsics, u: float, v: float) -> np.ndarray:
    return np.array([(u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0])


@pytest.mark.parametrize("scale, n", [(0.5, 2), (1 / 3, 3), (0.25, 4)])
def test_integer_factor_keeps_source_pixels_and_their_rays(scale, n):
    rng = np.random.default_rng(0)
    depth = rng.integers(500, 5000, (K.height, K.width)).astype(np.uint16)
    colour = rng.integers(0, 255, (K.height, K.width, 3)).astype(np.uint8)
    Ks = tracking_intrinsics(K, scale)
    d, c = downsample(depth, colour, K, scale)
    assert d.shape == (Ks.height, Ks.width) and c.shape[:2] == (Ks.height, Ks.width)
    for v, u in [(0, 0), (7, 11), (Ks.height - 1, Ks.width - 1)]:
        assert d[v, u] == depth[n * v, n * u]  # no depth value is invented
        np.testing.assert_allclose(_ray(Ks, u, v), _ray(K, n * u, n * v), atol=1e-12)


def test_centre_aligned_intrinsics_would_be_half_a_source_pixel_off():
    """The convention this replaces: pixel i at source 2i + 0.5 while the depth kept is source 2i."""
    Kc = K.scaled(0.5)
    off_px = (_ray(Kc, 10, 10) - _ray(K, 20, 20))[:2] * np.array([K.fx, K.fy])
    np.testing.assert_allclose(off_px, [0.5, 0.5], atol=1e-9)


def test_other_factors_and_bad_scales():
    depth = np.ones((480, 640), np.uint16)
    colour = np.zeros((480, 640, 3), np.uint8)
    d, c = downsample(depth, colour, K, 0.6)
    Ks = tracking_intrinsics(K, 0.6)
    assert d.shape == (Ks.height, Ks.width) == (288, 384)
    assert integer_factor(0.6) is None and integer_factor(0.5) == 2
    with pytest.raises(InputError, match="tracking scale"):
        integer_factor(0.0)
