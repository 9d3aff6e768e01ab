"""Frame-to-model dense tracking against the ray-cast TSDF model, combined with sparse features.

Each frame: render the model from the initial guess, run Open3D's multi-scale RGB-D
odometry from the identity (input frame -> rendered model), compose with the guess,
then judge the result: fitness, jump from the guess, and the information matrix of
the point-to-plane problem, whose smallest eigen-directions flag degenerate
geometry (a white corridor leaves motion along its axis unconstrained).

Point-to-plane alignment barely sees motion along the surfaces in view, so under fast
rotation it trades rotation for translation. When enabled, ORB + PnP against the previous
frame (``slam.features``) gives a second estimate of the pose that pins down exactly that
image-plane motion; the reported pose is the information-weighted combination of both.
``information``, ``status`` and ``degenerate_directions`` stay those of the dense problem.
"""

from __future__ import annotations

import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor

import numpy as np
import numpy.typing as npt
import open3d as o3d
import open3d.core as o3c

from slam.config import TrackingConfig
from slam.features import FeatureEstimate, FeatureFrame, FeatureOdometry, fuse_poses
from slam.geometry import se3_exp, se3_log
from slam.mapping import RaycastImages, TsdfMap
from slam.types import CameraIntrinsics, InputError, RgbdFrame, TrackingResult

_OWN_MOTION_PASSES = 2

_METHODS = {
    "point-to-plane": o3d.t.pipelines.odometry.Method.PointToPlane,
    "intensity": o3d.t.pipelines.odometry.Method.Intensity,
    "hybrid": o3d.t.pipelines.odometry.Method.Hybrid,
}


def point_to_plane_information(
    depth_m: npt.NDArray[np.float32], K: CameraIntrinsics, stride: int = 4, sigma_m: float = 0.01
) -> tuple[npt.NDArray[np.float64], int]:
    """Information matrix (tx, ty, tz, rx, ry, rz) of point-to-plane alignment to a rendered depth map.

    Vertices come from ``depth_m`` (H, W) metres, normals from neighbouring vertices; each
    valid pixel on the ``stride`` grid contributes J^T J / sigma^2 with J = [n, p x n].
    Returns the matrix and the number of contributing points.
    """
    d = depth_m[::stride, ::stride].astype(np.float64)
    h, w = d.shape
    v, u = np.mgrid[0:h, 0:w]
    u = u * stride
    v = v * stride
    x = (u - K.cx) / K.fx * d
    y = (v - K.cy) / K.fy * d
    P = np.stack([x, y, d], axis=-1)
    du = P[1:-1, 2:] - P[1:-1, :-2]
    dv = P[2:, 1:-1] - P[:-2, 1:-1]
    n = np.cross(du, dv)
    p = P[1:-1, 1:-1]
    dd = d[1:-1, 1:-1]
    valid = (dd > 0) & (d[1:-1, 2:] > 0) & (d[1:-1, :-2] > 0) & (d[2:, 1:-1] > 0) & (d[:-2, 1:-1] > 0)
    # reject normals across depth discontinuities
    jump = np.maximum(np.abs(d[1:-1, 2:] - d[1:-1, :-2]), np.abs(d[2:, 1:-1] - d[:-2, 1:-1]))
    valid &= jump < 0.05 * dd * stride
    n = n[valid]
    p = p[valid]
    if len(n) == 0:
        return np.zeros((6, 6)), 0
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    J = np.hstack([n, np.cross(p, n)])
    return (J.T @ J) / (sigma_m**2), int(len(n))


def degeneracy(
    information: npt.NDArray[np.float64], n_points: int, sigma_m: float, threshold: float
) -> tuple[tuple[float, ...], npt.NDArray[np.float64]]:
    """Normalised eigenvalues (ascending) and the unit directions whose eigenvalue is below threshold.

    The matrix is normalised per point (times sigma^2), so a translation direction's
    eigenvalue is the share of surface normals along it (0 = unconstrained, 1 = all).
    """
    if n_points == 0:
        return (0.0,) * 6, np.eye(6)
    Hn = information * (sigma_m**2) / n_points
    vals, vecs = np.linalg.eigh(0.5 * (Hn + Hn.T))
    weak = vals < threshold
    return tuple(float(v) for v in vals), vecs[:, weak].T.copy()


