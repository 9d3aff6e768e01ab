"""One session: a worker thread that owns the pipeline, and the snapshots the routes read.

The worker is the only thread that touches the pipeline's Open3D objects. Routes read published
snapshots (the latest pose, the trajectory so far, the session's figures) under a lock, or hand the
worker a request (a mesh, a change of the fusion settings) that it answers between two frames.
"""

from __future__ import annotations

import logging
import shutil
import socket
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.spatial.transform import Rotation

from app.mapping_job import trajectory_of, write_failure, write_results
from app.runs import Run, build_run
from app.sessions import fusion_control
from app.sessions.events import EventBus
from app.sessions.feed import END, LiveFeed
from app.sessions.model import (
    SessionConflict, SessionError, SessionInfo, SessionKind, SessionNotFound, SessionState, SessionStorageFull, now_iso,
)
from app.sessions.sources import SessionSource
from app.sessions.store import SessionStore
from app.settings import FusemapSettings, SettingsError, load_settings
from drivers import DriverError
from slam.mesh_export import ply_complete
from slam.pipeline import FrameOutcome, PipelineResult
from slam.priors import WheelPrior
from slam.types import ImuSample, InputError, PoseStamped, RgbdFrame, SlamError, WheelTicks

log = logging.getLogger("fusemap.session")

DRIVE_HOLD_S = 0.5  # a drive command holds this long (the dead-man rule)
STALL_S = 1.0  # a live source without a frame this long is reported stalled
PUBLISH_PERIOD_S = 0.2  # state and pose events at 5 Hz
INFO_SAVE_PERIOD_S = 1.0


class SessionStopped(Exception):
    pass


@dataclass
class Observers:
    """What else watches a session: the live view, the recorder, the metrics (all optional)."""

    view: Any = None  # web.viewer SessionView
    map_tracker_factory: Callable[[Any], Any] | None = None  # TsdfMap -> MapChangeTracker
    recorder_factory: Callable[[Path, Any], Any] | None = None  # (path, intrinsics) -> recorder
    metrics: Any = None  # app.service.metrics.ServiceMetrics
    map_update_period_s: float = 1.0


@dataclass
class PoseSnapshot:
    frame: int
    stamp_ns: int
    T_world_camera: npt.NDArray[np.float64]
    covariance: npt.NDArray[np.float64] | None
    tracking_state: str

    def as_dict(self) -> dict[str, Any]:
        q = Rotation.from_matrix(self.T_world_camera[:3, :3]).as_quat()  # xyzw
        return {
            "frame": self.frame, "stamp_ns": self.stamp_ns, "T_world_camera": self.T_world_camera.tolist(),
            "position": self.T_world_camera[:3, 3].tolist(), "quaternion_wxyz": [q[3], q[0], q[1], q[2]],
            "covariance": None if self.covariance is None else self.covariance.tolist(),
            "tracking_state": self.tracking_state,
        }


@dataclass
class _Tracks:
    """The trajectories so far, in memory for the routes (the store has them on disk)."""

    stamps: list[int] = field(default_factory=list)
    integrated: list[np.ndarray] = field(default_factory=list)
    visual: list[np.ndarray] = field(default_factory=list)
    wheel: list[np.ndarray] = field(default_factory=list)
    wheel_stamps: list[int] = field(default_factory=list)


