"""Images at tracking resolution, with the intrinsics that describe them exactly.

Tracking a half-resolution frame is only as good as the pinhole model of the smaller
image. ``cv2.resize(..., INTER_NEAREST)`` at 0.5 keeps source pixel ``2i`` as pixel ``i``,
while intrinsics scaled for a centre-aligned resize (``(cx + 0.5) / 2 - 0.5``) place pixel
``i`` at source coordinate ``2i + 0.5``: every ray is then half a source pixel off, a
constant rotation of ``0.5 / fx`` rad (0.08 deg on a 640-pixel Kinect, 0.16 deg on a
256-pixel one) between the frame and the model it is tracked against.

For an integer factor ``n`` (scale 1/2, 1/3, ...), depth is subsampled at source pixels
``n i`` (no value is invented across an edge) and colour is low-pass filtered and sampled
at the same pixels, so both images share the intrinsics ``fx/n, fy/n, cx/n, cy/n``. Other
factors use a centre-aligned nearest resize for depth (``INTER_NEAREST_EXACT``: a residual
error of under half a source pixel that changes sign across the image) and an area resize
for colour, with centre-aligned intrinsics.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from slam.types import CameraIntrinsics, InputError


def integer_factor(scale: float) -> int | None:
    """n when ``scale`` is 1/n for an integer n >= 2, else None."""
    if not (0.0 < scale <= 1.0):
        raise InputError(f"tracking scale must be in (0, 1], got {scale}")
    n = round(1.0 / scale)
    return n if n >= 2 and abs(1.0 / scale - n) < 1e-6 else None


def tracking_intrinsics(K: CameraIntrinsics, scale: float) -> CameraIntrinsics:
    """The intrinsics of :func:`downsample`'s images."""
    if scale == 1.0:
        return K
    n = integer_factor(scale)
    if n is None:
        return K.scaled(scale)
    w, h = -(-K.width // n), -(-K.height // n)  # ceil: the length of a [::n] slice
    return CameraIntrinsics(w, h, K.fx / n, K.fy / n, K.cx / n, K.cy / n, K.distortion)


def downsample(
    depth: npt.NDArray, colour: npt.NDArray, K: CameraIntrinsics, scale: float
) -> tuple[npt.NDArray, npt.NDArray]:
    """Depth and colour at tracking resolution; their intrinsics are ``tracking_intrinsics(K, scale)``."""
    if scale == 1.0:
        return depth, colour
    n = integer_factor(scale)
    if n is not None:
        sigma = 0.5 * n  # about the anti-aliasing of an n x n box, centred on the kept pixel
        blurred = cv2.GaussianBlur(colour, (0, 0), sigmaX=sigma, sigmaY=sigma)
        return np.ascontiguousarray(depth[::n, ::n]), np.ascontiguousarray(blurred[::n, ::n])
    Ks = K.scaled(scale)
    size = (Ks.width, Ks.height)
    return (
        cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST_EXACT),
        cv2.resize(colour, size, interpolation=cv2.INTER_AREA),
    )