def _rotation_deg(R: npt.NDArray[np.float64]) -> float:
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


class FrameToModelTracker:
    """Dense RGB-D tracking of a frame against the TSDF model, from an explicit initial guess."""

    def __init__(
        self,
        method: str = "point-to-plane",
        depth_max_m: float = 3.0,
        depth_diff_m: float = 0.07,
        depth_huber_m: float = 0.03,
        intensity_huber: float = 0.1,
        iterations: tuple[int, ...] = (6, 3, 1),
        min_fitness: float = 0.15,
        max_translation_m: float = 0.3,
        max_rotation_deg: float = 30.0,
        degeneracy_threshold: float = 0.003,
        information_stride: int = 4,
        depth_sigma_m: float = 0.01,
        features: FeatureOdometry | None = None,
        feature_weight: float = 1.0,
        feature_history: int = 1,
        colour_offset: bool = True,
        feature_keyframes: int = 0,
        feature_keyframe_angle_deg: float = 10.0,
        feature_keyframe_distance_m: float = 0.1,
        motion_prior_weight: float = 0.0,
        motion_prior_sigma_m: float = 0.01,
    ) -> None:
        if method not in _METHODS:
            raise InputError(f"unknown tracking method {method!r}; choose one of {', '.join(_METHODS)}")
        self.method = method
        self._method = _METHODS[method]
        self.uses_colour = method != "point-to-plane"
        self.depth_max_m = depth_max_m
        # A Huber delta at or above the outlier distance is plain least squares on the kept residuals, and
        # Open3D warns at every tracker then ("huber norm will degenerate to L2 norm"); just below it the
        # residuals between the two weigh at least 1 - 1e-6, the same least squares, and it does not warn
        self.loss = o3d.t.pipelines.odometry.OdometryLossParams(
            depth_diff_m, min(depth_huber_m, depth_diff_m * (1.0 - 1e-6)), intensity_huber
        )
        self.criteria = [o3d.t.pipelines.odometry.OdometryConvergenceCriteria(int(i)) for i in iterations]
        self.min_fitness = min_fitness
        self.max_translation_m = max_translation_m
        self.max_rotation_deg = max_rotation_deg
        self.degeneracy_threshold = degeneracy_threshold
        self.information_stride = information_stride
        self.depth_sigma_m = depth_sigma_m
        self.features = features
        self.feature_weight = feature_weight
        self._reference: tuple[FeatureFrame, npt.NDArray[np.float64]] | None = None
        # the last integrated frames' keypoints at their poses (the newest is ``_reference``): the
        # feature term matches against all of them, so a frame is tied to more than its predecessor
        self.feature_history = max(1, int(feature_history))
        self._history: deque[tuple[FeatureFrame, npt.NDArray[np.float64]]] = deque(maxlen=self.feature_history)
        self._pending: FeatureFrame | None = None
        # colour placed at its own time: the camera's velocity (right twist per second) from the last
        # two references moves the colour camera from the depth camera over the capture offset
        self.colour_offset = colour_offset
        self._velocity: npt.NDArray[np.float64] | None = None
        self._ref_time_ns: int | None = None
        self._history_lifted: deque[FeatureFrame] = deque(maxlen=self.feature_history)  # the references lifted at their colour time
        self._offset_votes = [0.0, 0.0]  # squared disagreement with the dense term: stamps not / taken as capture times
        self._offset_frames = 0
        self.offset_trusted = False  # whether the colour and depth stamps are being taken as the capture times
        self._offset_s = 0.0  # the frame being tracked's colour-depth offset
        self._A_used = np.eye(4)  # T_depth_colour the feature term's estimate with the offset was moved by
        self._interval_s = 0.0  # depth time of the frame being tracked minus the reference's
        # the local map of the feature term: keypoints of earlier references kept at their poses, one
        # per region of view; the frame is also matched against the ones near its guess, so a camera
        # that comes back to a view is tied to where the map had it, not only to its last frames
        self.feature_keyframes = int(feature_keyframes)
        self.keyframe_angle_deg = feature_keyframe_angle_deg
        self.keyframe_distance_m = feature_keyframe_distance_m
        self._anchors: list[tuple[FeatureFrame, npt.NDArray[np.float64], FeatureFrame]] = []  # plain, pose, lifted
        self.max_anchors = 400
        # the motion prior's guess as a third term of the combination (``_prior_term``)
        self.motion_prior_weight = motion_prior_weight
        self.motion_prior_sigma_m = motion_prior_sigma_m
        self.last_feature_estimate: FeatureEstimate | None = None
        self._worker: ThreadPoolExecutor | None = None  # the feature term runs beside the dense one

    @classmethod
    def from_config(cls, cfg: TrackingConfig) -> "FrameToModelTracker":
        return cls(
            cfg.method,
            cfg.depth_max_m,
            cfg.depth_diff_m,
            cfg.depth_huber_m,
            cfg.intensity_huber,
            tuple(cfg.iterations),
            cfg.min_fitness,
            cfg.max_translation_m,
            cfg.max_rotation_deg,
            cfg.degeneracy_threshold,
            max(1, round(cfg.information_stride * cfg.scale)),
            cfg.depth_sigma_m,
            FeatureOdometry(cfg.feature_count, cfg.feature_ransac_px, min_inliers=cfg.feature_min_inliers,
                            depth_max_m=cfg.depth_max_m, matcher=cfg.feature_matcher) if cfg.features else None,
            cfg.feature_weight,
            cfg.feature_history,
            cfg.colour_offset,
            cfg.feature_keyframes,
            cfg.feature_keyframe_angle_deg,
            cfg.feature_keyframe_distance_m,
            cfg.motion_prior_weight,
            cfg.motion_prior_sigma_m,
        )

    def extract_features(self, frame: RgbdFrame) -> FeatureFrame | None:
        """The feature term's keypoints of a prepared full-resolution frame (None without the term).

        Reads nothing of the tracker's state, so it may run on another thread ahead of
        :meth:`track`; hand the result over with :meth:`use_features`.
        """
        if self.features is None:
            return None
        depth_m = np.asarray(frame.depth, dtype=np.float32) / np.float32(frame.depth_scale)
        return self.features.extract(frame.colour, depth_m, frame.intrinsics, frame.stamp_ns)

    def use_features(self, features: FeatureFrame | None) -> None:
        """Keypoints extracted ahead (:meth:`extract_features`) for the frame about to be tracked."""
        if features is not None:
            self._pending = features

    def _extract(self, frame: RgbdFrame) -> FeatureFrame | None:
        if self.features is None:
            return None
        if self._pending is not None and self._pending.stamp_ns == frame.stamp_ns:
            return self._pending
        self._pending = self.extract_features(frame)
        return self._pending

    def _colour_motion(self, frame: RgbdFrame) -> npt.NDArray[np.float64]:
        """T_depth_colour of ``frame``: the motion over its colour-depth capture offset at the
        current velocity (identity when captured together, or without a velocity yet)."""
        dt = frame.colour_offset_s
        if not self.colour_offset or dt == 0.0 or self._velocity is None:
            return np.eye(4)
        return se3_exp(self._velocity * dt)

    def _near_anchors(self, T_guess: npt.NDArray[np.float64]) -> list[tuple[FeatureFrame, npt.NDArray[np.float64], FeatureFrame]]:
        """Up to ``feature_keyframes`` local-map references whose view is near the guess (optical
        axes within 2x the keyframe angle, centres within 3x the distance), nearest first, none of
        them already among the last references."""
        if self.feature_keyframes <= 0 or not self._anchors:
            return []
        recent = {f.stamp_ns for f, _ in self._history}
        P = np.stack([a[1][:3, 3] for a in self._anchors])
        Z = np.stack([a[1][:3, 2] for a in self._anchors])
        d = np.linalg.norm(P - T_guess[:3, 3], axis=1)
        ang = np.degrees(np.arccos(np.clip(Z @ T_guess[:3, 2], -1.0, 1.0)))
        score = d / self.keyframe_distance_m + ang / self.keyframe_angle_deg
        out = []
        for i in np.argsort(score, kind="stable"):
            if d[i] > 3 * self.keyframe_distance_m or ang[i] > 2 * self.keyframe_angle_deg:
                continue
            if self._anchors[i][0].stamp_ns in recent:
                continue
            out.append(self._anchors[i])
            if len(out) >= self.feature_keyframes:
                break
        return out

    def _start_features(
        self, frame: RgbdFrame | None, T_guess: npt.NDArray[np.float64]
    ) -> "Future[tuple[FeatureEstimate | None, FeatureEstimate | None]] | None":
        """Match and PnP of the frame against the reference, on a worker thread while the dense
        term runs (OpenCV releases the interpreter lock; Open3D's kernels use the other core).
        The optical-flow matcher starts from the prior's guess of the relative pose.

        Two estimates when colour and depth were stamped apart: with the stamps taken as capture
        times (keypoints lifted along their colour rays, the colour pose moved to the depth time)
        and without; :meth:`_track` keeps the one the dense term has agreed with so far."""
        if frame is None or self.features is None or self._reference is None:
            return None
        cur = self._extract(frame)
        if cur is None:
            return None
        ref, T_world_ref = self._reference
        if self._worker is None:
            self._worker = ThreadPoolExecutor(1, thread_name_prefix="features")
        A = self._colour_motion(frame)  # T_depth_colour of this frame (identity: captured together, or no velocity)
        self._A_used = A
        self._interval_s = 0.0 if self._ref_time_ns is None else (frame.depth_time_ns - self._ref_time_ns) / 1e9
        apart = abs(frame.colour_offset_s) >= 0.002 and not np.array_equal(A, np.eye(4))  # below 2 ms: the same pose
        A_inv = np.linalg.inv(A)
        features, K = self.features, frame.intrinsics
        near = self._near_anchors(T_guess) if features.matcher == "orb" else []
        if (len(self._history) > 1 or near) and features.matcher == "orb":
            refs = list(self._history) + [(f, T) for f, T, _ in near]
            refs_lifted = [(fl, T) for fl, (_, T) in zip(self._history_lifted, self._history)] + [(fl, T) for _, T, fl in near]

            def in_ref(est: FeatureEstimate | None, M: npt.NDArray[np.float64]) -> FeatureEstimate | None:
                if est is None:
                    return None  # the world pose, expressed in the newest reference as the single-reference term
                return FeatureEstimate(np.linalg.inv(T_world_ref) @ est.T_ref_cur @ M, est.information, est.inliers,
                                       est.matches, est.rms_px)

            def against_history() -> tuple[FeatureEstimate | None, FeatureEstimate | None]:
                e0 = in_ref(features.pose_against(refs, cur, K), np.eye(4))
                return e0, in_ref(features.pose_against(refs_lifted, cur, K), A_inv) if apart else None

            return self._worker.submit(against_history)
        guess_rel = np.linalg.inv(T_world_ref) @ T_guess
        ref_lifted = self._history_lifted[-1] if self._history_lifted else ref

        def against_reference() -> tuple[FeatureEstimate | None, FeatureEstimate | None]:
            e0 = features.relative_pose(ref, cur, K, guess_rel)
            if not apart:
                return e0, None
            e1 = features.relative_pose(ref_lifted, cur, K, guess_rel @ A)
            return e0, None if e1 is None else FeatureEstimate(e1.T_ref_cur @ A_inv, e1.information, e1.inliers, e1.matches, e1.rms_px)

        return self._worker.submit(against_reference)

    def _choose(
        self, e0: FeatureEstimate | None, e1: FeatureEstimate | None, T_dense: npt.NDArray[np.float64], offset_s: float
    ) -> FeatureEstimate | None:
        """Of the estimates without and with the capture offset, the one of the hypothesis the dense
        term (depth alone, blind to colour's timing) has agreed with more over the frames so far;
        the stamps are trusted as capture times once they have won over at least 3 frames stamped 2 ms
        or more apart (on TUM fr1's real stamps they lose: there the offset follows a three-frame
        pattern of 0, 0 and about -11 ms, not a capture time)."""
        if e1 is None or e0 is None or self._reference is None:
            return e0 if e1 is None else e1
        if abs(offset_s) >= 0.002:  # a vote only where the two hypotheses differ (2 ms at 1 rad/s: 0.1 deg)
            T_ref = self._reference[1]
            d = [np.degrees(np.linalg.norm(se3_log(np.linalg.inv(T_dense) @ T_ref @ e.T_ref_cur)[3:])) for e in (e0, e1)]
            self._offset_votes[0] += d[0] ** 2
            self._offset_votes[1] += d[1] ** 2
            self._offset_frames += 1
            self.offset_trusted = bool(self._offset_frames >= 3 and self._offset_votes[1] < self._offset_votes[0])
        return e1 if self.offset_trusted else e0

    def set_reference(self, T_world_camera: npt.NDArray[np.float64], frame: RgbdFrame | None = None) -> None:
        """The frame just integrated at ``T_world_camera`` becomes the reference of the next frame's feature term.

        ``frame`` (prepared, full resolution) is needed when it was not passed to :meth:`track`.
        """
        if self.features is None:
            return
        f = self._extract(frame) if frame is not None else self._pending
        T = np.asarray(T_world_camera, dtype=np.float64).copy()
        if frame is not None:
            t = frame.depth_time_ns
            if self._reference is not None and self._ref_time_ns is not None and 0 < t - self._ref_time_ns < 200_000_000:
                self._velocity = se3_log(np.linalg.inv(self._reference[1]) @ T) / ((t - self._ref_time_ns) / 1e9)
            else:
                self._velocity = None
            self._ref_time_ns = t
        lifted = f
        if frame is not None and f is not None and frame.colour_offset_s != 0.0 and self.colour_offset and self._velocity is not None:
            depth_m = np.asarray(frame.depth, dtype=np.float32) / np.float32(frame.depth_scale)
            lifted = self.features.lift_in_depth_frame(f, depth_m, frame.intrinsics, self._colour_motion(frame))
        self._reference = None if f is None else (f, T)
        if self._reference is None or lifted is None:
            self._history.clear()
            self._history_lifted.clear()
        else:
            self._history.append(self._reference)
            self._history_lifted.append(lifted)
            self._add_anchor(self._reference, lifted)

    def _add_anchor(self, ref: tuple[FeatureFrame, npt.NDArray[np.float64]], lifted: FeatureFrame) -> None:
        """Keep ``ref`` in the local map when no kept reference views its region (keyframe angle and distance)."""
        if self.feature_keyframes <= 0 or len(ref[0]) < self.features.min_inliers:  # type: ignore[union-attr]
            return
        T = ref[1]
        if self._anchors:
            P = np.stack([a[1][:3, 3] for a in self._anchors])
            Z = np.stack([a[1][:3, 2] for a in self._anchors])
            d = np.linalg.norm(P - T[:3, 3], axis=1)
            ang = np.degrees(np.arccos(np.clip(Z @ T[:3, 2], -1.0, 1.0)))
            if np.any((d < self.keyframe_distance_m) & (ang < self.keyframe_angle_deg)):
                return
        f = ref[0]
        self._anchors.append((FeatureFrame(f.pixels, f.descriptors, f.points, f.stamp_ns, None), T,
                              FeatureFrame(lifted.pixels, lifted.descriptors, lifted.points, lifted.stamp_ns, None)))
        if len(self._anchors) > self.max_anchors:
            self._anchors.pop(0)

    def track(
        self,
        stamp_ns: int,
        depth: o3d.t.geometry.Image,
        colour: o3d.t.geometry.Image,
        intrinsics: CameraIntrinsics,
        tsdf: TsdfMap,
        T_guess: npt.NDArray[np.float64],
        depth_scale: float,
        frame: RgbdFrame | None = None,
    ) -> TrackingResult:
        """Track one frame (uint16 depth at depth_scale, colour uint8, at ``intrinsics``' size) from ``T_guess``.

        ``frame``: the same frame prepared at full resolution, for the feature term (when enabled).
        """
        t0 = time.perf_counter()
        self.last_feature_estimate = None
        T_guess = np.asarray(T_guess, dtype=np.float64)
        if not np.all(np.isfinite(T_guess)):
            raise InputError("tracking's initial guess contains NaN; the motion prior diverged")
        pending = self._start_features(frame, T_guess)
        self._offset_s = frame.colour_offset_s if frame is not None else 0.0
        try:
            return self._track(stamp_ns, depth, colour, intrinsics, tsdf, T_guess, depth_scale, pending, t0)
        finally:
            if pending is not None:
                pending.cancel()

    def _track(
        self,
        stamp_ns: int,
        depth: o3d.t.geometry.Image,
        colour: o3d.t.geometry.Image,
        intrinsics: CameraIntrinsics,
        tsdf: TsdfMap,
        T_guess: npt.NDArray[np.float64],
        depth_scale: float,
        pending: "Future[FeatureEstimate | None] | None",
        t0: float,
    ) -> TrackingResult:
        model: RaycastImages = tsdf.raycast(intrinsics, T_guess, depth_scale, colour=self.uses_colour)
        if self.uses_colour and colour.dtype == o3c.uint8:
            colour = colour.to(o3c.float32, False, 1.0 / 255.0)  # the model's colour is in [0, 1]
        source = o3d.t.geometry.RGBDImage(colour, depth)
        target = o3d.t.geometry.RGBDImage(model.colour if self.uses_colour else colour, model.depth)
        K = o3c.Tensor(intrinsics.matrix, dtype=o3c.float64)
        odometry = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale
        try:
            r = odometry(source, target, K, o3c.Tensor(np.eye(4), dtype=o3c.float64), depth_scale,
                         self.depth_max_m, self.criteria, self._method, self.loss)
        except RuntimeError:
            return self._lost(stamp_ns, T_guess, t0)
        delta = r.transformation.cpu().numpy()
        fitness, rmse = float(r.fitness), float(r.inlier_rmse)
        if (
            not np.all(np.isfinite(delta))
            or fitness < self.min_fitness
            or self._jump_too_large(delta)
        ):
            return self._lost(stamp_ns, T_guess, t0, fitness, rmse)
        model_depth = model.depth.as_tensor().cpu().numpy().reshape(intrinsics.height, intrinsics.width) / depth_scale
        info, n = point_to_plane_information(model_depth, intrinsics, self.information_stride, self.depth_sigma_m)
        eig, weak = degeneracy(info, n, self.depth_sigma_m, self.degeneracy_threshold)
        T = T_guess @ delta
        if pending is not None and self._reference is not None:
            T_world_ref = self._reference[1]
            e0, e1 = pending.result()
            est = self._choose(e0, e1, T, self._offset_s)
            T_feature = None if est is None else T_world_ref @ est.T_ref_cur
            if T_feature is not None and self._jump_too_large(np.linalg.inv(T) @ T_feature):
                # a gross mismatch: repeated texture fools the features, or the dense term slid along a
                # direction the geometry leaves free (a plain wall); the one nearer the motion prior is kept
                if sum(self._jump(np.linalg.inv(T_guess) @ T_feature)) < sum(self._jump(delta)):
                    T = T_feature
                est = None
            self.last_feature_estimate = est
            if est is not None:
                T_dense, H = T, self.feature_weight * est.information
                prior = self._prior_term(T_guess, self._interval_s)
                T = fuse_poses(T_dense, info, T_feature, H, *prior)
                if est is e1 and 0.0 < self._interval_s <= 0.1:
                    T, T_feature = self._on_own_motion(T_dense, info, T_world_ref, est.T_ref_cur @ self._A_used, H, T, prior)
        return TrackingResult(
            stamp_ns=stamp_ns,
            T_world_camera=T,
            T_initial_guess=T_guess,
            fitness=fitness,
            inlier_rmse=rmse,
            information=info,
            status="degenerate" if len(weak) else "ok",
            min_eigenvalues=eig,
            degenerate_directions=weak,
            seconds=time.perf_counter() - t0,
        )

    def _on_own_motion(
        self, T_dense: npt.NDArray[np.float64], info: npt.NDArray[np.float64], T_world_ref: npt.NDArray[np.float64],
        C_ref: npt.NDArray[np.float64], H: npt.NDArray[np.float64], T: npt.NDArray[np.float64],
        prior: "list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]]",
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        """The fused pose, and the feature term's, with the colour camera placed by this frame's own motion.

        The feature term measures the colour camera (``C_ref``: its pose in the reference); the
        depth camera is that moved over the capture offset. The previous interval's velocity
        misses the hand's acceleration (0.13 deg median over 11 ms at 1.2 rad/s, with exact poses),
        and the dense term's coupling of rotation and translation turns that into millimetres, so
        the motion is taken from the reference to this frame's fused pose instead (the colour
        instant lies inside that interval when colour is captured first) and the fusion redone:
        each pass divides the error of the offset's motion by about interval / offset. What is left
        is the acceleration within the interval (tests/slam/test_features.py: 0.42 -> 0.18 deg)."""
        for _ in range(_OWN_MOTION_PASSES):
            twist = se3_log(np.linalg.inv(T_world_ref) @ T) / self._interval_s
            A = se3_exp(twist * self._offset_s)
            T_feature = T_world_ref @ C_ref @ np.linalg.inv(A)
            T = fuse_poses(T_dense, info, T_feature, H, *prior)
        return T, T_feature

    def _prior_term(
        self, T_guess: npt.NDArray[np.float64], interval_s: float
    ) -> "list[tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]]":
        """The motion prior's translation as a term of the combination of the dense and feature poses.

        Each of the two is firm where the other is weak, but where both are firm in nearly the same
        direction with a small disagreement, their information-weighted mean slides far along the
        direction both leave free, a rotation traded for a translation (a degree and centimetres, with
        both estimates within millimetres: docs/ACCURACY.md, fifth pass). A camera's translation
        changes slowly from frame to frame, so the constant-velocity guess's translation holds that
        direction; its rotation, which the hand changes fast, is left to the measurements. The
        guess's error grows with the square of the interval since the reference (``interval_s``); its information is weighed by
        ``motion_prior_weight`` against theirs, which are overconfident by about as much."""
        if self.motion_prior_weight <= 0.0:
            return []
        k = max(interval_s * 30.0, 1.0) ** 2  # intervals of 1/30 s
        H = np.zeros((6, 6))
        H[:3, :3] = np.eye(3) * self.motion_prior_weight / (k * self.motion_prior_sigma_m) ** 2
        return [(np.asarray(T_guess, dtype=np.float64), H)]

    def _jump(self, delta: npt.NDArray[np.float64]) -> tuple[float, float]:
        """A motion's translation and rotation, each in units of the largest jump allowed."""
        return float(np.linalg.norm(delta[:3, 3])) / self.max_translation_m, _rotation_deg(delta[:3, :3]) / self.max_rotation_deg

    def _jump_too_large(self, delta: npt.NDArray[np.float64]) -> bool:
        return max(self._jump(delta)) > 1.0

    def _lost(self, stamp_ns: int, T_guess: np.ndarray, t0: float, fitness: float = 0.0, rmse: float = 0.0) -> TrackingResult:
        return TrackingResult(
            stamp_ns=stamp_ns,
            T_world_camera=T_guess,
            T_initial_guess=T_guess,
            fitness=fitness,
            inlier_rmse=rmse,
            information=np.zeros((6, 6)),
            status="lost",
            seconds=time.perf_counter() - t0,
        )
