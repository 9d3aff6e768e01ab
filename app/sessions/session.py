"""One running session as the service sees it: a thin handle on its engine process.

The engine (``app.engine``) maps; this side keeps what routes read without waiting on it (the
session's figures, its latest pose with covariance, its trajectories so far), publishes them on the
session's event bus at 5 Hz, feeds the live view and the metrics, forwards commands and an ingest
client's stream, and turns requests (a mesh, an occupancy grid, a fusion change) into futures the
engine answers between two frames. A pump thread applies the engine's events in order and watches
the engine: a crash, a memory limit or a stalled loop ends the session ``failed`` with its cause,
keeping what the engine wrote.
"""

from __future__ import annotations

import itertools
import json
import logging
import threading
import time
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np

from app.engine.process import EngineHandle
from app.engine.protocol import (
    Alive, Changed, DecodeError, Drive, Ended, ExternalPose, FrameDone, LoopClosed, MapChanged, Notice, Reply, Request, ResendMap,
    Stop, WatchMap,
)
from app.engine.requests import ranges
from app.sessions.events import EventBus
from app.sessions.ingest import RawFrame
from app.sessions.snapshot import PoseSnapshot, Tracks
from app.sessions.model import SessionConflict, SessionInfo, SessionKind, SessionState, now_iso
from app.sessions.store import SessionStore
from slam.types import PoseStamped

log = logging.getLogger("fusemap.session")

DRIVE_HOLD_S = 0.5  # a drive command holds this long (the dead-man rule)
PUBLISH_PERIOD_S = 0.2  # state and pose events at 5 Hz
INFO_SAVE_PERIOD_S = 1.0
USAGE_PERIOD_S = 0.5
BUSY_WATCHDOG_FACTOR = 20.0  # a mesh of a large map or the final results may take this much longer
INGEST_BACKLOG = 4096  # ingest items on their way to the engine before the client's socket waits (a stalled engine)
INGEST_FRAMES_AHEAD = 3  # frames on their way down the engine's pipe before a new one is dropped here


@dataclass
class Observers:
    """What else watches a session in the service: the live view and the metrics (both optional)."""

    view: Any = None  # web.viewer SessionView
    metrics: Any = None  # app.service.metrics.ServiceMetrics
    record_mcap: bool = True
    map_update_period_s: float = 1.0


@dataclass(frozen=True)
class EngineLimits:
    memory_mb: float | None = None  # service.engine_memory_mb
    watchdog_s: float = 30.0  # service.engine_watchdog_s: no sign of the engine's loop this long ends it


