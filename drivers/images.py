"""Reading colour and depth image files into numpy arrays, with errors that name the file."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from drivers import DriverError


def read_colour(path: Path) -> npt.NDArray[np.uint8]:
    """(H, W, 3) uint8 RGB."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DriverError(f"cannot read colour image {path}: missing or not an image file")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_depth(path: Path) -> npt.NDArray[np.uint16]:
    """(H, W) uint16 raw depth units."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DriverError(f"cannot read depth image {path}: missing or not an image file")
    if img.ndim != 2 or img.dtype != np.uint16:
        raise DriverError(
            f"depth image {path} is {img.dtype} with shape {img.shape}; expected a single-channel 16-bit PNG"
        )
    return img
