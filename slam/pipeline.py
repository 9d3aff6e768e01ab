"""The mapping loop: prepare a frame, predict, track, correct, integrate.

Per frame (``MappingPipeline.process``):
  1. undistort and clip the frame (camera model);
  2. ask the motion prior for the initial guess at the frame's time;
  3. track the frame against the model ray-cast from that guess;
  4. hand the result to the prior, which returns the pose to integrate with;
  5. integrate the frame into the TSDF at that pose.
External data (wheel ticks, IMU, poses) reaches the prior in time order between frames.
"""

from __future__ import annotations

import bisect
import heapq
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt
import open3d as o3d
import open3d.core as o3c

from slam.camera import CameraModel
from slam.config import EngineConfig
from slam.device import check_device
from slam.loop_closure import LoopCloser, LoopClosure
from slam.anchors import BlockAnchors, in_world, surface_points
from slam.mapping import TsdfMap
from slam.motion import ConstantVelocityPrior, MotionPrior
from slam.resample import downsample, tracking_intrinsics
from slam.tracking import FrameToModelTracker
from slam.types import CameraIntrinsics, ImuSample, PoseStamped, RgbdFrame, TrackingResult, WheelTicks


@dataclass(frozen=True)
class FrameOutcome:
    index: int
    stamp_ns: int
    T_world_camera: npt.NDArray[np.float64]  # the pose the frame was integrated with
    tracking: TrackingResult
    loop_closure: LoopClosure | None = None  # a loop closed (or relocalization made) at this frame

    def kept(self) -> "FrameOutcome":
        """What a run keeps of a frame once it was handed on: its poses, status and fitness, without
        the per-frame matrices only the fusion filter and the live view read at once (the
        information matrix, the guess, degenerate directions, map anchors) -- a session mapping for
        hours keeps every frame's record."""
        t = self.tracking
        slim = replace(t, T_initial_guess=t.T_world_camera, information=_NO_INFORMATION, min_eigenvalues=(),
                       degenerate_directions=None, map_anchors=None)
        return replace(self, tracking=slim)


_NO_INFORMATION = np.zeros((6, 6))
_NO_INFORMATION.setflags(write=False)


@dataclass
class PipelineResult:
    outcomes: list[FrameOutcome] = field(default_factory=list)  # what is kept of each frame (FrameOutcome.kept)
    seconds: float = 0.0

    @property
    def frames(self) -> int:
        return len(self.outcomes)

    @property
    def fps(self) -> float:
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    @property
    def lost_frames(self) -> int:
        return sum(o.tracking.status == "lost" for o in self.outcomes)

    @property
    def degenerate_frames(self) -> int:
        return sum(o.tracking.status == "degenerate" for o in self.outcomes)

    def lost_spans(self) -> list[tuple[int, int]]:
        """(first, last) frame indices of each run of lost frames."""
        spans: list[tuple[int, int]] = []
        for o in self.outcomes:
            if o.tracking.status != "lost":
                continue
            if spans and spans[-1][1] == o.index - 1:
                spans[-1] = (spans[-1][0], o.index)
            else:
                spans.append((o.index, o.index))
        return spans

    def stamps_ns(self) -> npt.NDArray[np.int64]:
        return np.array([o.stamp_ns for o in self.outcomes], dtype=np.int64)

    def poses(self) -> npt.NDArray[np.float64]:
        """(N, 4, 4) integrated poses T_world_camera."""
        return np.array([o.T_world_camera for o in self.outcomes]).reshape(-1, 4, 4)

    def tracked_poses(self) -> npt.NDArray[np.float64]:
        """(N, 4, 4) what tracking alone reported (the guess where it was lost)."""
        return np.array([o.tracking.T_world_camera for o in self.outcomes]).reshape(-1, 4, 4)


@dataclass(frozen=True)
class PreparedFrame:
    """A frame after step 1: undistorted and clipped (``frame``), as images at full and tracking
    resolution, with the feature term's keypoints (None without that term)."""

    frame: RgbdFrame
    depth: o3d.t.geometry.Image
    colour: o3d.t.geometry.Image
    t_depth: o3d.t.geometry.Image
    t_colour: o3d.t.geometry.Image
    features: object | None = None