class Session:
    def __init__(self, info: SessionInfo, store: SessionStore, engine: EngineHandle,
                 observers: Observers | None = None, limits: EngineLimits | None = None) -> None:
        self.info = info
        self.store = store
        self.engine = engine
        self.obs = observers or Observers()
        self.limits = limits or EngineLimits()
        self.bus = EventBus()
        self._lock = threading.RLock()
        self._pose: PoseSnapshot | None = None
        self._tracks = Tracks()
        self._drive: tuple[float, float, float | None] = (0.0, 0.0, None)
        self._fusion_state: dict[str, Any] | None = None
        self._futures: dict[int, Future] = {}
        self._ids = itertools.count(1)
        self._usage: tuple[float, float] | None = None
        self._ingest_pending = 0
        self._ingest_frames_pending = 0
        self._dropped_before_engine = 0  # ingest frames dropped here while the engine's pipe was behind
        self._forwarder: ThreadPoolExecutor | None = None
        self.ingest: Any = None  # the IngestChannel of a session that takes ingest (set by the manager)
        self.decode_errors: list[str] = []
        self._stop_requested = False
        # what the engine said it is doing that takes long (no events meanwhile); it starts by importing Open3D
        self._busy: str | None = "starting"
        self._thread: threading.Thread | None = None
        self.finished = threading.Event()
        self._engine_started = False  # commands other than the spec go down the control pipe after it
        self._map_watched: bool | None = None  # the live view's watch state since the spec was made

    # -- control, from any thread ----------------------------------------------------------------
    def start(self) -> None:
        """Spawn the engine and the pump that follows it (the manager calls this once a slot is free)."""
        self._thread = threading.Thread(target=self._pump, name=f"session-{self.info.id}", daemon=True)
        try:
            self.engine.start()
        except Exception as e:  # noqa: BLE001 - no process, no slot: the session says why and ends
            log.exception("session %s: its engine did not start", self.info.id)
            self._crashed(f"the engine process could not start: {type(e).__name__}: {e}")
            return
        with self._lock:
            self._engine_started = True
            if self._map_watched is not None:  # the view's watch state changed while this session was queued
                self.engine.send(WatchMap(self._map_watched))
        self._thread.start()

    def cancel_queued(self) -> None:
        """A session that never started ends ``stopped`` (no engine was spawned)."""
        with self._lock:
            self.info.state = SessionState.stopped
            self.info.finished_at = now_iso()
        self._ended()

    def request_stop(self) -> None:
        self._stop_requested = True
        if self.ingest is not None:
            self.ingest.close()
        self.engine.send(Stop())

    def watch_map(self, watched: bool) -> None:
        """Whether a browser watches the live view: the engine sends map updates only while one does."""
        with self._lock:
            self._map_watched = watched
            self._send_to_started(WatchMap(watched))

    def resend_map(self) -> None:
        """Have the engine send its whole map with its next map update (the live view lost it)."""
        with self._lock:
            self._send_to_started(ResendMap())

    def _send_to_started(self, command: Any) -> None:
        """A command for a running engine (a queued session's spec has not gone down the pipe yet)."""
        if self._engine_started and self.info.state.active:
            self.engine.send(command)

    def join(self, timeout: float | None = None) -> None:
        self.finished.wait(timeout)

    def forward_ingest(self, item: Any) -> None:
        """An ingest item on to the engine, in order, without blocking the caller (the event loop).

        Frames are the one thing that may be dropped: while ``INGEST_FRAMES_AHEAD`` frames are still on
        their way down the engine's pipe, a new one is dropped here and counted with the engine's own
        drops (one figure, ``dropped_frames``), so the socket keeps being read (its keepalive pongs
        too) when the engine is slower than the camera. Ticks, IMU samples and poses always go on."""
        if self._forwarder is None:
            self._forwarder = ThreadPoolExecutor(1, thread_name_prefix=f"ingest-{self.info.id}")
        frame = isinstance(item, RawFrame)
        with self._lock:
            if frame and self._ingest_frames_pending >= INGEST_FRAMES_AHEAD:
                self._dropped_before_engine += 1
                self.info.dropped_frames += 1
                return
            self._ingest_pending += 1
            self._ingest_frames_pending += frame
        self._forwarder.submit(self._send_ingest, item, frame)

    def _send_ingest(self, item: Any, frame: bool) -> None:
        try:
            self.engine.send_data(item)
        finally:
            with self._lock:
                self._ingest_pending -= 1
                self._ingest_frames_pending -= frame

    @property
    def ingest_backlog_full(self) -> bool:
        """True only while the engine has not taken even the samples of the last seconds (it is stalled):
        the ingest socket then waits before it reads more, so that the service's memory stays bounded."""
        return self._ingest_pending >= INGEST_BACKLOG and not self.finished.is_set()

    def request(self, kind: str, **args: Any) -> Future:
        """Work for the engine between two frames (``mesh``, ``occupancy``, ``fusion``); fails at once
        when the session is not running."""
        fut: Future = Future()
        with self._lock:
            if self.info.state != SessionState.running:
                fut.set_exception(SessionConflict(f"session {self.info.id} is {self.info.state.value}, not running"))
                return fut
            rid = next(self._ids)
            self._futures[rid] = fut
        self.engine.send(Request(rid, kind, args))
        return fut

    def mesh_request(self) -> Future:
        """A PLY of the map as it is now (the engine caches it until the map changes)."""
        return self.request("mesh")

    def occupancy_request(self) -> Future:
        """The folder of the occupancy grid of the map as it is now (``map.pgm`` + ``map.yaml``)."""
        return self.request("occupancy")

    def fusion_request(self, mode: str | None, params: dict[str, Any]) -> Future:
        return self.request("fusion", mode=mode, params=params)

    def fusion_state(self) -> dict[str, Any]:
        with self._lock:
            state = self._fusion_state
        return state if state is not None else {"mode": self.info.fusion, "params": {}, "ranges": ranges()}

    def snapshot(self) -> SessionInfo:
        with self._lock:
            info = SessionInfo.from_dict(self.info.as_dict())
            if self.info.state == SessionState.running:
                info.engine_pid = self.engine.pid
                info.engine_rss_mb = round(self._usage[0], 1) if self._usage is not None else None
        return info

    def pose(self) -> PoseSnapshot | None:
        with self._lock:
            return self._pose

    def trajectory(self, which: str) -> tuple[np.ndarray, np.ndarray] | None:
        """(stamps_ns, (N, 4, 4) poses) of ``integrated`` | ``visual`` | ``wheel`` so far, in memory
        while the session runs; None when the session has none of that kind (then read the store)."""
        with self._lock:
            return self._tracks.trajectory(which)

    def drive(self, linear_m_s: float, angular_rad_s: float) -> tuple[float, float]:
        """A velocity command (already clamped to the service's limits): to the simulated rig in the
        engine when the session drives one, and to every robot-side bridge listening (``drive``
        events, ``GET .../drive``). It holds for ``DRIVE_HOLD_S``."""
        if self.info.state != SessionState.running:
            raise SessionConflict(f"session {self.info.id} is {self.info.state.value}; only a running session can be driven")
        if self.info.kind not in (SessionKind.live, SessionKind.ingest):
            raise SessionConflict(f"session {self.info.id} maps a recording; only a live session's robot can be driven")
        v, w = float(linear_m_s), float(angular_rad_s)
        if not (np.isfinite(v) and np.isfinite(w)):
            raise SessionConflict("drive commands must be finite numbers")
        self.engine.send(Drive(v, w))
        with self._lock:
            self._drive = (v, w, time.monotonic())
        self.bus.publish("drive", {"linear_m_s": v, "angular_rad_s": w})
        return v, w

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
        if self.info.state != SessionState.running:
            raise SessionConflict(f"session {self.info.id} is {self.info.state.value}; poses go to a running session")
        self.engine.send(ExternalPose(pose))

    # -- the pump: the engine's events, in order --------------------------------------------------
    def _pump(self) -> None:
        last_save = last_usage = 0.0
        last_alive = next_pub = time.monotonic()
        waited_at_alive, waited_read_at = self.engine.waited_s(), last_alive
        cause: str | None = None
        ended: Ended | None = None
        try:
            while True:
                try:  # wake for the next publish on time: a steady 5 Hz, whatever the engine's rate
                    ev = self.engine.recv(min(0.1, max(0.0, next_pub - time.monotonic())))
                except EOFError:
                    break
                now = time.monotonic()
                if ev is not None:
                    last_alive = now
                    if now - waited_read_at >= 1.0:  # the threads' run-queue waits, read once a second at most
                        waited_at_alive, waited_read_at = self.engine.waited_s(), now
                    if isinstance(ev, Ended):
                        ended = ev
                    else:
                        self._apply(ev)
                if now >= next_pub:
                    next_pub = max(next_pub + PUBLISH_PERIOD_S, now)  # on a fixed schedule; a late one is not made up
                    self._publish()
                if now - last_save >= INFO_SAVE_PERIOD_S:
                    last_save = now
                    self._save()
                if now - last_usage >= USAGE_PERIOD_S:
                    last_usage = now
                    cause = cause or self._check_usage()
                budget = self.limits.watchdog_s * (BUSY_WATCHDOG_FACTOR if self._busy else 1.0)
                quiet = now - last_alive
                if cause is None and ended is None and quiet > budget:
                    # time it spent runnable but waiting for a CPU is the machine's load, not a hang
                    quiet -= max(0.0, self.engine.waited_s() - waited_at_alive)
                if cause is None and ended is None and quiet > budget:
                    cause = f"engine stopped responding for {quiet:.0f} s (service.engine_watchdog_s); it was ended"
                    log.error("session %s: %s", self.info.id, cause)
                    self.engine.kill()
        except Exception:  # noqa: BLE001 - a bug here must still end the session
            log.exception("session %s: the pump failed", self.info.id)
            cause = cause or "internal error in the service while following the engine"
            self.engine.kill()
        exit_cause = self.engine.exit_cause(15.0 if ended is not None else 5.0)
        if ended is not None and cause is None:
            self._finish(ended.changes)
        else:
            self._crashed(cause or exit_cause or "engine process ended without saying why")

    def _apply(self, ev: Any) -> None:
        if isinstance(ev, FrameDone):
            self._on_frame(ev)
        elif isinstance(ev, Changed):
            self._change(ev.changes)
        elif isinstance(ev, MapChanged):
            if self.obs.view is not None:
                self.obs.view.update_map(ev.delta)
        elif isinstance(ev, LoopClosed):
            self.bus.publish("loop_closure", ev.event)
            if self.obs.view is not None and ev.ends is not None:
                self.obs.view.update_loop_closure(*ev.ends)
        elif isinstance(ev, Reply):
            with self._lock:
                fut = self._futures.pop(ev.id, None)
            if fut is not None and fut.set_running_or_notify_cancel():
                if ev.error is not None:
                    fut.set_exception(ev.error)
                else:
                    fut.set_result(ev.result)
        elif isinstance(ev, Notice):
            log.info("session %s: %s", self.info.id, ev.message)
            self.bus.publish("notice", {"message": ev.message})
        elif isinstance(ev, DecodeError):
            with self._lock:
                self.decode_errors.append(ev.message)
                del self.decode_errors[:-32]
        elif isinstance(ev, Alive):
            pass

    def _change(self, changes: dict[str, Any]) -> None:
        changes = dict(changes)
        fusion_state = changes.pop("fusion_state", None)
        if "busy" in changes:
            self._busy = changes.pop("busy")
        with self._lock:
            if fusion_state is not None:
                self._fusion_state = fusion_state
            for k, v in changes.items():
                if k == "state":
                    v = SessionState(v)
                elif k == "dropped_frames":
                    v += self._dropped_before_engine
                if hasattr(self.info, k):
                    setattr(self.info, k, v)
        if "state" in changes or "fusion" in changes or "stalled" in changes:
            self._save()
            self._publish(pose=False)

    def _on_frame(self, f: FrameDone) -> None:
        with self._lock:
            self._tracks.append(f.stamp_ns, f.T_world_camera, f.T_visual, f.T_wheel)
            self._pose = PoseSnapshot(f.index, f.stamp_ns, f.T_world_camera, f.covariance, f.tracking_state)
            for k, v in f.figures.items():
                setattr(self.info, k, v + self._dropped_before_engine if k == "dropped_frames" else v)
        if self.obs.metrics is not None:
            self.obs.metrics.frame(self.info.id, f.stage_seconds, self.info.fps, f.queue_depth,
                                   self.info.dropped_frames, f.tracking_state)
        if self.obs.view is not None:
            view = _frame_view(f)
            if view is not None:
                self.obs.view.update_frame(view)

    def _check_usage(self) -> str | None:
        usage = self.engine.usage()
        if usage is None:
            return None
        with self._lock:
            self._usage = usage
        if self.obs.metrics is not None and hasattr(self.obs.metrics, "engine"):
            self.obs.metrics.engine(self.info.id, usage[0], usage[1])
        limit = self.limits.memory_mb
        if limit and usage[0] > limit:
            cause = (f"engine process used {usage[0]:.0f} MB, over the limit service.engine_memory_mb = {limit:g}; "
                     "raise the limit or map a smaller area")
            log.error("session %s: %s", self.info.id, cause)
            self.engine.kill()
            return cause
        return None

    def _publish(self, pose: bool = True) -> None:
        with self._lock:
            info = self.info.as_dict()
            p = self._pose.as_dict() if self._pose is not None and pose else None
        self.bus.publish("state", info)
        if p is not None:
            self.bus.publish("pose", p)

    def _save(self) -> None:
        with self._lock:
            info = SessionInfo.from_dict(self.info.as_dict())
        try:
            self.store.save_info(info)
        except OSError as e:
            log.warning("session %s: cannot save its state: %s", self.info.id, e)

    # -- the end ----------------------------------------------------------------------------------
    def _finish(self, changes: dict[str, Any]) -> None:
        """The engine ended by itself and wrote its results: from now on routes read the files."""
        self._change(changes)
        with self._lock:
            if self.info.state in (SessionState.done, SessionState.stopped):
                self._tracks = Tracks()  # trajectory.tum holds the corrected poses
        if self.info.state == SessionState.failed and self.store.summary() is None:
            self._write_failure_summary(self.info.error or "failed")
        self._ended()
        log.info("session %s %s after %d frames", self.info.id, self.info.state.value, self.info.frames)

    def _crashed(self, cause: str) -> None:
        """The engine died (a signal, the memory limit, the watchdog): failed, with what it wrote kept."""
        log.error("session %s failed: %s", self.info.id, cause)
        with self._lock:
            self.info.state = SessionState.failed
            self.info.error = cause
            self.info.finished_at = now_iso()
        self._write_failure_summary(cause)
        self._ended()

    def _write_failure_summary(self, error: str) -> None:
        t = self.store.trajectory("integrated")
        frames = len(t) if t is not None else 0
        summary = {"fusion": self.info.fusion, "frames": frames, "lost_frames": self.info.lost_frames, "error": error,
                   "dropped_frames": self.info.dropped_frames, "ticks_received": self.info.ticks_received,
                   "imu_received": self.info.imu_received,
                   "files": {"trajectory": "trajectory.tum"} if frames else {}}
        try:
            (self.store.folder / "summary.json").write_text(json.dumps(summary, indent=2))
        except OSError as e:
            log.warning("session %s: cannot write its summary: %s", self.info.id, e)

    def _ended(self) -> None:
        with self._lock:
            futures, self._futures = list(self._futures.values()), {}
        for fut in futures:
            if fut.set_running_or_notify_cancel():
                fut.set_exception(SessionConflict(f"session {self.info.id} ended before it could answer"))
        if self._forwarder is not None:
            self._forwarder.shutdown(wait=False, cancel_futures=True)
        self._save()
        self._publish()
        self.bus.publish("end", self.info.as_dict())
        if self.obs.view is not None:
            self.obs.view.finish()
        self.finished.set()


def _frame_view(f: FrameDone) -> Any:
    try:
        from web.viewer import FrameView
    except ImportError:
        return None
    return FrameView(
        index=f.index, stamp_ns=f.stamp_ns, T_world_camera=f.T_world_camera, T_visual=f.T_visual,
        T_wheel=f.T_wheel, tracking_state=f.tracking_state,
        position_covariance=None if f.covariance is None else f.covariance[:3, :3], colour_thumbnail=f.thumbnail,
        intrinsics=f.intrinsics,
    )

__all__ = ["Session", "Observers", "EngineLimits", "PoseSnapshot", "SessionKind"]
