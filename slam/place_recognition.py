"""Place recognition: which old keyframe a new one sees again, and where it is relative to it.

Candidates come from the keyframes' global descriptors (tiny normalised images, compared by
correlation) among the keyframes the current estimate puts nearby, or among all of them
when the pose is unknown (relocalization). Each candidate is verified geometrically:

  1. ORB descriptors matched both ways with a ratio test, kept where both have depth;
  2. 3D-3D RANSAC on those pairs (Kabsch on three, inliers within ``ransac_m``), refit on the inliers;
  3. point-to-plane ICP of the two keyframes' sparse clouds from that estimate (Open3D),
     whose fitness and RMSE judge the overlap and whose correspondences give the edge's
     information matrix (Open3D's ``get_information_matrix_from_point_clouds``).

Transforms: ``T_a_b`` maps points of keyframe b's camera into keyframe a's camera.
Information matrices are in the order (rx, ry, rz, tx, ty, tz) (Open3D's and GTSAM's).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
import open3d as o3d

from slam.keyframes import Keyframe


@dataclass(frozen=True)
class Match:
    """A verified relative pose between two keyframes (``i`` old, ``j`` new)."""

    i: int
    j: int
    T_i_j: npt.NDArray[np.float64]
    information: npt.NDArray[np.float64]  # (6, 6), (rx, ry, rz, tx, ty, tz)
    inliers: int
    fitness: float
    rmse_m: float


@dataclass(frozen=True)
class Rejection:
    """Why a candidate failed verification."""

    i: int
    j: int
    reason: str
    inliers: int = 0
    fitness: float = 0.0
    rmse_m: float = math.inf


def kabsch(P: npt.NDArray[np.float64], Q: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """The rigid T minimising sum |T p - q|^2 for (N, 3) point pairs (N >= 3)."""
    cp, cq = P.mean(axis=0), Q.mean(axis=0)
    H = (P - cp).T @ (Q - cq)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = cq - R @ cp
    return T


def ransac_rigid(
    P: npt.NDArray[np.float64], Q: npt.NDArray[np.float64], threshold_m: float, iterations: int = 400, seed: int = 0
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.bool_]]:
    """3D-3D RANSAC: (T with T p ~ q, inlier mask) over (N, 3) pairs; identity and no inliers when N < 3."""
    n = len(P)
    if n < 3:
        return np.eye(4), np.zeros(n, dtype=bool)
    rng = np.random.default_rng(seed)
    best = np.zeros(n, dtype=bool)
    for _ in range(iterations):
        s = rng.choice(n, 3, replace=False)
        a, b, c = P[s]
        if np.linalg.norm(np.cross(b - a, c - a)) < 1e-4:  # a degenerate (collinear) sample
            continue
        T = kabsch(P[s], Q[s])
        r = np.linalg.norm(P @ T[:3, :3].T + T[:3, 3] - Q, axis=1)
        inl = r < threshold_m
        if inl.sum() > best.sum():
            best = inl
    if best.sum() < 3:
        return np.eye(4), best
    T = kabsch(P[best], Q[best])
    for _ in range(2):  # refit on the inliers of the refit
        r = np.linalg.norm(P @ T[:3, :3].T + T[:3, 3] - Q, axis=1)
        inl = r < threshold_m
        if inl.sum() < 3:
            break
        best = inl
        T = kabsch(P[best], Q[best])
    return T, best


def _cloud(kf: Keyframe) -> o3d.geometry.PointCloud:
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(kf.points.astype(np.float64)))
    pc.normals = o3d.utility.Vector3dVector(kf.normals.astype(np.float64))
    return pc


class PlaceRecognizer:
    """Finds and verifies loop candidates among keyframes."""

    def __init__(
        self,
        min_inliers: int = 30,
        ransac_m: float = 0.04,
        icp_distance_m: float = 0.05,
        min_icp_fitness: float = 0.4,
        max_icp_rmse_m: float = 0.02,
        ratio: float = 0.8,
        min_similarity: float = 0.0,
    ) -> None:
        self.min_inliers = min_inliers
        self.ransac_m = ransac_m
        self.icp_distance_m = icp_distance_m
        self.min_icp_fitness = min_icp_fitness
        self.max_icp_rmse_m = max_icp_rmse_m
        self.ratio = ratio
        self.min_similarity = min_similarity
        self._bf = cv2.BFMatcher(cv2.NORM_HAMMING)
        self._clouds: dict[int, o3d.geometry.PointCloud] = {}

    # -- candidates ---------------------------------------------------------------------------
    @staticmethod
    def rank(query: Keyframe, keyframes: Sequence[Keyframe]) -> list[tuple[float, Keyframe]]:
        """``keyframes`` by descriptor correlation with ``query``, most similar first."""
        if not keyframes:
            return []
        D = np.stack([k.descriptor for k in keyframes])
        s = D @ query.descriptor
        order = np.argsort(-s, kind="stable")
        return [(float(s[o]), keyframes[o]) for o in order]

    # -- verification -------------------------------------------------------------------------
    def cloud(self, kf: Keyframe) -> o3d.geometry.PointCloud:
        c = self._clouds.get(kf.id)
        if c is None:
            c = self._clouds[kf.id] = _cloud(kf)
        return c

    def forget(self, keyframe_id: int) -> None:
        self._clouds.pop(keyframe_id, None)

    def feature_pose(self, old: Keyframe, new: Keyframe) -> tuple[npt.NDArray[np.float64] | None, int]:
        """T_old_new from ORB matches and 3D-3D RANSAC, with the inlier count (None when too few)."""
        fa, fb = old.features, new.features
        if len(fa) < self.min_inliers or len(fb) < self.min_inliers:
            return None, 0
        knn = self._bf.knnMatch(fb.descriptors, fa.descriptors, k=2)
        pairs = [(m[0].queryIdx, m[0].trainIdx) for m in knn if len(m) == 2 and m[0].distance < self.ratio * m[1].distance]
        if len(pairs) < self.min_inliers:
            return None, len(pairs)
        ib, ia = np.array(pairs).T
        P, Q = fb.points[ib], fa.points[ia]
        ok = np.isfinite(P).all(axis=1) & np.isfinite(Q).all(axis=1)
        if ok.sum() < self.min_inliers:
            return None, int(ok.sum())
        T, inl = ransac_rigid(P[ok], Q[ok], self.ransac_m)
        n = int(inl.sum())
        return (T if n >= self.min_inliers else None), n

    def verify(self, old: Keyframe, new: Keyframe, T_guess: npt.NDArray[np.float64] | None = None) -> Match | Rejection:
        """The relative pose T_old_new of two keyframes, or why it could not be established.

        Features propose the pose; ``T_guess`` (e.g. odometry between neighbours) is used instead
        when there are too few of them.
        """
        T, inliers = self.feature_pose(old, new)
        if T is None:
            if T_guess is None:
                return Rejection(old.id, new.id, "too few feature inliers", inliers)
            T = np.asarray(T_guess, dtype=np.float64)
        src, dst = self.cloud(new), self.cloud(old)
        if len(src.points) < 100 or len(dst.points) < 100:
            return Rejection(old.id, new.id, "too little depth", inliers)
        reg = o3d.pipelines.registration
        r = reg.registration_icp(
            src, dst, self.icp_distance_m, T, reg.TransformationEstimationPointToPlane(),
            reg.ICPConvergenceCriteria(max_iteration=30),
        )
        fitness, rmse = float(r.fitness), float(r.inlier_rmse)
        if fitness < self.min_icp_fitness or rmse > self.max_icp_rmse_m:
            return Rejection(old.id, new.id, f"ICP fitness {fitness:.2f}, rmse {rmse * 1000:.1f} mm", inliers, fitness, rmse)
        T_ij = np.array(r.transformation)
        info = reg.get_information_matrix_from_point_clouds(src, dst, self.icp_distance_m, T_ij)
        return Match(old.id, new.id, T_ij, np.array(info), inliers, fitness, rmse)

    def odometry_information(self, old: Keyframe, new: Keyframe, T_old_new: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Information of an odometry edge: the two clouds' correspondences at the odometry's pose."""
        info = o3d.pipelines.registration.get_information_matrix_from_point_clouds(
            self.cloud(new), self.cloud(old), self.icp_distance_m, T_old_new
        )
        return np.array(info)
