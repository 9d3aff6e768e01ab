"""Measuring a reconstructed mesh: the distance between two door planes.

The original thesis measured its corridor from the middle of one end door to the middle of
the other, parallel to the ground. Here: take the mesh vertices near each door's rough
position (known from the world or picked by an operator), fit a plane to them with RANSAC
followed by a least-squares refit on the inliers, and take the centre of each door as the
centroid of its inliers projected onto its plane. The corridor length is the horizontal
distance between the two centres.

A map with a heading error puts the far door metres to the side of where it really is, and
an operator measuring that mesh would still click on the door. :func:`door_in_map` does the
same for a scored run: it moves a door's true position by the map's error at the frame
nearest that door (estimated pose times inverse true pose), so the search box lands on the
door as that map drew it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from slam.types import InputError


@dataclass(frozen=True)
class PlaneFit:
    normal: npt.NDArray[np.float64]  # (3,) unit
    centre: npt.NDArray[np.float64]  # (3,) centroid of the inliers, on the plane
    inliers: int
    rms_m: float


def fit_plane(points: npt.NDArray[np.float64], threshold_m: float = 0.01, iterations: int = 300, seed: int = 0) -> PlaneFit:
    """RANSAC plane through (N, 3) points, refined by least squares (SVD) on the inliers."""
    P = np.asarray(points, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 3:
        raise InputError(f"a plane fit needs at least 3 points of shape (N, 3), got {P.shape}")
    rng = np.random.default_rng(seed)
    best = np.zeros(len(P), dtype=bool)
    for _ in range(iterations):
        a, b, c = P[rng.choice(len(P), 3, replace=False)]
        n = np.cross(b - a, c - a)
        nn = np.linalg.norm(n)
        if nn < 1e-12:
            continue
        n /= nn
        inl = np.abs((P - a) @ n) < threshold_m
        if inl.sum() > best.sum():
            best = inl
    if best.sum() < 3:
        raise InputError("no plane found near the door; widen the search box or check the mesh")
    Q = P[best]
    centroid = Q.mean(axis=0)
    _, _, Vt = np.linalg.svd(Q - centroid)
    n = Vt[-1]
    d = (Q - centroid) @ n
    return PlaneFit(n, centroid, int(best.sum()), float(np.sqrt(np.mean(d**2))))


def points_near(
    vertices: npt.NDArray[np.float64], centre: npt.ArrayLike, half_extent: npt.ArrayLike
) -> npt.NDArray[np.float64]:
    """Vertices inside the axis-aligned box centre +- half_extent."""
    V = np.asarray(vertices, dtype=np.float64)
    c, h = np.asarray(centre, dtype=np.float64), np.asarray(half_extent, dtype=np.float64)
    return V[np.all(np.abs(V - c) <= h, axis=1)]


def door_distance(
    vertices: npt.NDArray[np.float64],
    door_a: npt.ArrayLike,
    door_b: npt.ArrayLike,
    half_extent: npt.ArrayLike = (0.12, 0.40, 0.90),
    threshold_m: float = 0.015,
    up: npt.ArrayLike = (0.0, 0.0, 1.0),
) -> tuple[float, PlaneFit, PlaneFit]:
    """Horizontal distance between the centres of two door planes found near ``door_a`` and ``door_b``.

    vertices: (N, 3) mesh vertices in the world frame. door_a/b: rough door centres (world).
    half_extent: search box half sizes (x, y, z) around each rough centre, metres.
    """
    fits = []
    for name, c in (("first", door_a), ("second", door_b)):
        pts = points_near(vertices, c, half_extent)
        if len(pts) < 50:
            raise InputError(
                f"only {len(pts)} mesh vertices near the {name} door at {np.round(c, 2).tolist()}; "
                "the door is not in the reconstruction or the rough position is off"
            )
        fits.append(fit_plane(pts, threshold_m))
    u = np.asarray(up, dtype=np.float64)
    u = u / np.linalg.norm(u)
    d = fits[1].centre - fits[0].centre
    d_h = d - (d @ u) * u
    return float(np.linalg.norm(d_h)), fits[0], fits[1]


def door_in_map(
    door_world: npt.ArrayLike, T_est: npt.NDArray[np.float64], T_true: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Where a map whose pose at some frame is ``T_est`` (truth ``T_true``, both 4x4
    T_world_camera) drew a point at ``door_world``: ``T_est @ inv(T_true) @ door``."""
    d = np.asarray(door_world, dtype=np.float64).reshape(3)
    Te, Tt = np.asarray(T_est, dtype=np.float64), np.asarray(T_true, dtype=np.float64)
    if Te.shape != (4, 4) or Tt.shape != (4, 4) or not (np.all(np.isfinite(Te)) and np.all(np.isfinite(Tt))):
        raise InputError("door_in_map needs two finite 4x4 poses (estimated and true T_world_camera)")
    M = Te @ np.linalg.inv(Tt)
    return M[:3, :3] @ d + M[:3, 3]


def length_error_pct(measured_m: float, truth_m: float) -> float:
    """Relative error (eq. 7.1 of the thesis): (M - S) / S * 100."""
    if truth_m <= 0:
        raise InputError("the true length must be positive")
    return (measured_m - truth_m) / truth_m * 100.0
