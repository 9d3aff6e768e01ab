"""Sparse feature odometry: ORB matches between a reference frame and the current frame, 3D-2D PnP.

The reference frame's keypoints are lifted to 3D with its depth; the current frame's
keypoints are their 2D observations. OpenCV's RANSAC PnP rejects wrong matches and
Levenberg-Marquardt refines the pose on the inliers. The result carries the
information matrix of the reprojection problem (Gauss-Newton J^T J / sigma^2, sigma
the inliers' own reprojection RMS), in the same parameterisation as dense tracking:
a right perturbation (tx, ty, tz, rx, ry, rz) of the current camera's pose.

Dense point-to-plane alignment barely constrains motion along the surfaces it sees
(facing a wall, rotation about the vertical axis and sideways translation move no
point off its plane); reprojected texture constrains exactly that image-plane
motion, so the two are combined by their information (:func:`fuse_poses`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from slam.geometry import se3_exp, se3_log
from slam.types import CameraIntrinsics, InputError


@dataclass(frozen=True)
class FeatureFrame:
    """Keypoints of one frame: pixels (N, 2), ORB descriptors (N, 32), camera-frame points (N, 3), NaN without depth."""

    pixels: npt.NDArray[np.float64]
    descriptors: npt.NDArray[np.uint8]
    points: npt.NDArray[np.float64]
    stamp_ns: int = 0
    image: npt.NDArray[np.uint8] | None = None  # grey image, for optical-flow tracking

    def __len__(self) -> int:
        return len(self.pixels)


@dataclass(frozen=True)
class FeatureEstimate:
    """Relative pose of the current camera in the reference camera, with its information."""

    T_ref_cur: npt.NDArray[np.float64]
    information: npt.NDArray[np.float64]  # (6, 6), right perturbation (tx, ty, tz, rx, ry, rz) of the current pose
    inliers: int
    matches: int
    rms_px: float


class FeatureOdometry:
    """ORB + PnP RANSAC between a reference frame and the current frame (OpenCV)."""

    def __init__(
        self,
        n_features: int = 1000,
        ransac_px: float = 2.0,
        ransac_iterations: int = 200,
        min_inliers: int = 20,
        min_sigma_px: float = 0.5,
        depth_min_m: float = 0.1,
        depth_max_m: float = 3.0,
        matcher: str = "orb",
    ) -> None:
        if n_features < 10:
            raise InputError(f"feature odometry needs at least 10 features per frame, got n_features={n_features}")
        if min_inliers < 6:
            raise InputError(f"PnP needs at least 6 inliers to be meaningful, got min_inliers={min_inliers}")
        if matcher not in ("orb", "flow"):
            raise InputError(f"unknown feature matcher {matcher!r}; choose orb or flow")
        self.matcher = matcher
        self.n_features = int(n_features)
        self._orb = cv2.ORB_create(nfeatures=int(n_features))
        self._matcher = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
        self.ransac_px = ransac_px
        self.ransac_iterations = ransac_iterations
        self.min_inliers = min_inliers
        self.min_sigma_px = min_sigma_px
        self.depth_min_m = depth_min_m
        self.depth_max_m = depth_max_m

    def extract(
        self, colour: npt.NDArray[np.uint8], depth_m: npt.NDArray[np.float32], K: CameraIntrinsics, stamp_ns: int = 0
    ) -> FeatureFrame:
        """Keypoints of an RGB uint8 image and their 3D points from the registered depth (metres)."""
        colour = np.asarray(colour)
        if colour.shape[:2] != (K.height, K.width) or np.asarray(depth_m).shape != (K.height, K.width):
            raise InputError(
                f"feature extraction needs colour and depth at the camera's size {K.width}x{K.height}, "
                f"got colour {colour.shape[:2][::-1]} and depth {np.asarray(depth_m).shape[::-1]}"
            )
        grey = cv2.cvtColor(colour, cv2.COLOR_RGB2GRAY) if colour.ndim == 3 else colour
        if self.matcher == "flow":
            corners = cv2.goodFeaturesToTrack(grey, self.n_features, 0.01, 8, blockSize=5)
            if corners is None:
                return FeatureFrame(np.zeros((0, 2)), np.zeros((0, 32), np.uint8), np.zeros((0, 3)), stamp_ns, grey)
            px = corners.reshape(-1, 2).astype(np.float64)
            descriptors = np.zeros((len(px), 32), np.uint8)
        else:
            keypoints, descriptors = self._orb.detectAndCompute(grey, None)
            if descriptors is None or not keypoints:
                return FeatureFrame(np.zeros((0, 2)), np.zeros((0, 32), np.uint8), np.zeros((0, 3)), stamp_ns, grey)
            px = np.array([k.pt for k in keypoints], dtype=np.float64)
        u = np.clip(np.rint(px[:, 0]).astype(int), 0, K.width - 1)
        v = np.clip(np.rint(px[:, 1]).astype(int), 0, K.height - 1)
        z = np.asarray(depth_m, dtype=np.float64)[v, u]
        z = np.where((z >= self.depth_min_m) & (z <= self.depth_max_m), z, np.nan)
        pts = np.stack([(px[:, 0] - K.cx) / K.fx * z, (px[:, 1] - K.cy) / K.fy * z, z], axis=1)
        return FeatureFrame(px, descriptors, pts, stamp_ns, grey)

    def lift_in_depth_frame(
        self, f: FeatureFrame, depth_m: npt.NDArray[np.float32], K: CameraIntrinsics, T_depth_colour: npt.NDArray[np.float64]
    ) -> FeatureFrame:
        """``f`` with its points in the depth camera's frame, for colour exposed from ``T_depth_colour``
        (the colour camera's pose in the depth camera's frame: the motion between the two capture
        times). Each keypoint's colour ray is followed into the depth image to the depth the
        surface has there (two fixed-point steps); looking the depth up at the colour pixel instead
        lifts edge keypoints onto the wrong surface and every point by the motion in between."""
        T = np.asarray(T_depth_colour, dtype=np.float64)
        if len(f) == 0 or np.allclose(T, np.eye(4), atol=1e-9):
            return f
        px = f.pixels
        b = np.stack([(px[:, 0] - K.cx) / K.fx, (px[:, 1] - K.cy) / K.fy, np.ones(len(px))], axis=1)  # colour rays, z = 1
        R, t = T[:3, :3], T[:3, 3]
        d = np.asarray(depth_m, dtype=np.float64)
        s = f.points[:, 2].copy()  # depth along the colour ray, first guess: the depth at the colour pixel (NaN: none)
        bz = b @ R[2]
        for _ in range(2):
            ok = np.isfinite(s)
            X = (b[ok] * s[ok, None]) @ R.T + t
            zx = np.maximum(X[:, 2], 1e-6)
            u = np.rint(K.fx * X[:, 0] / zx + K.cx).astype(int)
            v = np.rint(K.fy * X[:, 1] / zx + K.cy).astype(int)
            inside = (u >= 0) & (u < K.width) & (v >= 0) & (v < K.height)
            zd = np.full(len(X), np.nan)
            zd[inside] = d[v[inside], u[inside]]
            zd = np.where((zd >= self.depth_min_m) & (zd <= self.depth_max_m), zd, np.nan)
            s[ok] = (zd - t[2]) / np.where(np.abs(bz[ok]) > 1e-6, bz[ok], 1e-6)  # the ray's point at that depth
        ok = np.isfinite(s) & (s > 0)
        pts = np.full((len(px), 3), np.nan)
        pts[ok] = (b[ok] * s[ok, None]) @ R.T + t
        return FeatureFrame(f.pixels, f.descriptors, pts, f.stamp_ns, f.image)

    def relative_pose(
        self, ref: FeatureFrame, cur: FeatureFrame, K: CameraIntrinsics, T_ref_cur_guess: npt.NDArray[np.float64] | None = None
    ) -> FeatureEstimate | None:
        """Pose of ``cur`` in ``ref`` from matches of ref's 3D points to cur's pixels; None when too few inliers."""
        if len(ref) < self.min_inliers or len(cur) < self.min_inliers:
            return None
        has_depth = np.isfinite(ref.points[:, 2])
        if has_depth.sum() < self.min_inliers:
            return None
        ref_idx = np.flatnonzero(has_depth)
        if self.matcher == "flow":
            X, x = self._flow(ref, cur, ref_idx, K, T_ref_cur_guess)
        else:
            matches = self._matcher.match(ref.descriptors[ref_idx], cur.descriptors)
            qi = ref_idx[np.array([m.queryIdx for m in matches], dtype=int)]
            ti = np.array([m.trainIdx for m in matches], dtype=int)
            X = np.ascontiguousarray(ref.points[qi])
            x = np.ascontiguousarray(cur.pixels[ti])
        if len(x) < self.min_inliers:
            return None
        return self._pnp(X, x, K)

    def pose_against(
        self, refs: "list[tuple[FeatureFrame, npt.NDArray[np.float64]]]", cur: FeatureFrame, K: CameraIntrinsics,
    ) -> "FeatureEstimate | None":
        """Pose of ``cur`` in the world from its matches to several references at their world poses
        (the last few integrated frames): one PnP over all their points, put in world coordinates."""
        Xs, xs = [], []
        for ref, T_world_ref in refs:
            if len(ref) < self.min_inliers or len(cur) < self.min_inliers:
                continue
            idx = np.flatnonzero(np.isfinite(ref.points[:, 2]))
            if len(idx) < self.min_inliers:
                continue
            matches = self._matcher.match(ref.descriptors[idx], cur.descriptors)
            qi = idx[np.array([m.queryIdx for m in matches], dtype=int)]
            ti = np.array([m.trainIdx for m in matches], dtype=int)
            Xs.append(ref.points[qi] @ T_world_ref[:3, :3].T + T_world_ref[:3, 3])
            xs.append(cur.pixels[ti])
        if not Xs or sum(len(x) for x in xs) < self.min_inliers:
            return None
        return self._pnp(np.ascontiguousarray(np.vstack(Xs)), np.ascontiguousarray(np.vstack(xs)), K)

    def _pnp(self, X: npt.NDArray[np.float64], x: npt.NDArray[np.float64], K: CameraIntrinsics) -> "FeatureEstimate | None":
        """Pose of the camera seeing pixels ``x`` in the frame of points ``X`` (RANSAC, then LM on the inliers)."""
        Km = K.matrix
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            X, x, Km, None, iterationsCount=self.ransac_iterations, reprojectionError=self.ransac_px,
            confidence=0.999, flags=cv2.SOLVEPNP_EPNP,
        )
        if not ok or inl is None or len(inl) < self.min_inliers:
            return None
        inl = inl[:, 0]
        rvec, tvec = cv2.solvePnPRefineLM(X[inl], x[inl], Km, None, rvec, tvec)
        # re-select inliers at the refined pose, then refine once more on them
        proj, _ = cv2.projectPoints(X, rvec, tvec, Km, None)
        err = np.linalg.norm(proj[:, 0, :] - x, axis=1)
        inl = np.flatnonzero(err < self.ransac_px)
        if len(inl) < self.min_inliers:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(X[inl], x[inl], Km, None, rvec, tvec)
        T_cur_ref = np.eye(4)
        T_cur_ref[:3, :3] = cv2.Rodrigues(rvec)[0]
        T_cur_ref[:3, 3] = np.ravel(tvec)
        if not np.all(np.isfinite(T_cur_ref)):
            return None
        p_cur = X[inl] @ T_cur_ref[:3, :3].T + T_cur_ref[:3, 3]
        if np.any(p_cur[:, 2] <= 0):
            return None
        proj, _ = cv2.projectPoints(X[inl], rvec, tvec, Km, None)
        res = proj[:, 0, :] - x[inl]
        rms = float(np.sqrt(np.mean(np.sum(res**2, axis=1)) / 2.0))
        sigma = max(rms, self.min_sigma_px)
        info = reprojection_information(p_cur, K, sigma)
        return FeatureEstimate(np.linalg.inv(T_cur_ref), info, int(len(inl)), int(len(x)), rms)

    def _flow(
        self, ref: FeatureFrame, cur: FeatureFrame, idx: npt.NDArray[np.int64], K: CameraIntrinsics,
        T_ref_cur_guess: npt.NDArray[np.float64] | None,
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """Pyramidal Lucas-Kanade from ref's corners into cur, started at the guess's projection, kept if it tracks back."""
        if ref.image is None or cur.image is None:
            raise InputError("optical-flow matching needs the grey images of both frames; extract them with this FeatureOdometry")
        X = ref.points[idx]
        p0 = ref.pixels[idx].astype(np.float32).reshape(-1, 1, 2)
        p1 = p0.copy()
        flags = 0
        if T_ref_cur_guess is not None:
            T_cur_ref = np.linalg.inv(T_ref_cur_guess)
            q = X @ T_cur_ref[:3, :3].T + T_cur_ref[:3, 3]
            front = q[:, 2] > 1e-6
            X, p0, q = X[front], p0[front], q[front]
            p1 = np.stack([K.fx * q[:, 0] / q[:, 2] + K.cx, K.fy * q[:, 1] / q[:, 2] + K.cy], 1).astype(np.float32).reshape(-1, 1, 2)
            flags = cv2.OPTFLOW_USE_INITIAL_FLOW
        if len(p0) == 0:
            return np.zeros((0, 3)), np.zeros((0, 2))
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
        p1, st, _ = cv2.calcOpticalFlowPyrLK(ref.image, cur.image, p0, p1, winSize=(21, 21), maxLevel=3, criteria=crit, flags=flags)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(cur.image, ref.image, p1, p0.copy(), winSize=(21, 21), maxLevel=3,
                                                criteria=crit, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        good = (st[:, 0] == 1) & (st2[:, 0] == 1) & (np.linalg.norm((back - p0)[:, 0, :], axis=1) < 0.5)
        return np.ascontiguousarray(X[good], dtype=np.float64), np.ascontiguousarray(p1[good, 0, :], dtype=np.float64)


def reprojection_information(
    points_cam: npt.NDArray[np.float64], K: CameraIntrinsics, sigma_px: float
) -> npt.NDArray[np.float64]:
    """J^T J / sigma^2 of pinhole reprojection for a right perturbation (t, w) of the camera's pose.

    Perturbing T_world_camera by exp(t, w) moves a camera-frame point p to p - t - w x p.
    """
    p = np.asarray(points_cam, dtype=np.float64)
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    n = len(p)
    Jp = np.zeros((n, 2, 3))  # d(pixel)/d(p)
    Jp[:, 0, 0] = K.fx / z
    Jp[:, 0, 2] = -K.fx * x / z**2
    Jp[:, 1, 1] = K.fy / z
    Jp[:, 1, 2] = -K.fy * y / z**2
    skew = np.zeros((n, 3, 3))
    skew[:, 0, 1], skew[:, 0, 2] = -z, y
    skew[:, 1, 0], skew[:, 1, 2] = z, -x
    skew[:, 2, 0], skew[:, 2, 1] = -y, x
    dp = np.concatenate([-np.broadcast_to(np.eye(3), (n, 3, 3)), skew], axis=2)  # d(p)/d(t, w): [-I, [p]x]
    J = (Jp @ dp).reshape(-1, 6)
    return (J.T @ J) / sigma_px**2


def fuse_poses(
    T_a: npt.NDArray[np.float64], H_a: npt.NDArray[np.float64], T_b: npt.NDArray[np.float64], H_b: npt.NDArray[np.float64],
    *more: tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]],
) -> npt.NDArray[np.float64]:
    """Information-weighted mean of estimates of one pose (informations as right perturbations of it).

    Minimises |xi|^2_{H_a} + sum_i |xi - log(T_a^-1 T_i)|^2_{H_i} over the correction xi of T_a, for
    ``(T_b, H_b)`` and any ``more`` pairs ``(T_i, H_i)``.
    """
    H, g = np.array(H_a, dtype=np.float64), np.zeros(6)
    T_a_inv = np.linalg.inv(T_a)
    for T_i, H_i in ((T_b, H_b), *more):
        H = H + H_i
        g = g + H_i @ se3_log(T_a_inv @ T_i)
    xi = np.linalg.lstsq(H, g, rcond=None)[0]
    return T_a @ se3_exp(xi)
