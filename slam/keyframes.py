"""Keyframes: the frames the pose graph, place recognition and relocalization remember.

A frame becomes a keyframe when the camera has moved or turned enough since the last one,
after enough frames, or when less than a share of the last keyframe's surface is still in
view (overlap). Each keyframe keeps what finding it again needs: ORB features with their
3D points (``slam.features``), a tiny normalised grey image as its global descriptor
(``slam.place_recognition``), and a sparse point cloud with normals for the dense ICP that
refines a loop edge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from slam.features import FeatureFrame
from slam.types import CameraIntrinsics

DESCRIPTOR_SIZE = (32, 24)  # (w, h) of the global descriptor's thumbnail


@dataclass(frozen=True)
class Keyframe:
    """One keyframe; ``T_odom_camera`` is the pose it was integrated with (the odometry frame)."""

    id: int
    frame_index: int
    stamp_ns: int
    T_odom_camera: npt.NDArray[np.float64]
    submap_id: int
    features: FeatureFrame
    descriptor: npt.NDArray[np.float32]  # (DESCRIPTOR_SIZE h*w,), zero mean, unit norm
    points: npt.NDArray[np.float32]  # (N, 3) camera frame, metres
    normals: npt.NDArray[np.float32]  # (N, 3)
    travelled_m: float = 0.0  # camera path length from the start of the run to this keyframe


def thumbnail_descriptor(colour: npt.NDArray[np.uint8]) -> npt.NDArray[np.float32]:
    """A blurred, zero-mean, unit-norm grey thumbnail (the small-image descriptor of keyframe relocalizers)."""
    grey = cv2.cvtColor(colour, cv2.COLOR_RGB2GRAY) if colour.ndim == 3 else colour
    small = cv2.resize(grey, DESCRIPTOR_SIZE, interpolation=cv2.INTER_AREA).astype(np.float32)
    small = cv2.GaussianBlur(small, (3, 3), 0).reshape(-1)
    small -= small.mean()
    n = float(np.linalg.norm(small))
    return small / n if n > 1e-6 else small


def sparse_cloud(
    depth_m: npt.NDArray[np.float32], K: CameraIntrinsics, stride: int = 2, max_points: int = 6000
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """(points, normals) in the camera frame from a depth image (H, W metres) on a pixel grid.

    Normals from the cross product of neighbouring vertices (pointing at the camera); pixels at
    depth jumps are dropped. At most ``max_points`` are kept, evenly spaced.
    """
    d = np.asarray(depth_m, dtype=np.float32)
    h, w = d.shape
    v, u = np.mgrid[0:h:stride, 0:w:stride]
    z = d[v, u]
    P = np.stack([(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z], axis=-1)
    du = P[1:-1, 2:] - P[1:-1, :-2]
    dv = P[2:, 1:-1] - P[:-2, 1:-1]
    n = np.cross(du, dv)
    p = P[1:-1, 1:-1]
    zc = z[1:-1, 1:-1]
    ok = (zc > 0) & (z[1:-1, 2:] > 0) & (z[1:-1, :-2] > 0) & (z[2:, 1:-1] > 0) & (z[:-2, 1:-1] > 0)
    jump = np.maximum(np.abs(z[1:-1, 2:] - z[1:-1, :-2]), np.abs(z[2:, 1:-1] - z[:-2, 1:-1]))
    ok &= jump < 0.05 * zc * stride
    p, n = p[ok], n[ok]
    if len(p) == 0:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32)
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    n *= -np.sign((n * p).sum(axis=1, keepdims=True) + 1e-12)  # towards the camera
    if len(p) > max_points:
        keep = np.linspace(0, len(p) - 1, max_points).astype(int)
        p, n = p[keep], n[keep]
    return p.astype(np.float32), n.astype(np.float32)


def overlap(
    points_ref: npt.NDArray[np.float32], T_cur_ref: npt.NDArray[np.float64], depth_m: npt.NDArray[np.float32],
    K: CameraIntrinsics, tolerance_m: float = 0.05,
) -> float:
    """Share of a reference keyframe's points that the current view sees where its depth has them."""
    if len(points_ref) == 0:
        return 0.0
    q = points_ref @ T_cur_ref[:3, :3].T.astype(np.float32) + T_cur_ref[:3, 3].astype(np.float32)
    z = q[:, 2]
    front = z > 0.05
    u = np.full(len(q), -1, dtype=np.int64)
    v = np.full(len(q), -1, dtype=np.int64)
    u[front] = np.rint(q[front, 0] / z[front] * K.fx + K.cx).astype(np.int64)
    v[front] = np.rint(q[front, 1] / z[front] * K.fy + K.cy).astype(np.int64)
    inside = front & (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
    if not inside.any():
        return 0.0
    d = np.asarray(depth_m)[v[inside], u[inside]]
    seen = (d > 0) & (np.abs(d - z[inside]) < tolerance_m + 0.02 * z[inside])
    return float(seen.sum()) / len(points_ref)


def _angle_rad(R: npt.NDArray[np.float64]) -> float:
    return math.acos(max(-1.0, min(1.0, 0.5 * (float(np.trace(R)) - 1.0))))


class KeyframeSelector:
    """Decides which frames become keyframes: by motion, frame count and overlap with the last one."""

    def __init__(self, distance_m: float = 0.25, angle_deg: float = 12.0, frames: int = 20, min_overlap: float = 0.6) -> None:
        self.distance_m = distance_m
        self.angle_rad = math.radians(angle_deg)
        self.frames = frames
        self.min_overlap = min_overlap

    def is_keyframe(
        self, last: Keyframe | None, T_odom_camera: npt.NDArray[np.float64], frames_since: int,
        depth_m: npt.NDArray[np.float32], K: CameraIntrinsics,
    ) -> bool:
        if last is None or frames_since >= self.frames:
            return True
        D = np.linalg.inv(last.T_odom_camera) @ T_odom_camera
        if np.linalg.norm(D[:3, 3]) > self.distance_m or _angle_rad(D[:3, :3]) > self.angle_rad:
            return True
        return self.min_overlap > 0 and overlap(last.points, np.linalg.inv(D), depth_m, K) < self.min_overlap
