"""Camera intrinsics from checkerboard images (OpenCV): corners found with sub-pixel refinement,
one calibration, the images whose reprojection error stands out rejected, and a second
calibration on the rest.

``calibrate_intrinsics`` takes grey images and returns a ``IntrinsicsCalibration`` with the
camera (pinhole + k1, k2, p1, p2, k3), the overall and per-image RMS reprojection error, and which
images were used, rejected or had no board.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from slam.types import CameraIntrinsics, InputError


@dataclass(frozen=True)
class ImageResult:
    name: str
    found: bool
    rms_px: float | None = None  # reprojection RMS with the final calibration
    used: bool = False
    reason: str = ""


@dataclass(frozen=True)
class IntrinsicsCalibration:
    intrinsics: CameraIntrinsics
    rms_px: float
    images: list[ImageResult] = field(default_factory=list)

    @property
    def used(self) -> list[str]:
        return [i.name for i in self.images if i.used]

    def as_dict(self) -> dict:
        K = self.intrinsics
        return {
            "camera": {"width": K.width, "height": K.height, "fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy,
                       "distortion": list(K.distortion)},
            "rms_px": self.rms_px,
            "images": [{"name": i.name, "found": i.found, "used": i.used, "rms_px": i.rms_px, "reason": i.reason}
                       for i in self.images],
        }


def board_points(board: tuple[int, int], square_m: float) -> npt.NDArray[np.float32]:
    """(cols * rows, 3) inner-corner positions on the board plane (z = 0), metres, OpenCV's order."""
    cols, rows = board
    g = np.zeros((rows * cols, 3), np.float32)
    g[:, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    return g


def find_corners(grey: npt.NDArray[np.uint8], board: tuple[int, int]) -> npt.NDArray[np.float32] | None:
    """(N, 1, 2) sub-pixel inner corners, or None when the whole board is not seen."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(grey, board, flags=flags)
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-4)
    return cv2.cornerSubPix(grey, corners, (7, 7), (-1, -1), crit)


def _calibrate(objs: list, imgs: list, size: tuple[int, int]) -> tuple[float, np.ndarray, np.ndarray, list, list]:
    rms, K, dist, rvecs, tvecs = cv2.calibrateCamera(objs, imgs, size, None, None)
    return float(rms), K, dist.ravel(), list(rvecs), list(tvecs)


def _per_image(objs: list, imgs: list, K: np.ndarray, dist: np.ndarray, rvecs: list, tvecs: list) -> list[float]:
    out = []
    for o, i, r, t in zip(objs, imgs, rvecs, tvecs):
        p, _ = cv2.projectPoints(o, r, t, K, dist)
        out.append(float(np.sqrt(np.mean(np.sum((p.reshape(-1, 2) - i.reshape(-1, 2)) ** 2, axis=1)))))
    return out


def calibrate_intrinsics(
    images: Sequence[tuple[str, npt.NDArray[np.uint8]]],
    board: tuple[int, int] = (9, 6),
    square_m: float = 0.025,
    outlier_factor: float = 3.0,
    min_images: int = 4,
) -> IntrinsicsCalibration:
    """Calibrate from ``(name, grey image)`` pairs; ``board`` counts inner corners (columns, rows).

    An image whose RMS error exceeds ``outlier_factor`` times the median (and 0.5 px) is rejected
    and the camera calibrated again without it."""
    if not images:
        raise InputError("no images to calibrate from")
    size = images[0][1].shape[::-1]
    results: dict[str, ImageResult] = {}
    names, objs, imgs = [], [], []
    grid = board_points(board, square_m)
    for name, grey in images:
        if grey.shape[::-1] != size:
            results[name] = ImageResult(name, False, reason=f"size {grey.shape[1]}x{grey.shape[0]} differs from {size[0]}x{size[1]}")
            continue
        c = find_corners(grey, board)
        if c is None:
            results[name] = ImageResult(name, False, reason=f"no {board[0]}x{board[1]} board found")
            continue
        names.append(name)
        objs.append(grid)
        imgs.append(c)
    if len(imgs) < min_images:
        raise InputError(
            f"the board ({board[0]}x{board[1]} inner corners) was found in {len(imgs)} of {len(images)} images; "
            f"at least {min_images} are needed (check --board: it counts inner corners, columns x rows)"
        )
    rms, K, dist, rv, tv = _calibrate(objs, imgs, size)
    errs = _per_image(objs, imgs, K, dist, rv, tv)
    limit = max(outlier_factor * float(np.median(errs)), 0.5)
    keep = [k for k, e in enumerate(errs) if e <= limit]
    rejected = {names[k]: errs[k] for k in range(len(names)) if k not in keep}
    if rejected and len(keep) >= min_images:
        objs = [objs[k] for k in keep]
        imgs_k = [imgs[k] for k in keep]
        kept_names = [names[k] for k in keep]
        rms, K, dist, rv, tv = _calibrate(objs, imgs_k, size)
        errs = _per_image(objs, imgs_k, K, dist, rv, tv)
    else:
        kept_names, rejected = names, {}
    for n, e in zip(kept_names, errs):
        results[n] = ImageResult(n, True, e, True)
    for n, e in rejected.items():
        results[n] = ImageResult(n, True, e, False, f"reprojection error {e:.2f} px > {limit:.2f} px (outlier)")
    cam = CameraIntrinsics(size[0], size[1], float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2]),
                           tuple(float(d) for d in dist[:5]))
    return IntrinsicsCalibration(cam, rms, [results[n] for n, _ in images if n in results])