class MappingPipeline:
    """Composes camera model, tracker, TSDF map and motion prior."""

    def __init__(
        self,
        camera: CameraModel,
        tracker: FrameToModelTracker,
        tsdf: TsdfMap,
        prior: MotionPrior | None = None,
        tracking_scale: float = 1.0,
        integrate_every: int = 1,
        device: str = "CPU:0",
        loop_closer: LoopCloser | None = None,
    ) -> None:
        self.camera = camera
        self.tracker = tracker
        self.map = tsdf
        self.prior: MotionPrior = prior or ConstantVelocityPrior()
        self.tracking_scale = tracking_scale
        self.integrate_every = integrate_every
        self.device = o3c.Device(check_device(device))
        self.track_intrinsics: CameraIntrinsics = (
            tracking_intrinsics(camera.intrinsics, tracking_scale)
        )
        self._count = 0
        self.last_result: PipelineResult | None = None
        self.anchors = BlockAnchors(tsdf.voxel_size_m * tsdf.block_resolution)
        self.anchor_stride = 4
        # global consistency (``slam.loop_closure``): the map becomes its submaps' facade, poses
        # are tracked in the odometry frame and reported in the world
        self.loop = loop_closer
        if loop_closer is not None:
            loop_closer.map.use_first(tsdf)  # the first submap is the map given: until a second one, as without submaps
            self.map = loop_closer.map  # type: ignore[assignment]
        self.last_stage_seconds: dict[str, float] = {}

    @classmethod
    def from_config(
        cls, intrinsics: CameraIntrinsics, cfg: EngineConfig, prior: MotionPrior | None = None
    ) -> "MappingPipeline":
        return cls(
            CameraModel.from_config(intrinsics, cfg.camera),
            FrameToModelTracker.from_config(cfg.tracking),
            TsdfMap.from_config(cfg.mapping, cfg.device),
            prior,
            cfg.tracking.scale,
            cfg.mapping.integrate_every,
            cfg.device,
            LoopCloser.from_config(
                cfg.loop_closure,
                lambda: TsdfMap.from_config(cfg.mapping.model_copy(update={"block_count": cfg.loop_closure.submap_block_count}), cfg.device),
                cfg.tracking.feature_count,
                cfg.mapping.mesh_weight_threshold,
            ) if cfg.loop_closure.enabled else None,
        )

    def close(self) -> None:
        """Free what the run holds outside memory (the folder its spilled submaps went to); the
        pipeline maps nothing more after this."""
        close = getattr(self.map, "close", None)
        if close is not None:
            close()

    @property
    def loop_closures(self) -> list[LoopClosure]:
        """Every geometrically verified loop candidate so far, accepted or not, and each relocalization."""
        return list(self.loop.closures) if self.loop is not None else []

    # -- external data, forwarded to the prior ------------------------------------------------
    def add_wheel_ticks(self, ticks: WheelTicks) -> None:
        self.prior.add_wheel_ticks(ticks)

    def add_imu(self, sample: ImuSample) -> None:
        self.prior.add_imu(sample)

    def add_pose(self, pose: PoseStamped) -> None:
        self.prior.add_pose(pose)

    # -- frames -------------------------------------------------------------------------------
    def _images(self, depth: np.ndarray, colour: np.ndarray) -> tuple[o3d.t.geometry.Image, o3d.t.geometry.Image]:
        d = o3d.t.geometry.Image(o3c.Tensor.from_numpy(np.ascontiguousarray(depth)))
        c = o3d.t.geometry.Image(o3c.Tensor.from_numpy(np.ascontiguousarray(colour)))
        if self.device.get_type() != o3c.Device.DeviceType.CPU:
            d, c = d.to(self.device), c.to(self.device)
        return d, c

    def prepare(self, frame: RgbdFrame) -> PreparedFrame:
        """Step 1 and the feature term's keypoints: nothing of the map or the prior, so ``run`` does
        it for the next frame on a worker thread while this one is tracked and integrated."""
        f = self.camera.prepare(frame)
        depth, colour = self._images(f.depth, f.colour)
        if self.tracking_scale == 1.0:
            t_depth, t_colour = depth, colour
        else:
            t_depth, t_colour = self._images(
                *downsample(np.asarray(f.depth), np.asarray(f.colour), f.intrinsics, self.tracking_scale)
            )
        return PreparedFrame(f, depth, colour, t_depth, t_colour, self.tracker.extract_features(f))

    def process(self, frame: RgbdFrame, prepared: PreparedFrame | None = None) -> FrameOutcome:
        t0 = time.perf_counter()
        p = prepared if prepared is not None else self.prepare(frame)
        f, depth, colour, t_depth, t_colour = p.frame, p.depth, p.colour, p.t_depth, p.t_colour
        self.tracker.use_features(p.features)
        t1 = time.perf_counter()
        guess = self.prior.predict(f.stamp_ns)
        if self.map.empty:
            result = TrackingResult(f.stamp_ns, guess, guess, 1.0, 0.0, np.zeros((6, 6)), "first")
        else:
            result = self.tracker.track(
                f.stamp_ns, t_depth, t_colour, self.track_intrinsics, self.map, guess, f.depth_scale, frame=f
            )
        # priors that model whose map a frame sees (``slam.anchors``) ask for the shares
        anchored = self.prior.keyframe_id is not None
        if anchored:
            pts = surface_points(np.asarray(f.depth, dtype=np.float32) / np.float32(f.depth_scale), f.intrinsics, self.anchor_stride)
            if result.ok and result.status != "first":
                result = replace(result, map_anchors=self.anchors.shares(in_world(pts, result.T_world_camera)))
        t2 = time.perf_counter()
        index = frame.index if frame.index >= 0 else self._count
        relocalized = False
        if self.loop is not None and result.status == "lost" and self.loop.cfg.relocalize and isinstance(self.prior, ConstantVelocityPrior):
            # no odometry bridges the loss: find the frame among the keyframes, resume from there
            T_found = self.loop.relocalize(index, f)
            if T_found is not None:
                self.prior = ConstantVelocityPrior(T_found)
                self.prior.predict(f.stamp_ns)
                result = replace(result, T_world_camera=T_found, T_initial_guess=T_found)
                relocalized = True
        T = self.prior.correct(result)
        if anchored and (kf := self.prior.keyframe_id) is not None:
            self.anchors.tag(in_world(pts, T), kf)
        self.tracker.set_reference(T, f)
        t3 = time.perf_counter()
        closed = None
        # a frame vision lost is integrated where another sensor measured its pose (the wheels
        # through a white corridor: the map goes on growing at the odometry's pose, so tracking
        # has a model to come back to); with a global map it is never integrated at a guess
        placed = result.status != "lost" or relocalized or self.prior.pose_measured
        if self.loop is not None and not placed:
            pass
        elif self._count % self.integrate_every == 0 or self.map.empty:
            self.map.integrate(depth, colour, f.intrinsics, T, f.depth_scale)
        if self.loop is not None:
            if placed:
                closed = self.loop.after_integration(index, f, depth, colour, T, self.prior.pose_covariance(), p.features)
            T = self.loop.world_pose(T)
        self._count += 1
        # seconds per stage of this frame: (1) prepare, (2-3) predict and track, (4) fuse, (5) integrate
        self.last_stage_seconds = {"prepare": t1 - t0, "track": t2 - t1, "fuse": t3 - t2, "integrate": time.perf_counter() - t3}
        # the pose is the depth camera's: once the tracker takes the stamps as capture times, it is
        # reported at the depth image's stamp (``FrameToModelTracker.offset_trusted``)
        stamp = f.depth_time_ns if self.tracker.offset_trusted else f.stamp_ns
        return FrameOutcome(index, stamp, T, result, closed)

    def run(
        self,
        frames: Iterable[RgbdFrame],
        wheel_ticks: Sequence[WheelTicks] = (),
        imu: Sequence[ImuSample] = (),
        poses: Sequence[PoseStamped] = (),
        on_frame: Callable[[FrameOutcome], None] | None = None,
    ) -> PipelineResult:
        """Map a recorded sequence; external samples are delivered in time order before each frame."""
        events = _merge_by_time(wheel_ticks, imu, poses)
        # a prior with ``lookahead_samples`` also gets the first wheel and IMU sample after each frame
        # before it, which a recording knows: it interpolates to the frame instead of re-filtering later
        after = [[e[0] for e in events if e[1] == i] for i in (0, 1)]
        result = PipelineResult()
        self.last_result = result  # what was mapped so far, if a frame raises
        t0 = time.perf_counter()
        k = 0
        for frame, prepared in self._prepared_ahead(frames):  # step 1, a frame ahead
            until = frame.stamp_ns
            if self.prior.lookahead_samples:
                until = max([until, *(st[j] for st in after if (j := bisect.bisect_right(st, frame.stamp_ns)) < len(st))])
            while k < len(events) and events[k][0] <= until:
                self._deliver(events[k][2])
                k += 1
            try:
                outcome = self.process(frame, prepared)
            finally:
                result.seconds = time.perf_counter() - t0
            result.outcomes.append(outcome.kept())
            if on_frame is not None:
                on_frame(outcome)
        if self.loop is not None:
            result.outcomes = self.corrected(result.outcomes)
        result.seconds = time.perf_counter() - t0
        return result

    def _prepared_ahead(self, frames: Iterable[RgbdFrame]) -> Iterator[tuple[RgbdFrame, PreparedFrame]]:
        """Each frame, prepared; a worker thread reads and prepares the next one while this one is
        processed (a live source's wait for its next frame happens there too)."""
        it = iter(frames)

        def fetch() -> tuple[RgbdFrame, PreparedFrame] | None:
            frame = next(it, None)
            return None if frame is None else (frame, self.prepare(frame))

        with ThreadPoolExecutor(1, thread_name_prefix="prepare") as pool:
            ahead = pool.submit(fetch)
            while (got := ahead.result()) is not None:
                ahead = pool.submit(fetch)
                yield got

    def corrected(self, outcomes: Sequence[FrameOutcome]) -> list[FrameOutcome]:
        """The outcomes with the poses the pose graph now gives their frames (unchanged without loop closure)."""
        if self.loop is None:
            return list(outcomes)
        poses = self.loop.corrected_pose_by_frame()
        return [replace(o, T_world_camera=poses[o.index]) if o.index in poses else o for o in outcomes]

    def _deliver(self, sample: WheelTicks | ImuSample | PoseStamped) -> None:
        if isinstance(sample, WheelTicks):
            self.add_wheel_ticks(sample)
        elif isinstance(sample, ImuSample):
            self.add_imu(sample)
        else:
            self.add_pose(sample)


def _merge_by_time(*streams: Sequence) -> list[tuple[int, int, object]]:
    keyed = [[(s.stamp_ns, i, s) for s in stream] for i, stream in enumerate(streams)]
    for k in keyed:
        k.sort(key=lambda e: (e[0], e[1]))
    return list(heapq.merge(*keyed, key=lambda e: (e[0], e[1])))
