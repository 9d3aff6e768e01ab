"""Which keyframe each part of the map was first integrated from.

The map a frame is tracked against is not one pose's work: the door wall in front of a robot
that backs up and returns was integrated from the start, the corridor walls ahead from the
last metres. The error of the tracked pose is the error of those poses, so the fusion filter
needs to know whose map it is looking at. :class:`BlockAnchors` keeps, for every voxel block,
the keyframe whose frame first put surface into it, and tells for a set of points (a frame's
surface at its tracked pose) the share of them lying in each keyframe's blocks.

Blocks are keyed like the TSDF's (``floor(x / block_size)``), in a dict; a frame's points are
subsampled on a pixel grid, so the cost is a few thousand lookups per frame.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from slam.types import CameraIntrinsics


def surface_points(depth_m: npt.NDArray[np.floating], K: CameraIntrinsics, stride: int = 4) -> npt.NDArray[np.float64]:
    """Camera-frame points of the valid depth pixels on a ``stride`` grid, (N, 3)."""
    d = np.asarray(depth_m, dtype=np.float64)[::stride, ::stride]
    v, u = np.nonzero(d > 0)
    z = d[v, u]
    x = (u * stride - K.cx) / K.fx * z
    y = (v * stride - K.cy) / K.fy * z
    return np.column_stack([x, y, z])


def in_world(points_camera: npt.NDArray[np.float64], T_world_camera: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """(N, 3) camera-frame points in the world."""
    T = np.asarray(T_world_camera, dtype=np.float64)
    return np.asarray(points_camera, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


class BlockAnchors:
    """Voxel block -> id of the keyframe that first integrated surface into it."""

    def __init__(self, block_size_m: float) -> None:
        if not block_size_m > 0:
            raise ValueError(f"block size must be positive metres, got {block_size_m}")
        self.block_size_m = float(block_size_m)
        self._anchor: dict[tuple[int, int, int], int] = {}

    def __len__(self) -> int:
        return len(self._anchor)

    def _keys(self, points: npt.NDArray[np.float64]) -> list[tuple[int, int, int]]:
        b = np.floor(np.asarray(points, dtype=np.float64) / self.block_size_m).astype(np.int64)
        return list(map(tuple, np.unique(b, axis=0).tolist())) if len(b) else []

    def tag(self, points: npt.NDArray[np.float64], keyframe_id: int) -> int:
        """Blocks holding ``points`` that no keyframe owns yet become ``keyframe_id``'s; returns how many."""
        new = 0
        for k in self._keys(points):
            if k not in self._anchor:
                self._anchor[k] = int(keyframe_id)
                new += 1
        return new

    def shares(self, points: npt.NDArray[np.float64]) -> dict[int, float]:
        """Keyframe id -> share of ``points`` in its blocks (points in no known block are left out)."""
        P = np.asarray(points, dtype=np.float64)
        if len(P) == 0:
            return {}
        b = np.floor(P / self.block_size_m).astype(np.int64)
        keys, counts = np.unique(b, axis=0, return_counts=True)
        total: dict[int, int] = {}
        for k, c in zip(map(tuple, keys.tolist()), counts.tolist()):
            a = self._anchor.get(k)
            if a is not None:
                total[a] = total.get(a, 0) + c
        n = sum(total.values())
        return {a: c / n for a, c in total.items()} if n else {}