class Session:
    def __init__(
        self, info: SessionInfo, store: SessionStore, settings: FusemapSettings,
        open_source: Callable[[], SessionSource], observers: Observers | None = None,
        max_frames_waiting: int = 2,
    ) -> None:
        self.info = info
        self.store = store
        self.base_settings = settings
        self._open_source = open_source
        self.obs = observers or Observers()
        self.max_frames_waiting = max_frames_waiting
        self.bus = EventBus()
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._requests: list[tuple[Callable[[], Any], Future]] = []
        self._thread: threading.Thread | None = None
        self._pose: PoseSnapshot | None = None
        self._tracks = _Tracks()
        self._frame_index: dict[int, int] = {}  # frame index -> position in the tracks
        self.source: SessionSource | None = None
        self.run: Run | None = None
        self.mesh_cache: dict[str, tuple[int, Path]] = {}
        self._integrated_frames = 0
        self.ingest: Any = None  # set by the manager for ingest sessions before start
        self._recorder: Any = None
        self._recorder_pending = False
        self._drive: tuple[float, float, float | None] = (0.0, 0.0, None)
        self._fatal: str | None = None  # why the session must end failed (a full disk)
        self.ray_address: str | None = None  # recordings run as Ray tasks on this cluster (FUSEMAP_RAY_ADDRESS)
        self.finished = threading.Event()

    # -- control, from any thread ---------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._work, name=f"session-{self.info.id}", daemon=True)
        self._thread.start()

    def request_stop(self) -> None:
        self._stop.set()
        if self.ingest is not None:
            self.ingest.close()

    def join(self, timeout: float | None = None) -> None:
        if self._thread is not None:
            self._thread.join(timeout)

    def submit(self, fn: Callable[[], Any]) -> Future:
        """Run ``fn`` on the worker between two frames; fails at once when the worker is not running."""
        fut: Future = Future()
        with self._lock:
            if self.info.state != SessionState.running:
                fut.set_exception(SessionConflict(f"session {self.info.id} is {self.info.state.value}, not running"))
                return fut
            self._requests.append((fn, fut))
        return fut

    def snapshot(self) -> SessionInfo:
        with self._lock:
            return SessionInfo.from_dict(self.info.as_dict())

    def pose(self) -> PoseSnapshot | None:
        with self._lock:
            return self._pose

    def trajectory(self, which: str) -> tuple[np.ndarray, np.ndarray] | None:
        """(stamps_ns, (N, 4, 4) poses) of ``integrated`` | ``visual`` | ``wheel`` so far, in memory
        while the session runs; None when the session has none of that kind (then read the store)."""
        with self._lock:
            t = self._tracks
            if which == "wheel":
                stamps, poses = list(t.wheel_stamps), list(t.wheel)
            else:
                stamps, poses = list(t.stamps), list(t.integrated if which == "integrated" else t.visual)
        if not poses:
            return None
        return np.array(stamps, dtype=np.int64), np.array(poses)

    def drive(self, linear_m_s: float, angular_rad_s: float) -> tuple[float, float]:
        """A velocity command: to the simulated rig when the session drives one, and to every robot-side
        bridge listening (``drive`` events, ``GET .../drive``). It holds for ``DRIVE_HOLD_S``."""
        src = self.source
        if self.info.state != SessionState.running:
            raise SessionConflict(f"session {self.info.id} is {self.info.state.value}; only a running session can be driven")
        if src is None or not src.live:
            raise SessionConflict(f"session {self.info.id} maps a recording; only a live session's robot can be driven")
        v, w = src.drive(linear_m_s, angular_rad_s) if src.drive is not None else (linear_m_s, angular_rad_s)
        with self._lock:
            self._drive = (float(v), float(w), time.monotonic())
        self.bus.publish("drive", {"linear_m_s": float(v), "angular_rad_s": float(w)})
        return float(v), float(w)

    def drive_command(self) -> tuple[float, float, float | None]:
        """(linear, angular, age in seconds) of the command in force; zero once it is older than the hold."""
        with self._lock:
            v, w, t = self._drive
        if t is None:
            return 0.0, 0.0, None
        age = time.monotonic() - t
        return (v, w, age) if age <= DRIVE_HOLD_S else (0.0, 0.0, age)

    def add_pose(self, pose: PoseStamped) -> None:
        """An external pose (the seed's forced pose): fused at run time, delivered between frames."""
        def deliver() -> None:
            assert self.run is not None
            self.run.pipeline.add_pose(pose)
            with self._lock:
                self.info.poses_received += 1
        self.submit(deliver)

    # -- the worker -------------------------------------------------------------------------------
    def _set(self, **changes: Any) -> None:
        with self._lock:
            for k, v in changes.items():
                setattr(self.info, k, v)
            info = self.info.as_dict()
        self.store.save_info(self.info)
        self.bus.publish("state", info)

    def _work(self) -> None:
        if self.ray_address and self.info.kind in (SessionKind.upload, SessionKind.recording):
            return self._work_on_ray()
        t_wall = time.perf_counter()
        result = PipelineResult()
        feed: LiveFeed | None = None
        try:
            self._set(state=SessionState.running, started_at=now_iso(), ran_on=socket.gethostname())
            self.source = src = self._open_source()
            if src.intrinsics is None and not self._wait_ready(src):
                raise SessionStopped()
            settings = self._settings(src)
            self.run = run = build_run(_Described(src), settings, self.info.fusion)
            (self.store.folder / "config.yaml").write_text(settings.to_yaml())
            self._set(fusion=run.fusion, total_frames=src.total_frames, progress=0.0 if not src.live else None)
            self._observe_start(run, src)
            if src.live:
                feed = LiveFeed(src.events(), self.max_frames_waiting, name=f"session-{self.info.id}")
            self._loop(run, src, feed, result)
            final = SessionState.stopped if self._stop.is_set() else SessionState.done
            self._finish(run, src, result, t_wall, final)
        except SessionStopped:
            self._finish(self.run, self.source, result, t_wall, SessionState.stopped)
        except (SessionError, SlamError, DriverError, SettingsError, ValueError, OSError) as e:
            self._fail(result, str(e))
        except Exception as e:  # noqa: BLE001 - a bug: the session fails, the service goes on
            log.exception("session %s crashed", self.info.id)
            self._fail(result, f"internal error: {type(e).__name__}: {e}")
        finally:
            if feed is not None:
                feed.stop()
            if self.source is not None:
                try:
                    self.source.close()
                except Exception:  # noqa: BLE001
                    log.warning("session %s: closing its source failed", self.info.id)
            self._observe_end()
            self.store.close()
            if self.obs.view is not None:
                self.obs.view.finish()
            self.finished.set()

    def _work_on_ray(self) -> None:
        """A recording mapped as a Ray task (the same ``run_mapping`` as ``fusemap map``); its files
        come back through Ray's object store into the session's folder."""
        try:
            from app.batch import BatchError, submit_mapping

            self._set(state=SessionState.running, started_at=now_iso(), progress=0.0)
            src = self._open_source()
            self._set(total_frames=src.total_frames)
            settings = self._settings(src)
            handle = submit_mapping(self.info.source, self.store.folder, settings, self.info.fusion, self.ray_address)
            while not handle.done():
                if self._stop.is_set():
                    handle.cancel()
                    self._set(state=SessionState.stopped, finished_at=now_iso())
                    return
                p = handle.progress()
                if p.get("frames") is not None:
                    total = p.get("total") or src.total_frames or 0
                    self._set(frames=int(p["frames"]), ran_on=p.get("node"),
                              progress=round(min(1.0, p["frames"] / total), 4) if total else None)
                time.sleep(0.5)
            out = handle.result()
            summ = out.summary or {}
            if out.state != "done":
                self._set(state=SessionState.failed, error=out.error or "the Ray task failed", ran_on=out.node, finished_at=now_iso())
                return
            self._set(state=SessionState.done, frames=int(summ.get("frames", 0)), fps=float(summ.get("fps", 0.0)),
                      lost_frames=int(summ.get("lost_frames", 0)), lost_spans=[list(x) for x in summ.get("lost_spans", [])],
                      fusion=str(summ.get("fusion", self.info.fusion)), ran_on=f"ray:{out.node}", progress=1.0,
                      finished_at=now_iso())
        except (BatchError, SessionError, SlamError, DriverError, SettingsError, ValueError, OSError) as e:
            self._fail(PipelineResult(), str(e))
        finally:
            self.finished.set()

    def _wait_ready(self, src: SessionSource) -> bool:
        while not self._stop.is_set():
            if src.wait_ready(0.2):
                src.intrinsics = src.ingest.intrinsics if src.ingest is not None else src.intrinsics
                return src.intrinsics is not None
        return False

    def _settings(self, src: SessionSource) -> FusemapSettings:
        from app.settings import _deep_merge

        base = self.base_settings.model_dump(mode="json")
        merged = _deep_merge(_deep_merge(base, src.settings_overrides), self.info.settings or {})
        return load_settings(None, merged)

    def _loop(self, run: Run, src: SessionSource, feed: LiveFeed | None, result: PipelineResult) -> None:
        pipeline = run.pipeline
        wheel_ref = WheelPrior(run.rig.calibration, run.rig.T_base_camera, run.rig.T_base_camera) if run.rig.has_wheels else None
        events = None if feed is not None else src.events()
        t0 = time.perf_counter()
        last_pub = last_save = last_map = 0.0
        tracker = None
        while True:
            self._serve_requests()
            if self._stop.is_set():
                return
            item = feed.next(0.2) if feed is not None else next(events, END)  # type: ignore[arg-type]
            now = time.monotonic()
            if feed is not None:
                stalled = now - feed.last_frame_monotonic > STALL_S
                if stalled != self.info.stalled:
                    self._set(stalled=stalled)
                    log.warning("session %s: %s", self.info.id, "camera stalled: no frame for over a second" if stalled else "frames again")
                if feed.error is not None and item is END:
                    raise feed.error
            if item is None:
                continue
            if item is END:
                return
            if isinstance(item, WheelTicks):
                pipeline.add_wheel_ticks(item)
                if wheel_ref is not None:
                    wheel_ref.add_wheel_ticks(item)
                self.info.ticks_received += 1
                self._record("ticks", item)
            elif isinstance(item, ImuSample):
                pipeline.add_imu(item)
                self.info.imu_received += 1
                self._record("imu", item)
            elif isinstance(item, PoseStamped):
                pipeline.add_pose(item)
                self.info.poses_received += 1
                self._record("pose", item)
            elif isinstance(item, RgbdFrame):
                if src.intrinsics is not None and (item.intrinsics.width, item.intrinsics.height) != (src.intrinsics.width, src.intrinsics.height):
                    log.warning("session %s: frame of size %dx%d dropped, the camera is %dx%d", self.info.id,
                                item.intrinsics.width, item.intrinsics.height, src.intrinsics.width, src.intrinsics.height)
                    continue
                self._record("frame", item)
                outcome = pipeline.process(item)
                result.outcomes.append(outcome.kept())
                result.seconds = time.perf_counter() - t0
                self._integrated_frames += 1
                T_wheel = wheel_ref.predict(outcome.stamp_ns) if wheel_ref is not None else None
                self._on_frame(outcome, result, T_wheel, feed, src, item)
                if tracker is None and self.obs.map_tracker_factory is not None and self.obs.view is not None:
                    tracker = self.obs.map_tracker_factory(pipeline.map)
                if tracker is not None and now - last_map >= self.obs.map_update_period_s:
                    last_map = now
                    delta = tracker.delta()
                    if delta is not None:
                        self.obs.view.update_map(delta)
                if now - last_pub >= PUBLISH_PERIOD_S:
                    last_pub = now
                    self._publish()
                if now - last_save >= INFO_SAVE_PERIOD_S:
                    last_save = now
                    self.store.save_info(self.info)
                    self.store.flush()

    def _on_frame(self, o: FrameOutcome, result: PipelineResult, T_wheel: np.ndarray | None,
                  feed: LiveFeed | None, src: SessionSource, frame: RgbdFrame) -> None:
        assert self.run is not None
        cov = fusion_control.position_covariance(self.run.prior)
        self.store.append_pose("integrated", o.stamp_ns, o.T_world_camera)
        self.store.append_pose("visual", o.stamp_ns, o.tracking.T_world_camera)
        if T_wheel is not None:
            self.store.append_pose("wheel", o.stamp_ns, T_wheel)
        if getattr(self, "_recorder", None) is not None:
            kind = {"fused": "fused", "thesis": "fused", "wheel": "wheel"}.get(self.run.fusion, "visual")
            self._record("output", (o.stamp_ns, o.T_world_camera, o.tracking.status, kind))
            if kind != "visual":
                self._record("output", (o.stamp_ns, o.tracking.T_world_camera, o.tracking.status, "visual"))
            if T_wheel is not None and kind != "wheel":
                self._record("output", (o.stamp_ns, T_wheel, o.tracking.status, "wheel"))
        with self._lock:
            t = self._tracks
            self._frame_index[o.index] = len(t.stamps)
            t.stamps.append(o.stamp_ns)
            t.integrated.append(o.T_world_camera)
            t.visual.append(o.tracking.T_world_camera)
            if T_wheel is not None:
                t.wheel_stamps.append(o.stamp_ns)
                t.wheel.append(T_wheel)
            self._pose = PoseSnapshot(o.index, o.stamp_ns, o.T_world_camera, cov, o.tracking.status)
            info = self.info
            info.frames = result.frames
            info.fps = round(result.fps, 3)
            info.tracking_state = o.tracking.status
            info.lost_frames = result.lost_frames
            if o.tracking.status == "lost":
                spans = info.lost_spans
                if spans and spans[-1][1] == o.index - 1:
                    spans[-1][1] = o.index
                else:
                    spans.append([o.index, o.index])
            if feed is not None:
                info.dropped_frames = feed.dropped_frames + src.dropped_at_source()
            if src.total_frames:
                info.progress = round(min(1.0, result.frames / src.total_frames), 4)
        lc = getattr(o, "loop_closure", None)
        if lc is not None and lc.accepted:
            with self._lock:
                self.info.loop_closures += 1
            event = {"frames": [lc.i, lc.j], "kind": lc.kind, "residual_m": lc.residual_m, "correction_m": lc.correction_m}
            self.bus.publish("loop_closure", json_safe(event))
            log.info("session %s: %s between frames %d and %d (residual %.3f m)", self.info.id, lc.kind, lc.i, lc.j, lc.residual_m)
            if self.obs.view is not None:
                ends = self._positions_of(lc.i, lc.j)
                if ends is not None:
                    self.obs.view.update_loop_closure(*ends)
        if self.obs.metrics is not None:
            self.obs.metrics.frame(self.info.id, self.run.pipeline.last_stage_seconds, self.info.fps,
                                   feed.depth if feed is not None else 0, self.info.dropped_frames, o.tracking.status)
        if self.obs.view is not None:
            self.obs.view.update_frame(_frame_view(o, T_wheel, cov, frame))

    def _positions_of(self, i: int, j: int) -> tuple[np.ndarray, np.ndarray] | None:
        """The integrated positions of frames i and j (frame indices), if mapped in this session."""
        with self._lock:
            poses = self._tracks.integrated
            idx = self._frame_index
            if i in idx and j in idx:
                return poses[idx[i]][:3, 3].copy(), poses[idx[j]][:3, 3].copy()
        return None

    def _publish(self) -> None:
        with self._lock:
            info = self.info.as_dict()
            pose = self._pose.as_dict() if self._pose is not None else None
        self.bus.publish("state", info)
        if pose is not None:
            self.bus.publish("pose", pose)

    def _serve_requests(self) -> None:
        with self._lock:
            reqs, self._requests = self._requests, []
        for fn, fut in reqs:
            if not fut.set_running_or_notify_cancel():
                continue
            try:
                fut.set_result(fn())
            except Exception as e:  # noqa: BLE001 - handed to the route that asked
                fut.set_exception(e)

    def _record(self, what: str, item: Any) -> None:
        rec = getattr(self, "_recorder", None)
        if rec is None and what == "frame" and self._recorder_pending:
            rec = self._open_recorder(item)
        if rec is None:
            return
        try:
            if what == "output":
                rec.write_output(*item)
            elif what == "frame":
                rec.write_frame(item)
            elif what == "ticks":
                rec.write_wheel_ticks(item)
            elif what == "imu":
                rec.write_imu(item)
            elif what == "pose":
                rec.write_pose(item, "/external/pose")
        except OSError as e:
            # a full disk: stop the session cleanly (what was written stays readable) and say why
            log.error("session %s: recording stopped: %s", self.info.id, e)
            self._recorder = None
            self._fatal = f"the recording could not be written ({e.strerror or e}; is the disk full?); the session stopped with what it had"
            self._stop.set()

    def _observe_start(self, run: Run, src: SessionSource) -> None:
        self._recorder = None
        # live sessions record what they receive and compute; opened at the first frame (its depth scale)
        self._recorder_pending = src.live and self.obs.recorder_factory is not None

    def _open_recorder(self, frame: RgbdFrame) -> Any:
        self._recorder_pending = False
        assert self.run is not None
        try:
            self._recorder = self.obs.recorder_factory(  # type: ignore[misc]
                self.store.folder / "recording.mcap", frame.intrinsics, frame.depth_scale, rig_yaml=rig_yaml(self.run.rig),
                metadata={"session": self.info.id, "source": self.info.source, "fusion": self.run.fusion})
        except Exception as e:  # noqa: BLE001 - a session maps without its recording rather than not at all
            log.error("session %s: cannot record to MCAP: %s", self.info.id, e)
            self._recorder = None
        return self._recorder

    def _observe_end(self) -> None:
        rec = getattr(self, "_recorder", None)
        if rec is not None:
            try:
                rec.close()
            except Exception:  # noqa: BLE001
                log.warning("session %s: closing its recording failed", self.info.id)
        self._recorder = None
        with self._lock:
            reqs, self._requests = self._requests, []
        for _, fut in reqs:
            if fut.set_running_or_notify_cancel():
                fut.set_exception(SessionConflict(f"session {self.info.id} ended before it could answer"))
        self.bus.publish("end", self.info.as_dict())

    def _finish(self, run: Run | None, src: SessionSource | None, result: PipelineResult, t_wall: float,
                state: SessionState) -> None:
        self.store.close()
        if run is not None and result.frames:
            # the poses the pose graph now gives each frame (loop closures), as MappingPipeline.run does
            result.outcomes = run.pipeline.corrected(result.outcomes)
            try:
                write_results(
                    run, result, self.store.folder, source_name=self.info.source,
                    groundtruth=src.groundtruth() if src is not None else None,
                    wall_seconds=time.perf_counter() - t_wall, write_map=not (src is not None and src.live),
                    extra={"session": self.info.id, "dropped_frames": self.info.dropped_frames,
                           "ticks_received": self.info.ticks_received, "imu_received": self.info.imu_received},
                )
                self._write_plots(src)
                with self._lock:  # from now on the routes read the files (trajectory.tum: the corrected poses)
                    self._tracks = _Tracks()
            except (SlamError, OSError, ValueError) as e:
                self._fail(result, f"mapping finished but its results could not be written: {e}")
                return
        if self._fatal:
            self._set(state=SessionState.failed, error=self._fatal, finished_at=now_iso())
            return
        self._set(state=state, finished_at=now_iso(), progress=1.0 if state == SessionState.done and self.info.progress is not None else self.info.progress)
        log.info("session %s %s after %d frames", self.info.id, state.value, result.frames)

    def _write_plots(self, src: SessionSource | None) -> None:
        gt = src.groundtruth() if src is not None else None
        if gt is None:
            return
        from slam.experiment import write_plots
        from slam.evaluation import EvaluationError

        trajs = {}
        for which in ("integrated", "visual", "wheel"):
            t = self.store.trajectory(which)
            if t is not None and len(t) > 2:
                trajs[{"integrated": self.info.fusion}.get(which, which)] = t
        try:
            write_plots(self.store.folder, gt, trajs)
        except (EvaluationError, ValueError) as e:
            log.warning("session %s: no plots: %s", self.info.id, e)

    def _fail(self, result: PipelineResult, error: str) -> None:
        error = error.strip().splitlines()[0] if error.strip() else "failed"
        self.store.close()
        try:
            write_failure(self.store.folder, self.info.fusion, result, error)
        except OSError:
            pass
        log.error("session %s failed: %s", self.info.id, error)
        self._set(state=SessionState.failed, error=error, finished_at=now_iso())

    # -- requests answered by the worker ----------------------------------------------------------
    def mesh_request(self) -> Future:
        """A PLY of the map as it is now, extracted by the worker (cached until the map changes)."""
        def extract() -> Path:
            import open3d as o3d

            assert self.run is not None
            cached = self.mesh_cache.get("live")
            if cached is not None and cached[0] == self._integrated_frames and cached[1].is_file():
                return cached[1]
            mesh = self.run.pipeline.map.mesh(self.run.settings.mapping.mesh_weight_threshold)
            if "positions" not in mesh.vertex or len(mesh.vertex.positions) == 0:
                raise SessionNotFound(f"session {self.info.id}'s map has no surface seen often enough to mesh yet; ask again")
            path = self.store.folder / "mesh_live.ply"
            tmp = self.store.folder / "mesh_live.tmp.ply"
            try:  # Open3D may say True for a file a full disk cut short: its size is checked too
                written = o3d.t.io.write_triangle_mesh(str(tmp), mesh) and ply_complete(tmp)
            except OSError:
                written = False
            if not written:
                tmp.unlink(missing_ok=True)
                free = shutil.disk_usage(self.store.folder).free / 1e6
                raise SessionStorageFull(
                    f"session {self.info.id}'s mesh could not be written to {self.store.folder} ({free:.0f} MB free; "
                    "is the disk full?); free space in the data folder and ask again"
                )
            tmp.replace(path)
            self.mesh_cache["live"] = (self._integrated_frames, path)
            return path
        return self.submit(extract)

    def fusion_request(self, mode: str | None, params: dict[str, Any]) -> Future:
        def change() -> dict[str, Any]:
            assert self.run is not None and self.source is not None
            run = self.run
            new_mode = mode or run.fusion
            T_now = self._pose.T_world_camera if self._pose is not None else None
            prior = fusion_control.apply(run.prior, new_mode, run.fusion, run.rig, T_now, params, run.settings.fusion)
            run.prior = prior
            run.pipeline.prior = prior
            run.fusion = new_mode
            self._set(fusion=new_mode)
            log.info("session %s: fusion now %s %s", self.info.id, new_mode, params or "")
            return self.fusion_state()
        return self.submit(change)

    def fusion_state(self) -> dict[str, Any]:
        run = self.run
        if run is None:
            return {"mode": self.info.fusion, "params": {}, "ranges": _ranges()}
        return {"mode": run.fusion, "params": fusion_control.params_of(run.prior), "ranges": _ranges()}


