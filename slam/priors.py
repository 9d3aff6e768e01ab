"""Motion priors that use wheel odometry, IMU and external poses (see ``slam.motion.MotionPrior``).

* :class:`FusedPrior`  -- the error-state EKF of ``slam.fusion``: ``predict`` is the filter's
  predicted camera pose (tracking's initial guess), ``correct`` feeds the visual relative
  pose and returns the fused camera pose, the pose the frame is integrated with.
* :class:`WheelPrior`  -- dead reckoning alone; vision is ignored.
* :class:`GravityAidedPrior` -- a hand-held camera with an accelerometer: vision's pose with
  roll and pitch levelled towards gravity.
* :class:`ThesisPrior` -- the original thesis's method: three independent 1-D Kalman filters
  on x, y and yaw, the fused pose forced into mapping every N frames.

Late data (a sample older than the filter's time) and wheel travel that was extrapolated
because the next tick sample had not arrived yet are handled by re-filtering: the prior
keeps a checkpoint of the filter after each of the last ``history_frames`` frames with that
frame's visual measurement, rolls back to the newest checkpoint before the late sample and
replays. Poses already returned (integrated into the map) are not changed; only the
current estimate benefits. Samples older than the history are dropped and counted.

A recording knows the samples after a frame as well: :class:`FusedPrior` says so
(``lookahead_samples``), and ``MappingPipeline.run`` hands it the first wheel and IMU sample
after each frame before the frame, so the filter interpolates the travel to the frame's time
instead of extrapolating it and re-filtering the frame when the next sample arrives. A live
source delivers what it has, and a late sample takes the re-filtering path. The stats say
how many frames were re-filtered (``refiltered_frames``, in ``replays`` roll-backs).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from filterpy.kalman import KalmanFilter

from slam.fusion import GRAVITY as GRAVITY_M_S2
from slam.fusion import UNTAGGED, FilterState, FusionConfig, FusionFilter
from slam.geometry import make_T, so3_exp, transform_or_identity
from slam.motion import ConstantVelocityPrior
from slam.sync import ImuBuffer, SensorSync
from slam.types import ImuSample, InputError, PoseStamped, TrackingResult, WheelTicks
from slam.wheel_odometry import WheelCalibration, planar_step

_CV_STEP_NS = 20_000_000  # longest constant-velocity step when no wheel data covers an interval


@dataclass
class _FrameRecord:
    stamp_ns: int
    delta: npt.NDArray[np.float64] | None  # inv(T_reference_integrated) @ T_tracked, camera frame
    information: npt.NDArray[np.float64] | None
    degenerate: npt.NDArray[np.float64] | None
    state_after: FilterState | None = None
    new_reference: bool = True
    keyframe_id: int = UNTAGGED
    anchors: dict[int, float] | None = None
    T_integrated: npt.NDArray[np.float64] | None = None  # camera pose returned for mapping


class _PriorCounters:
    def __init__(self) -> None:
        self.frames = 0
        self.lost_frames = 0  # frames integrated with no measurement from any sensor
        self.tracking_lost = 0  # frames where tracking reported lost
        self.rejected = 0  # visual updates refused by the gate or without constrained directions
        self.lost_spans: list[tuple[int, int]] = []  # (first, last) frame index of tracking-lost/rejected runs

    def mark_visual_failure(self, index: int) -> None:
        if self.lost_spans and self.lost_spans[-1][1] == index - 1:
            self.lost_spans[-1] = (self.lost_spans[-1][0], index)
        else:
            self.lost_spans.append((index, index))

    def as_dict(self) -> dict:
        return {
            "frames": self.frames,
            "lost_frames": self.lost_frames,
            "tracking_lost_frames": self.tracking_lost,
            "rejected_visual_updates": self.rejected,
            "lost_spans": [list(s) for s in self.lost_spans],
        }


class FusedPrior:
    """The fusion filter behind the ``MotionPrior`` protocol."""

    name = "fused"
    # the first wheel and IMU sample after a frame are wanted before it where the source has them
    # (``MappingPipeline.run``): the filter interpolates to the frame instead of extrapolating
    lookahead_samples = True

    def __init__(
        self,
        calibration: WheelCalibration | None = None,
        T_base_camera: npt.NDArray[np.float64] | None = None,
        T_base_imu: npt.NDArray[np.float64] | None = None,
        T_world_camera0: npt.NDArray[np.float64] | None = None,
        config: FusionConfig | None = None,
        frames: dict[str, npt.NDArray[np.float64]] | None = None,
        use_wheels: bool = True,
        use_gyro: bool = True,
        use_accel: bool = True,
        use_vision: bool = True,
        history_frames: int = 30,
        keyframe_distance_m: float = 0.5,
        keyframe_angle_deg: float = 15.0,
        keyframe_frames: int = 30,
        visual_at_keyframes_only: bool = False,
        visual_increments: bool = False,
    ) -> None:
        self.calibration = calibration or WheelCalibration()
        self.T_base_camera = transform_or_identity(T_base_camera)
        self.T_base_imu = transform_or_identity(T_base_imu)
        self.T_world_camera0 = transform_or_identity(T_world_camera0)
        self.config = config or FusionConfig(wheel_noise_per_sqrt_m=self.calibration.noise_per_sqrt_m)
        # named frames external poses may be given in: T_world_frame
        self.frames = {"world": np.eye(4), "map": np.eye(4)}
        self.frames.update({k: np.asarray(v, dtype=np.float64) for k, v in (frames or {}).items()})
        self.use_wheels, self.use_gyro, self.use_accel, self.use_vision = use_wheels, use_gyro, use_accel, use_vision
        self.keyframe_distance_m, self.keyframe_angle_rad = keyframe_distance_m, math.radians(keyframe_angle_deg)
        self.keyframe_frames = keyframe_frames
        # Each frame's tracked pose is measured against the same reference's map, so successive
        # measurements share the tracker's bias against that map (millimetres, constant while the
        # view is); used every frame they would count it dozens of times. With wheels, use one
        # measurement per keyframe interval, the one that opens the next keyframe.
        self.visual_at_keyframes_only = visual_at_keyframes_only
        # visual_increments: measure the motion between the tracked poses of the reference frame
        # and of this one instead of the tracked pose against the pose the reference was
        # integrated with. Both tracked poses are aligned to the same stretch of map, so an error of
        # that map against the world cancels and the increment measures the rig's motion; the
        # estimate is then no longer pulled towards the map, which made the simulated corridor's
        # fused run worse, so it is off by default. Without a tracked pose at the reference (lost
        # or rejected there) the integrated pose is used.
        self.visual_increments = visual_increments
        self._T_reference_tracked: npt.NDArray[np.float64] | None = None
        self.sync = SensorSync()
        self.filter: FusionFilter | None = None
        self._frames_since_reference = 0
        self.counters = _PriorCounters()
        self._history: deque[_FrameRecord] = deque(maxlen=max(2, history_frames))
        self._dirty_ns: int | None = None
        self._wheel_gap_ns: int | None = None
        self._imu_gap_ns: int | None = None
        self._frame_start_ns: int | None = None
        self._had_source = False
        self._T_reference: npt.NDArray[np.float64] | None = None
        self._ground_height_m: float | None = None  # base height at the start, for the flat-floor constraint
        self.dropped_late = 0
        self.refiltered_frames = 0  # frames filtered again after late data or an extrapolated gap
        self.replays = 0  # roll-backs to a checkpoint that re-filtered them
        self.scale_history: list[tuple[int, float, float, float]] = []  # (stamp, s, k, bg_z)
        self._keyframe_count = 0

    # -- input -----------------------------------------------------------------------------
    def _mark_late(self, stamp_ns: int) -> None:
        if self._history and stamp_ns < self._history[0].stamp_ns:
            self.dropped_late += 1
            return
        self._dirty_ns = stamp_ns if self._dirty_ns is None else min(self._dirty_ns, stamp_ns)

    def add_wheel_ticks(self, ticks: WheelTicks) -> None:
        if self.sync.add_wheel_ticks(ticks):
            self._mark_late(ticks.stamp_ns)
        elif self._wheel_gap_ns is not None and ticks.stamp_ns > self._wheel_gap_ns:
            self._mark_late(self._wheel_gap_ns)
            self._wheel_gap_ns = None

    def add_imu(self, sample: ImuSample) -> None:
        if self.sync.add_imu(sample):
            self._mark_late(sample.stamp_ns)
        elif self._imu_gap_ns is not None and sample.stamp_ns > self._imu_gap_ns:
            self._mark_late(self._imu_gap_ns)
            self._imu_gap_ns = None

    def add_pose(self, pose: PoseStamped) -> None:
        if pose.frame_id not in self.frames:
            raise InputError(
                f"external pose in unknown frame {pose.frame_id!r}; known: {sorted(self.frames)}. "
                "Pass frames={name: T_world_frame} to FusedPrior"
            )
        self._child_transform(pose.child_frame_id)
        if self.sync.add_pose(pose):
            self._mark_late(pose.stamp_ns)

    def _child_transform(self, child: str) -> npt.NDArray[np.float64]:
        if child in ("camera", "camera_link", "camera_optical"):
            return self.T_base_camera
        if child in ("base_link", "base"):
            return np.eye(4)
        if child == "imu":
            return self.T_base_imu
        raise InputError(f"external pose of unknown child frame {child!r}; use camera, base_link or imu")

    # -- filter time -----------------------------------------------------------------------
    def _propagate_to(self, t1: int) -> None:
        f = self.filter
        assert f is not None
        t0 = f.t_ns
        if t1 <= t0:
            return
        t = t0
        if self.use_wheels:
            steps = self.sync.wheels.steps(t0, t1)
            if not steps and len(self.sync.wheels):
                newest = self.sync.wheels.newest_ns
                if newest is not None and t0 < newest < t1:
                    steps = self.sync.wheels.steps(t0, newest)
            if steps:
                self._had_source = True
            mpl, mpr = self.calibration.metres_per_tick_left, self.calibration.metres_per_tick_right
            for st in steps:
                f.predict_wheels(st.t1_ns, st.left_ticks * mpl, st.right_ticks * mpr, self._gyro(st.t0_ns, st.t1_ns))
                t = st.t1_ns
            if steps and t < t1:  # the next tick sample has not arrived: extrapolate now, re-filter when it does
                self._wheel_gap_ns = t if self._wheel_gap_ns is None else min(self._wheel_gap_ns, t)
        while t < t1:
            t_next = min(t1, t + _CV_STEP_NS)
            f.predict_constant_velocity(t_next, self._gyro(t, t_next))
            t = t_next

    def _gyro(self, t0: int, t1: int) -> npt.NDArray[np.float64] | None:
        if not self.use_gyro or not len(self.sync.imu):
            return None
        g = self.sync.imu.gyro_integral(t0, t1)
        if g is None:
            oldest, newest = self.sync.imu.oldest_ns, self.sync.imu.newest_ns
            if oldest is not None and newest is not None and oldest <= t0 and newest < t1:
                self._imu_gap_ns = t0 if self._imu_gap_ns is None else min(self._imu_gap_ns, t0)
            return None
        return self.T_base_imu[:3, :3] @ g

    def _advance(self, t1: int) -> None:
        """Process external poses in (filter time, t1] in order, then predict to t1 and use gravity."""
        f = self.filter
        assert f is not None
        t_start = f.t_ns
        for pose in self.sync.poses.between(f.t_ns, t1):
            self._propagate_to(pose.stamp_ns)
            T_w = self.frames[pose.frame_id] @ pose.T_frame_child
            rep = f.update_pose(T_w, pose.covariance, self._child_transform(pose.child_frame_id))
            self._had_source |= rep.accepted
        self._propagate_to(t1)
        if self.use_accel and len(self.sync.imu):
            m = self.sync.imu.mean_accel(t_start, t1)
            if m is not None:
                f.update_gravity(m[0], m[1])
        if self.use_wheels and self.config.planar_ground and self._ground_height_m is not None:
            f.update_ground(self._ground_height_m)
        self.sync.filter_time_ns = f.t_ns

    def _replay(self) -> None:
        """Roll back to the newest checkpoint before the late data and re-filter the frames after it."""
        t_late = self._dirty_ns
        self._dirty_ns = None
        if t_late is None or self.filter is None:
            return
        records = list(self._history)
        base = None
        for i in range(len(records) - 1, -1, -1):
            if records[i].stamp_ns < t_late and records[i].state_after is not None:
                base = i
                break
        if base is None:
            return
        self.filter.restore(records[base].state_after)  # type: ignore[arg-type]
        self.replays += 1
        self.refiltered_frames += len(records) - base - 1
        for rec in records[base + 1 :]:
            self._advance(rec.stamp_ns)
            if rec.delta is not None and rec.information is not None:
                # accepted when it arrived: re-apply it, not re-judge it against a slightly different prediction
                self.filter.update_relative_camera(rec.delta, rec.information, rec.degenerate, gate=False, anchors=rec.anchors)
            self.filter.relax_map_offset()
            if rec.new_reference:
                # the map holds this keyframe at the pose returned then, not at the re-filtered one
                T_int = None if rec.T_integrated is None else rec.T_integrated @ np.linalg.inv(self.T_base_camera)
                self.filter.set_reference(rec.keyframe_id, T_int)
            rec.state_after = self.filter.checkpoint()

    # -- MotionPrior -----------------------------------------------------------------------
    @property
    def pose_measured(self) -> bool:
        """Whether the pose ``correct`` returned for the last frame rests on a measurement (wheel
        travel, an accepted visual update or an outside pose) rather than on constant velocity
        alone: a frame vision lost is then integrated at it (``MappingPipeline.process``)."""
        return self._had_source

    def predict(self, stamp_ns: int) -> npt.NDArray[np.float64]:
        if self.filter is None:
            self.filter = FusionFilter(
                self.T_world_camera0 @ np.linalg.inv(self.T_base_camera), stamp_ns, self.calibration.track_width_m,
                self.T_base_camera, self.T_base_imu, self.config,
            )
            self.sync.filter_time_ns = stamp_ns
            self._ground_height_m = float(self.filter.T_world_base[2, 3])
            self._history.append(_FrameRecord(stamp_ns, None, None, None, None))
            self._had_source = True
            return self.filter.T_world_camera
        if stamp_ns < self.filter.t_ns:
            raise InputError(f"frames must come in time order ({stamp_ns} < {self.filter.t_ns} ns)")
        if self._dirty_ns is not None:
            self._replay()
        if self._history and self._history[-1].state_after is None and self._history[-1].stamp_ns == stamp_ns:
            return self.filter.T_map_camera
        self._had_source = False
        self._advance(stamp_ns)
        self._history.append(_FrameRecord(stamp_ns, None, None, None, None))
        return self.filter.T_map_camera  # tracking's guess, in the frame of the map it tracks against

    def correct(self, result: TrackingResult) -> npt.NDArray[np.float64]:
        f = self.filter
        if f is None:
            self.predict(result.stamp_ns)
            f = self.filter
        assert f is not None
        rec = self._history[-1]
        idx = self.counters.frames
        if result.status == "first" or self._T_reference is None:
            self._had_source = True
        elif self.use_vision and result.ok and self.visual_at_keyframes_only and not self._is_keyframe(f.T_world_camera):
            pass  # between keyframes the wheels carry the pose; see ``visual_at_keyframes_only``
        elif self.use_vision and result.ok and self._T_reference is not None:
            T_from = self._T_reference_tracked if self._T_reference_tracked is not None else self._T_reference
            delta = np.linalg.inv(T_from) @ np.asarray(result.T_world_camera, dtype=np.float64)
            rep = f.update_relative_camera(delta, result.information, result.degenerate_directions, anchors=result.map_anchors)
            if rep.accepted:
                rec.delta, rec.information, rec.degenerate = delta, np.array(result.information), result.degenerate_directions
                rec.anchors = result.map_anchors
                self._had_source = True
            else:
                self.counters.rejected += 1
                self.counters.mark_visual_failure(idx)
        elif self.use_vision:
            self.counters.tracking_lost += 1
            self.counters.mark_visual_failure(idx)
        if not self._had_source:
            self.counters.lost_frames += 1
        f.relax_map_offset()
        T = f.T_map_camera  # integrated where the map has this frame (``FusionFilter.T_map_camera``)
        rec.T_integrated = T.copy()
        rec.new_reference = self._is_keyframe(T) or rec.delta is not None
        if rec.new_reference:
            self._keyframe_count += 1
            rec.keyframe_id = self._keyframe_count
            f.set_reference(rec.keyframe_id)
            self._T_reference = T.copy()
            tracked = result.status == "first" or rec.delta is not None
            self._T_reference_tracked = (
                np.array(result.T_world_camera, dtype=np.float64) if self.visual_increments and tracked else None
            )
            self._frames_since_reference = 0
        self._frames_since_reference += 1
        rec.state_after = f.checkpoint()
        self.counters.frames += 1
        self.scale_history.append((result.stamp_ns, f.wheel_scale, f.track_scale, float(f.gyro_bias[2])))
        return T

    @property
    def keyframe_id(self) -> int | None:
        """Id of the newest keyframe, for tagging the map parts a frame adds (``slam.anchors``);
        None when the filter keeps a single clone and has no use for them."""
        if self.filter is None or self.filter.K == 1 or not self.use_vision:
            return None
        return self._keyframe_count

    def _is_keyframe(self, T: npt.NDArray[np.float64]) -> bool:
        """A new reference once the camera has moved or turned enough, or after enough frames."""
        if self._T_reference is None or self._frames_since_reference >= self.keyframe_frames:
            return True
        D = np.linalg.inv(self._T_reference) @ T
        angle = math.acos(max(-1.0, min(1.0, 0.5 * (np.trace(D[:3, :3]) - 1.0))))
        return bool(np.linalg.norm(D[:3, 3]) > self.keyframe_distance_m or angle > self.keyframe_angle_rad)

    def stats(self) -> dict:
        d = self.counters.as_dict()
        if self.filter is not None:
            d.update(
                wheel_scale=self.filter.wheel_scale,
                track_scale=self.filter.track_scale,
                gyro_bias_rad_s=self.filter.gyro_bias.tolist(),
                wheel_scale_sigma=float(math.sqrt(self.filter.P[12, 12])),
                # how far the map's frame is from the estimate now (``FusionFilter.T_map_camera``)
                map_offset_m=float(np.linalg.norm(self.filter.x.T_world_map[:3, 3])),
            )
        d.update(late_samples=self.sync.late_count, dropped_late=self.dropped_late,
                 refiltered_frames=self.refiltered_frames, replays=self.replays)
        return d


class WheelPrior:
    """Dead reckoning with the given calibration; tracking results are ignored."""

    name = "wheel"

    def __init__(
        self,
        calibration: WheelCalibration | None = None,
        T_base_camera: npt.NDArray[np.float64] | None = None,
        T_world_camera0: npt.NDArray[np.float64] | None = None,
    ) -> None:
        self.calibration = calibration or WheelCalibration()
        self.T_base_camera = transform_or_identity(T_base_camera)
        T0 = transform_or_identity(T_world_camera0)
        self.T_world_odom = T0 @ np.linalg.inv(self.T_base_camera)
        self.sync = SensorSync()
        self.x = self.y = self.phi = 0.0
        self._t: int | None = None
        self.pose_measured = False  # the last predict moved the pose by wheel travel
        self.counters = _PriorCounters()

    def add_wheel_ticks(self, ticks: WheelTicks) -> None:
        self.sync.add_wheel_ticks(ticks)

    def add_imu(self, sample: ImuSample) -> None:
        return None

    def add_pose(self, pose: PoseStamped) -> None:
        return None

    def _T_world_camera(self) -> npt.NDArray[np.float64]:
        c, s = math.cos(self.phi), math.sin(self.phi)
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[:2, 3] = self.x, self.y
        return self.T_world_odom @ T @ self.T_base_camera

    def predict(self, stamp_ns: int) -> npt.NDArray[np.float64]:
        if self._t is None:
            self._t = stamp_ns
            return self._T_world_camera()
        t1 = stamp_ns
        steps = self.sync.wheels.steps(self._t, t1)
        if not steps and self.sync.wheels.newest_ns is not None and self._t < self.sync.wheels.newest_ns < t1:
            t1 = self.sync.wheels.newest_ns
            steps = self.sync.wheels.steps(self._t, t1)
        c = self.calibration
        for st in steps:
            self.x, self.y, self.phi = planar_step(
                self.x, self.y, self.phi, st.left_ticks * c.metres_per_tick_left, st.right_ticks * c.metres_per_tick_right,
                c.track_width_m,
            )
        if steps:
            self._t = t1
        self.pose_measured = bool(steps)  # the wheels moved the pose to this frame (see ``FusedPrior.pose_measured``)
        return self._T_world_camera()

    def correct(self, result: TrackingResult) -> npt.NDArray[np.float64]:
        self.counters.frames += 1
        return self._T_world_camera()

    def stats(self) -> dict:
        return self.counters.as_dict()


def _yaw_of(R: npt.NDArray[np.float64]) -> float:
    return math.atan2(R[1, 0], R[0, 0])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class ThesisPrior:
    """The original method: independent 1-D Kalman filters on x, y, yaw; fused pose forced every N frames.

    Each filter predicts with the wheel odometry's increment of its coordinate and is updated
    with the visual estimate of it. On every ``force_every``-th frame (and whenever tracking
    is lost) the fused x, y, yaw -- on the start plane, or with z, roll, pitch from vision when
    ``planar`` is off -- is the pose the frame
    is integrated with, and the wheel odometry is reset to it; otherwise vision's pose is used.
    Tracking's initial guess is the constant-velocity prediction from the integrated poses.
    """

    name = "thesis"

    def __init__(
        self,
        calibration: WheelCalibration | None = None,
        T_base_camera: npt.NDArray[np.float64] | None = None,
        T_world_camera0: npt.NDArray[np.float64] | None = None,
        force_every: int = 2,
        # The original gives no noise values ("estimated experimentally"); per frame, vision's
        # position and yaw are trusted like this. At 2 cm / 0.01 rad the per-axis filters follow
        # vision's yaw drift in a featureless corridor within a second and the map curls up.
        visual_sigma_m: float = 0.05,
        visual_sigma_rad: float = 0.05,
        wheel_sigma_per_sqrt_m: float | None = None,
        wheel_yaw_sigma_per_sqrt_m: float | None = None,
        planar: bool = True,
    ) -> None:
        if force_every < 1:
            raise InputError(f"force_every must be a positive number of frames, got {force_every}")
        self.calibration = calibration or WheelCalibration()
        self.T_base_camera = transform_or_identity(T_base_camera)
        T0 = transform_or_identity(T_world_camera0)
        self.force_every = force_every
        self.wheels = WheelPrior(self.calibration, self.T_base_camera, T0)
        self.visual = ConstantVelocityPrior(T0)
        q = wheel_sigma_per_sqrt_m or self.calibration.noise_per_sqrt_m
        qyaw = wheel_yaw_sigma_per_sqrt_m or 2.0 * q / self.calibration.track_width_m
        self._q = (q, q, qyaw)
        # A wheeled robot's forced pose lies on its start plane (the vehicle model is planar):
        # height, roll and pitch stay those of the start instead of following vision, which
        # drifts in them along a featureless corridor. planar=False takes them from vision.
        self.planar = planar
        T_b0 = T0 @ np.linalg.inv(self.T_base_camera)
        self._z0 = float(T_b0[2, 3])
        self._R_level0 = so3_exp(np.array([0.0, 0.0, -_yaw_of(T_b0[:3, :3])])) @ T_b0[:3, :3]
        self._r = (visual_sigma_m**2, visual_sigma_m**2, visual_sigma_rad**2)
        self._kf: list[KalmanFilter] = []
        T_b = T0 @ np.linalg.inv(self.T_base_camera)
        for i, v in enumerate((T_b[0, 3], T_b[1, 3], _yaw_of(T_b[:3, :3]))):
            kf = KalmanFilter(dim_x=1, dim_z=1)
            kf.x = np.array([[v]])
            kf.P = np.array([[1e-8]])
            kf.F = np.array([[1.0]])
            kf.B = np.array([[1.0]])
            kf.H = np.array([[1.0]])
            kf.R = np.array([[self._r[i]]])
            self._kf.append(kf)
        self._wheel_prev = self._wheel_planar()
        self.counters = _PriorCounters()
        self._started = False
        self._last_vis_base: npt.NDArray[np.float64] | None = None

    def add_wheel_ticks(self, ticks: WheelTicks) -> None:
        self.wheels.add_wheel_ticks(ticks)

    def add_imu(self, sample: ImuSample) -> None:
        return None

    def add_pose(self, pose: PoseStamped) -> None:
        return None

    def _wheel_planar(self) -> tuple[float, float, float]:
        T = self.wheels._T_world_camera() @ np.linalg.inv(self.T_base_camera)
        return T[0, 3], T[1, 3], _yaw_of(T[:3, :3])

    def predict(self, stamp_ns: int) -> npt.NDArray[np.float64]:
        self.wheels.predict(stamp_ns)
        return self.visual.predict(stamp_ns)

    def correct(self, result: TrackingResult) -> npt.NDArray[np.float64]:
        idx = self.counters.frames
        self.counters.frames += 1
        # 1. each coordinate's filter predicts with the wheel odometry's increment
        now = self._wheel_planar()
        inc = [now[0] - self._wheel_prev[0], now[1] - self._wheel_prev[1], _wrap(now[2] - self._wheel_prev[2])]
        step = math.hypot(inc[0], inc[1])
        for kf, u, q in zip(self._kf, inc, self._q):
            kf.predict(u=np.array([[u]]), Q=np.array([[q * q * step + 1e-12]]))
        self._wheel_prev = now
        visual_ok = result.ok and result.status != "first"
        T_vis = np.asarray(result.T_world_camera if result.ok else result.T_initial_guess, dtype=np.float64)
        T_vis_base = T_vis @ np.linalg.inv(self.T_base_camera)
        if visual_ok or result.status == "first":
            self._last_vis_base = T_vis_base
        elif self._last_vis_base is not None:
            # lost: z, roll and pitch are held from the last tracked pose, not taken from the
            # constant-velocity guess (which drifts without bound while vision stays lost)
            T_vis_base = make_T(self._last_vis_base[:3, :3], [T_vis_base[0, 3], T_vis_base[1, 3], self._last_vis_base[2, 3]])
        if visual_ok:
            z = [T_vis_base[0, 3], T_vis_base[1, 3], _yaw_of(T_vis_base[:3, :3])]
            yaw_f = float(self._kf[2].x[0, 0])
            z[2] = yaw_f + _wrap(z[2] - yaw_f)
            for kf, zi in zip(self._kf, z):
                kf.update(np.array([[zi]]))
        elif result.status != "first":
            self.counters.tracking_lost += 1
            self.counters.mark_visual_failure(idx)
        force = (not visual_ok and result.status != "first") or (idx % self.force_every == 0 and idx > 0)
        if force:
            x, y, yaw = (float(kf.x[0, 0]) for kf in self._kf)
            # z, roll and pitch from vision, yaw replaced: R = Rz(yaw - yaw_vis) R_vis
            if self.planar:
                R = so3_exp(np.array([0.0, 0.0, yaw])) @ self._R_level0
                T_base = make_T(R, [x, y, self._z0])
            else:
                dyaw = yaw - _yaw_of(T_vis_base[:3, :3])
                R = so3_exp(np.array([0.0, 0.0, dyaw])) @ T_vis_base[:3, :3]
                T_base = make_T(R, [x, y, T_vis_base[2, 3]])
            T = T_base @ self.T_base_camera
            # the vehicle odometry is forced to the fused pose as well
            T_odom = np.linalg.inv(self.wheels.T_world_odom) @ T_base
            self.wheels.x, self.wheels.y, self.wheels.phi = T_odom[0, 3], T_odom[1, 3], _yaw_of(T_odom[:3, :3])
            self._wheel_prev = self._wheel_planar()
        else:
            T = T_vis
        self.visual.correct(
            TrackingResult(result.stamp_ns, T, T, 1.0, 0.0, np.zeros((6, 6)), "ok")
        )
        return T

    def stats(self) -> dict:
        return self.counters.as_dict()


class GravityAidedPrior:
    """A hand-held camera with an accelerometer (no wheels): vision's attitude, levelled by gravity.

    Prediction is the constant-velocity model of the visual mode. After tracking, the roll and
    pitch of the tracked pose are corrected towards the gravity direction the accelerometer
    measured over the frame interval -- a one-step Kalman update of the attitude's tilt, with
    vision's rotation uncertainty (``visual_floor_rad``) against the accelerometer's (noise plus
    an allowance for unmodelled acceleration, divided by g). Intervals whose mean specific force
    is far from g (the camera is accelerating) are not used. The rotation is about the camera
    centre, so positions are unchanged; vision keeps yaw. The gravity direction in the world is
    taken from the samples before the first frame (or the first interval).

    ``visual_floor_rad`` (0.0005 rad, 0.03 deg) is of the order of tracking's tilt error against
    a map integrated at the true poses (``bench/tracking_on_true_map.py``); weighted more, the
    accelerometer made TUM fr1_rpy's ATE worse than vision's alone.
    """

    name = "fused"

    def __init__(
        self,
        R_camera_imu: npt.NDArray[np.float64],
        T_world_camera0: npt.NDArray[np.float64] | None = None,
        visual_floor_rad: float = 0.0005,
        accel_noise_m_s2: float = 0.05,
        accel_motion_m_s2: float = 0.5,
        norm_gate_m_s2: float = 1.0,
        init_window_s: float = 0.5,
    ) -> None:
        R = np.asarray(R_camera_imu, dtype=np.float64)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
            raise InputError("R_camera_imu must be a 3x3 rotation (the accelerometer's axes in the camera frame)")
        self.R_camera_imu = R
        self.visual = ConstantVelocityPrior(T_world_camera0)
        self.visual_floor_rad = visual_floor_rad
        self.accel_noise_m_s2, self.accel_motion_m_s2, self.norm_gate_m_s2 = accel_noise_m_s2, accel_motion_m_s2, norm_gate_m_s2
        self.init_window_ns = int(init_window_s * 1e9)
        self._imu = ImuBuffer()
        self._g_world: npt.NDArray[np.float64] | None = None
        self._t_prev: int | None = None
        self.counters = _PriorCounters()
        self.used_intervals = 0
        self.skipped_intervals = 0  # accelerating, or no sample in the interval
        self.max_correction_deg = 0.0

    def add_wheel_ticks(self, ticks: WheelTicks) -> None:
        return None

    def add_pose(self, pose: PoseStamped) -> None:
        return None

    def add_imu(self, sample: ImuSample) -> None:
        if sample.accel is not None:
            self._imu.add(sample)

    def predict(self, stamp_ns: int) -> npt.NDArray[np.float64]:
        return self.visual.predict(stamp_ns)

    def correct(self, result: TrackingResult) -> npt.NDArray[np.float64]:
        self.counters.frames += 1
        T = np.array(result.T_world_camera if result.ok else result.T_initial_guess, dtype=np.float64)
        if not result.ok and result.status != "first":
            self.counters.tracking_lost += 1
            self.counters.mark_visual_failure(self.counters.frames - 1)
        t1 = result.stamp_ns
        t0 = self._t_prev if self._t_prev is not None else t1 - self.init_window_ns
        self._t_prev = t1
        m = self._imu.mean_accel(t0, t1)
        if m is None:
            self.skipped_intervals += 1
        elif self._g_world is None:
            u = self.R_camera_imu @ m[0]
            self._g_world = T[:3, :3] @ (u / np.linalg.norm(u))  # "up" (specific force at rest) in the world
        elif abs(np.linalg.norm(m[0]) - GRAVITY_M_S2) > self.norm_gate_m_s2:
            self.skipped_intervals += 1
        else:
            T = self._level(T, m[0], m[1], result.ok)
            self.used_intervals += 1
        return self.visual.correct(TrackingResult(result.stamp_ns, T, T, 1.0, 0.0, np.zeros((6, 6)), "ok"))

    def _level(self, T: npt.NDArray[np.float64], accel: npt.NDArray[np.float64], spread: float, tracked: bool) -> npt.NDArray[np.float64]:
        assert self._g_world is not None
        u_meas = self.R_camera_imu @ accel
        u_meas /= np.linalg.norm(u_meas)
        u_pred = T[:3, :3].T @ self._g_world
        e = np.cross(u_pred, u_meas)  # small-angle tilt error, camera frame
        var_g = (self.accel_noise_m_s2**2 + self.accel_motion_m_s2**2 + spread**2) / GRAVITY_M_S2**2
        var_v = self.visual_floor_rad**2 if tracked else 1e-2  # lost: the guess's attitude is weak
        phi = -(var_v / (var_v + var_g)) * e  # only the tilt (perpendicular to gravity) is observed
        self.max_correction_deg = max(self.max_correction_deg, math.degrees(float(np.linalg.norm(phi))))
        out = T.copy()
        out[:3, :3] = T[:3, :3] @ so3_exp(phi)
        return out

    def stats(self) -> dict:
        d = self.counters.as_dict()
        d.update(gravity_intervals_used=self.used_intervals, gravity_intervals_skipped=self.skipped_intervals,
                 max_tilt_correction_deg=self.max_correction_deg)
        return d
