"""Camera model: undistortion, depth range clipping and optional bilateral filtering.

Colour is remapped bilinearly; depth is remapped nearest-neighbour so no depth value
is invented across an edge. The maps are computed once per camera.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np
import numpy.typing as npt

from slam.config import CameraConfig
from slam.types import CameraIntrinsics, InputError, RgbdFrame

FLOAT_DEPTH_SCALE = 5000.0  # units per metre when float depth is stored as uint16


class CameraModel:
    """Turns raw frames into undistorted, range-clipped frames that obey a pinhole model."""

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        undistort: bool = True,
        depth_min_m: float = 0.1,
        depth_max_m: float = 3.0,
        bilateral: bool = False,
        bilateral_sigma_px: float = 3.0,
        bilateral_sigma_m: float = 0.03,
        edge_ratio: float = 0.0,
        edge_window_px: int = 5,
    ) -> None:
        if depth_min_m >= depth_max_m:
            raise InputError(f"depth range is empty: min {depth_min_m} m >= max {depth_max_m} m")
        self.raw = intrinsics
        self.intrinsics = intrinsics.undistorted() if undistort else intrinsics
        self.depth_min_m, self.depth_max_m = depth_min_m, depth_max_m
        self.bilateral = bilateral
        self.edge_ratio = edge_ratio
        self._edge_kernel = np.ones((edge_window_px, edge_window_px), np.uint8)
        self.bilateral_sigma_px, self.bilateral_sigma_m = bilateral_sigma_px, bilateral_sigma_m
        self._maps: tuple[np.ndarray, np.ndarray] | None = None
        if undistort and intrinsics.has_distortion:
            K = intrinsics.matrix
            dist = np.array(intrinsics.distortion, dtype=np.float64)
            m1, m2 = cv2.initUndistortRectifyMap(
                K, dist, None, K, (intrinsics.width, intrinsics.height), cv2.CV_16SC2
            )
            self._maps = (m1, m2)

    @classmethod
    def from_config(cls, intrinsics: CameraIntrinsics, cfg: CameraConfig) -> "CameraModel":
        return cls(
            intrinsics,
            cfg.undistort,
            cfg.depth_min_m,
            cfg.depth_max_m,
            cfg.bilateral,
            cfg.bilateral_sigma_px,
            cfg.bilateral_sigma_m,
            cfg.edge_ratio,
            cfg.edge_window_px,
        )

    def check(self, frame: RgbdFrame) -> None:
        r = self.raw
        if (frame.intrinsics.width, frame.intrinsics.height) != (r.width, r.height):
            raise InputError(
                f"frame {frame.index} is {frame.intrinsics.width}x{frame.intrinsics.height} but the camera is "
                f"{r.width}x{r.height}; all frames of a session must come from one camera"
            )

    def depth_raw(self, frame: RgbdFrame) -> tuple[npt.NDArray[np.uint16], float]:
        """Undistorted, clipped, optionally filtered uint16 depth and its scale (0 = no reading).

        uint16 input keeps its units; float metres are stored at 5000 units per metre.
        """
        scale = float(frame.depth_scale)
        depth = np.asarray(frame.depth)
        if depth.dtype != np.uint16:
            m = np.nan_to_num(depth.astype(np.float32) / np.float32(scale), nan=0.0, posinf=0.0, neginf=0.0)
            scale = FLOAT_DEPTH_SCALE
            depth = np.clip(m * scale, 0, 65535).astype(np.uint16)
        if self._maps is not None:
            depth = cv2.remap(depth, *self._maps, interpolation=cv2.INTER_NEAREST)
        lo, hi = int(np.ceil(self.depth_min_m * scale)), int(np.floor(self.depth_max_m * scale))
        depth = np.where((depth >= lo) & (depth <= hi), depth, 0).astype(np.uint16)
        if self.edge_ratio > 0:
            depth = self._drop_edges(depth)
        if self.bilateral:
            d = depth.astype(np.float32) / np.float32(scale)
            f = cv2.bilateralFilter(d, d=-1, sigmaColor=self.bilateral_sigma_m, sigmaSpace=self.bilateral_sigma_px)
            depth = np.where(depth > 0, np.clip(f * scale, 0, 65535), 0).astype(np.uint16)
        return depth, scale

    def _drop_edges(self, depth: npt.NDArray[np.uint16]) -> npt.NDArray[np.uint16]:
        """Zero pixels whose neighbourhood spans a depth jump (flying pixels, motion-smeared edges)."""
        hi = cv2.dilate(depth, self._edge_kernel)
        lo = cv2.erode(np.where(depth == 0, np.uint16(65535), depth), self._edge_kernel)
        jump = hi.astype(np.float32) - lo.astype(np.float32)
        edge = (depth > 0) & (jump > self.edge_ratio * depth.astype(np.float32))
        return np.where(edge, np.uint16(0), depth)

    def colour(self, frame: RgbdFrame) -> npt.NDArray[np.uint8]:
        if self._maps is None:
            return np.asarray(frame.colour)
        return cv2.remap(np.asarray(frame.colour), *self._maps, interpolation=cv2.INTER_LINEAR)

    def prepare(self, frame: RgbdFrame) -> RgbdFrame:
        """A new frame, undistorted and clipped, with uint16 depth and pinhole intrinsics."""
        self.check(frame)
        depth, scale = self.depth_raw(frame)
        return replace(frame, colour=self.colour(frame), depth=depth, depth_scale=scale, intrinsics=self.intrinsics)