def json_safe(d: dict[str, Any]) -> dict[str, Any]:
    """NaN and inf become None (JSON has neither)."""
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}


def rig_yaml(rig: Any) -> str:
    """The rig as ``calibration.yaml`` text (wheel section and mounts), so a replay builds the same run."""
    import dataclasses

    import yaml

    doc: dict[str, Any] = {"T_base_camera": np.asarray(rig.T_base_camera).tolist(), "T_base_imu": np.asarray(rig.T_base_imu).tolist()}
    if rig.calibration is not None:
        doc["wheel"] = {k: float(v) if isinstance(v, float) else v for k, v in dataclasses.asdict(rig.calibration).items()}
    return yaml.safe_dump(doc, sort_keys=False)


def _ranges() -> dict[str, list[float]]:
    return {k: [lo, hi] for k, (lo, hi, _) in fusion_control.PARAM_RANGES.items()}


class _Described:
    """A session source seen by the run factory."""

    def __init__(self, src: SessionSource) -> None:
        if src.intrinsics is None:
            raise InputError("the source has not said which camera it is; an ingest client must send its camera first")
        self.intrinsics = src.intrinsics
        self._rig = src.rig

    def rig(self):  # noqa: ANN201 - slam.rig.Rig
        return self._rig()


def _frame_view(o: FrameOutcome, T_wheel: np.ndarray | None, cov: np.ndarray | None, frame: RgbdFrame) -> Any:
    try:
        from web.viewer import FrameView
    except ImportError:
        return None
    small = frame.colour[::4, ::4] if frame.colour.shape[1] > 200 else frame.colour
    return FrameView(
        index=o.index, stamp_ns=o.stamp_ns, T_world_camera=o.T_world_camera, T_visual=o.tracking.T_world_camera,
        T_wheel=T_wheel, tracking_state=o.tracking.status,
        position_covariance=None if cov is None else cov[:3, :3], colour_thumbnail=np.ascontiguousarray(small),
        intrinsics=frame.intrinsics,
    )


__all__ = ["Session", "Observers", "PoseSnapshot", "SessionStopped", "SessionKind"]
