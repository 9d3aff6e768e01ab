"""One session's engine: opens the source, builds the run, maps every frame, writes the results.

It runs in a process of its own (``python -m app.engine``), the only owner of the pipeline's
Open3D objects, the source (a simulated robot's renderer included), the session's trajectory
files, its MCAP recording and mesh extraction. What the service needs to know goes out as events
(``app.engine.protocol``); the steps of one frame are ``_loop`` and ``_on_frame``, in order.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from app.engine.feed import END, LiveFeed
from app.engine.inputs import ControlReader, PipeIngest
from app.engine.protocol import (
    Alive, Changed, DecodeError, EngineSpec, Ended, FrameDone, LoopClosed, MapChanged, Notice, Reply, Request,
)
from app.engine.recording import SessionRecording
from app.engine.requests import RequestHandler, fusion_state
from app.mapping_job import write_failure, write_results
from app.runs import Run, build_run
from app.sessions import fusion_control
from app.sessions.ingest import IngestError, RawFrame
from app.sessions.model import SessionError, SessionInfo, SessionKind, SessionState, now_iso
from app.sessions.sources import SessionSource, open_recording, open_session_source
from app.sessions.store import SessionStore
from app.settings import FusemapSettings, SettingsError, load_settings
from app.settings import _deep_merge as deep_merge
from drivers import DriverError
from slam.pipeline import FrameOutcome, PipelineResult
from slam.priors import WheelPrior
from slam.types import ImuSample, InputError, PoseStamped, RgbdFrame, SlamError, WheelTicks

log = logging.getLogger("fusemap.engine")

STALL_S = 1.0  # a live source without a frame this long is reported stalled
FLUSH_PERIOD_S = 1.0  # trajectories (and the recording's chunk) reach the disk this often
ALIVE_PERIOD_S = 1.0


class Stopped(Exception):
    pass


class EngineWorker:
    def __init__(self, spec: EngineSpec, events: Connection, control: ControlReader, ingest: PipeIngest | None) -> None:
        self.spec = spec
        self.info = SessionInfo.from_dict(spec.session)
        self.sid = self.info.id
        self.store = SessionStore(Path(spec.folder))
        self._events = events
        self._emit_lock = threading.Lock()
        self._last_emit = time.monotonic()
        self.control = control
        self.ingest = ingest
        self.source: SessionSource | None = None
        self.run: Run | None = None
        self.requests = RequestHandler(self.sid, Path(spec.folder))
        self.recording: SessionRecording | None = None
        self._integrated = 0
        self._tracks: tuple[list[int], list[np.ndarray]] = ([], [])  # integrated stamps and poses (occupancy)
        self._positions: dict[int, np.ndarray] = {}  # frame index -> integrated position (loop closure ends)
        self._T_now: np.ndarray | None = None

    # -- events out ---------------------------------------------------------------------------------
    def emit(self, event: Any) -> None:
        with self._emit_lock:
            try:
                self._events.send(event)
            except (BrokenPipeError, OSError):
                self.control.parent_gone.set()
                self.control.stop.set()
            self._last_emit = time.monotonic()

    def _change(self, **changes: Any) -> None:
        for k, v in changes.items():
            if k != "state" and hasattr(self.info, k):
                setattr(self.info, k, v)
        self.emit(Changed(changes))

    def drive(self, v: float, w: float) -> None:
        src = self.source
        if src is not None and src.drive is not None:
            src.drive(v, w)

    # -- the session ----------------------------------------------------------------------------------
    def run_session(self) -> None:
        t_wall = time.perf_counter()
        result = PipelineResult()
        feed: LiveFeed | None = None
        try:
            # opening a source and building the run take seconds (a simulation is planned, Open3D starts)
            self._change(state=SessionState.running.value, started_at=now_iso(), ran_on=socket.gethostname(),
                         busy="starting")
            self.source = src = self._open_source()
            if src.intrinsics is None and not self._wait_ready(src):
                raise Stopped()
            settings = self._settings(src)
            self.run = run = build_run(_Described(src), settings, self.info.fusion)
            (self.store.folder / "config.yaml").write_text(settings.to_yaml())
            self._change(fusion=run.fusion, total_frames=src.total_frames, progress=0.0 if not src.live else None,
                         fusion_state=fusion_state(run), busy=None)
            self.recording = SessionRecording(
                self.store.folder / "recording.mcap", src.live and self.spec.record_mcap, run.rig,
                {"session": self.sid, "source": self.info.source, "fusion": run.fusion})
            if src.live:
                feed = LiveFeed(src.events(), self.spec.max_frames_waiting, name=f"session-{self.sid}",
                                frame_types=(RgbdFrame, RawFrame))
            self._loop(run, src, feed, result)
            self._finish(run, src, result, t_wall, SessionState.stopped if self.control.stop.is_set() else SessionState.done)
        except Stopped:
            self._finish(self.run, self.source, result, t_wall, SessionState.stopped)
        except (SessionError, SlamError, DriverError, SettingsError, ValueError, OSError) as e:
            self._fail(result, str(e))
        except Exception as e:  # noqa: BLE001 - a bug: this session fails, the service goes on
            log.exception("session %s crashed", self.sid)
            self._fail(result, f"internal error: {type(e).__name__}: {e}")
        finally:
            if feed is not None:
                feed.stop()
            if self.source is not None:
                try:
                    self.source.close()
                except Exception:  # noqa: BLE001
                    log.warning("session %s: closing its source failed", self.sid)
            if self.recording is not None:
                self.recording.close()
            if self.run is not None:
                self.run.close()  # this process ends without the interpreter's teardown: its spilled submaps go now
            self.store.close()

    def _open_source(self) -> SessionSource:
        info = self.info
        if info.kind == SessionKind.upload:
            return open_recording(Path(info.source), SessionKind.upload)
        svc = self.spec.settings.get("service", {})
        return open_session_source(info.source, Path(self.spec.data_dir), drive=info.drive, ingest_channel=self.ingest,
                                   drive_limits=self.spec.drive_limits, source_roots=svc.get("source_roots"),
                                   allowed_links=svc.get("allowed_links"))

    def _wait_ready(self, src: SessionSource) -> bool:
        while not self.control.stop.is_set():
            if src.wait_ready(0.2):
                src.intrinsics = src.ingest.intrinsics if src.ingest is not None else src.intrinsics
                return src.intrinsics is not None
            self._alive()
        return False

    def _settings(self, src: SessionSource) -> FusemapSettings:
        merged = deep_merge(deep_merge(self.spec.settings, src.settings_overrides), self.info.settings or {})
        return load_settings(None, merged)

    def _alive(self) -> None:
        if time.monotonic() - self._last_emit >= ALIVE_PERIOD_S:
            self.emit(Alive())

    # -- one frame after another -------------------------------------------------------------------------
    def _loop(self, run: Run, src: SessionSource, feed: LiveFeed | None, result: PipelineResult) -> None:
        pipeline = run.pipeline
        rig = run.rig
        wheel_ref = WheelPrior(rig.calibration, rig.T_base_camera, rig.T_base_camera) if rig.has_wheels else None
        events = None if feed is not None else src.events()
        t0 = time.perf_counter()
        last_flush = last_map = 0.0
        tracker = None
        counts = {"ticks_received": 0, "imu_received": 0, "poses_received": 0}
        while True:
            self._between_frames(run, counts)
            if self.control.stop.is_set():
                break
            item = feed.next(0.2) if feed is not None else next(events, END)  # type: ignore[arg-type]
            now = time.monotonic()
            if feed is not None:
                stalled = now - feed.last_frame_monotonic > STALL_S
                if stalled != self.info.stalled:
                    self._change(stalled=stalled)
                    log.warning("session %s: %s", self.sid, "camera stalled: no frame for over a second" if stalled else "frames again")
                if feed.error is not None and item is END:
                    raise feed.error
            if self.recording is not None and self.recording.failure:
                break
            self._alive()
            if item is None:
                continue
            if item is END:
                break
            if isinstance(item, WheelTicks):
                pipeline.add_wheel_ticks(item)
                if wheel_ref is not None:
                    wheel_ref.add_wheel_ticks(item)
                counts["ticks_received"] += 1
                self.recording.sample(item)  # type: ignore[union-attr]
                continue
            if isinstance(item, ImuSample):
                pipeline.add_imu(item)
                counts["imu_received"] += 1
                self.recording.sample(item)  # type: ignore[union-attr]
                continue
            if isinstance(item, PoseStamped):
                pipeline.add_pose(item)
                counts["poses_received"] += 1
                self.recording.sample(item)  # type: ignore[union-attr]
                continue
            if isinstance(item, RawFrame):
                try:  # an ingest client's frame, decoded now that the loop takes it
                    item = self.ingest.decode(item)  # type: ignore[union-attr]
                except (IngestError, InputError) as e:
                    self.emit(DecodeError(f"frame at {item.stamp_ns}: {e}"))
                    continue
            if not isinstance(item, RgbdFrame):
                continue
            if src.intrinsics is not None and (item.intrinsics.width, item.intrinsics.height) != (src.intrinsics.width, src.intrinsics.height):
                log.warning("session %s: frame of size %dx%d dropped, the camera is %dx%d", self.sid,
                            item.intrinsics.width, item.intrinsics.height, src.intrinsics.width, src.intrinsics.height)
                continue
            self.recording.frame(item)  # type: ignore[union-attr]
            outcome = pipeline.process(item)
            result.outcomes.append(outcome.kept())
            result.seconds = time.perf_counter() - t0
            self._integrated += 1
            T_wheel = wheel_ref.predict(outcome.stamp_ns) if wheel_ref is not None else None
            self._on_frame(run, outcome, result, T_wheel, feed, src, item, counts)
            if self.spec.map_deltas and now - last_map >= self.spec.map_update_period_s:
                last_map = now
                tracker = self._map_update(pipeline, tracker)
            if now - last_flush >= FLUSH_PERIOD_S:
                last_flush = now
                self.store.flush()
                self.recording.flush()  # type: ignore[union-attr]
        if tracker is not None:
            tracker.close()
        self.info.ticks_received = counts["ticks_received"]
        self.info.imu_received = counts["imu_received"]
        self.info.poses_received = counts["poses_received"]

    def _map_update(self, pipeline: Any, tracker: Any) -> Any:
        """Once a period, for the live view: the surface of the blocks written since the last update
        while a browser watches it; the whole map at the first update, after one connects, or when the
        view asks again (it was started again); nothing at all while none watches (no extraction, and
        the tracker is dropped, so no written block is collected either: the next watched update starts a
        new tracker with the whole map; a tracker kept across a short unwatched spell missed nothing).
        Returns the tracker to keep."""
        from slam.map_delta import MapChangeTracker

        if not self.control.map_watched:
            if tracker is not None:
                tracker.close()
            return None
        if tracker is None or self.control.resend_map.is_set():
            self.control.resend_map.clear()
            tracker = tracker or MapChangeTracker(pipeline.map)
            delta = tracker.full_snapshot()
        else:
            delta = tracker.delta()
        if delta is not None:
            self.emit(MapChanged(delta))
        return tracker

    def _final_map(self, pipeline: Any) -> None:
        """The whole map once more as the session ends, watched or not: an ended session's view keeps
        its final map (a browser that connects later finds it there)."""
        if pipeline.map.empty:
            return
        from slam.map_delta import MapChangeTracker

        tracker = MapChangeTracker(pipeline.map)
        try:
            self.emit(MapChanged(tracker.full_snapshot()))
        except (SlamError, RuntimeError, ValueError) as e:
            log.warning("session %s: the final map could not be sent to the live view: %s", self.sid, e)
        finally:
            tracker.close()

    def _between_frames(self, run: Run, counts: dict[str, int]) -> None:
        """External poses in order, then the requests that need the pipeline."""
        poses, requests = self.control.take()
        for p in poses:
            run.pipeline.add_pose(p.pose)
            counts["poses_received"] += 1
            self.recording.sample(p.pose)  # type: ignore[union-attr]
        if poses:
            self.emit(Changed({"poses_received": counts["poses_received"]}))
        for r in requests:
            self.emit(Changed({"busy": r.kind}))  # the service's watchdog waits longer meanwhile
            self.emit(self._answer(run, r))
            self.emit(Changed({"busy": None}))

    def _answer(self, run: Run, r: Request) -> Reply:
        try:
            if r.kind == "mesh":
                return Reply(r.id, self.requests.mesh(run, self._integrated))
            if r.kind == "occupancy":
                stamps, poses = self._tracks
                return Reply(r.id, self.requests.occupancy(run, self._integrated, np.asarray(stamps, np.int64), np.asarray(poses)))
            if r.kind == "fusion":
                state = self.requests.fusion(run, r.args.get("mode"), r.args.get("params", {}), self._T_now)
                self._change(fusion=run.fusion, fusion_state=state)
                return Reply(r.id, state)
            return Reply(r.id, error=SessionError(f"unknown request {r.kind!r}"))
        except Exception as e:  # noqa: BLE001 - handed to the route that asked
            if not isinstance(e, (SessionError, InputError, SlamError, OSError, ValueError)):
                log.exception("session %s: request %s failed", self.sid, r.kind)
            return Reply(r.id, error=_portable(e))

    def _on_frame(self, run: Run, o: FrameOutcome, result: PipelineResult, T_wheel: np.ndarray | None,
                  feed: LiveFeed | None, src: SessionSource, frame: RgbdFrame, counts: dict[str, int]) -> None:
        cov = fusion_control.position_covariance(run.prior)
        self.store.append_pose("integrated", o.stamp_ns, o.T_world_camera)
        self.store.append_pose("visual", o.stamp_ns, o.tracking.T_world_camera)
        if T_wheel is not None:
            self.store.append_pose("wheel", o.stamp_ns, T_wheel)
        self.recording.outputs(o.stamp_ns, run.fusion, o.T_world_camera, o.tracking.T_world_camera, T_wheel,  # type: ignore[union-attr]
                               o.tracking.status)
        self._tracks[0].append(o.stamp_ns)
        self._tracks[1].append(o.T_world_camera)
        self._positions[o.index] = o.T_world_camera[:3, 3].copy()
        self._T_now = o.T_world_camera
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
            info.loop_closures += 1
            event = {"frames": [lc.i, lc.j], "kind": lc.kind, "residual_m": lc.residual_m, "correction_m": lc.correction_m}
            log.info("session %s: %s between frames %d and %d (residual %.3f m)", self.sid, lc.kind, lc.i, lc.j, lc.residual_m)
            ends = (self._positions[lc.i], self._positions[lc.j]) if lc.i in self._positions and lc.j in self._positions else None
            self.emit(LoopClosed(_json_safe(event), ends))
        figures = {"frames": info.frames, "fps": info.fps, "tracking_state": info.tracking_state,
                   "lost_frames": info.lost_frames, "lost_spans": [list(s) for s in info.lost_spans],
                   "dropped_frames": info.dropped_frames, "progress": info.progress, "loop_closures": info.loop_closures,
                   **counts}
        small = None  # the camera's image in the live view: only while a browser watches it
        if self.spec.map_deltas and self.control.map_watched:
            small = np.ascontiguousarray(frame.colour[::4, ::4] if frame.colour.shape[1] > 200 else frame.colour)
        self.emit(FrameDone(
            o.index, o.stamp_ns, o.T_world_camera, o.tracking.T_world_camera, T_wheel, o.tracking.status, cov,
            dict(run.pipeline.last_stage_seconds), figures, feed.depth if feed is not None else 0, small, frame.intrinsics,
        ))

    # -- the end ------------------------------------------------------------------------------------------
    def _finish(self, run: Run | None, src: SessionSource | None, result: PipelineResult, t_wall: float,
                state: SessionState) -> None:
        self.store.close()
        if self.control.parent_gone.is_set():
            return  # the service is gone: what was flushed is kept, the next service lists it interrupted
        fatal = self.recording.failure if self.recording is not None else None
        self.emit(Changed({"busy": "writing results"}))
        if run is not None and result.frames:
            # the poses the pose graph now gives each frame (loop closures), as MappingPipeline.run does
            result.outcomes = run.pipeline.corrected(result.outcomes)
            try:
                write_results(
                    run, result, self.store.folder, source_name=self.info.source,
                    groundtruth=src.groundtruth() if src is not None else None,
                    wall_seconds=time.perf_counter() - t_wall, write_map=not (src is not None and src.live),
                    extra={"session": self.sid, "dropped_frames": self.info.dropped_frames,
                           "ticks_received": self.info.ticks_received, "imu_received": self.info.imu_received},
                )
                self._write_plots(src)
            except (SlamError, OSError, ValueError) as e:
                self._fail(result, f"mapping finished but its results could not be written: {e}")
                return
            if self.spec.map_deltas:
                self._final_map(run.pipeline)  # after the results: a service that is stopping waits for those
        final = {"frames": result.frames, "ticks_received": self.info.ticks_received,
                 "imu_received": self.info.imu_received, "poses_received": self.info.poses_received,
                 "finished_at": now_iso()}
        if fatal:
            self.emit(Ended({**final, "state": SessionState.failed.value, "error": fatal}))
            return
        progress = 1.0 if state == SessionState.done and self.info.progress is not None else self.info.progress
        self.emit(Ended({**final, "state": state.value, "progress": progress}))
        log.info("session %s %s after %d frames", self.sid, state.value, result.frames)

    def _write_plots(self, src: SessionSource | None) -> None:
        gt = src.groundtruth() if src is not None else None
        if gt is None:
            return
        from slam.evaluation import EvaluationError
        from app.plots import write_plots

        trajs = {}
        for which in ("integrated", "visual", "wheel"):
            t = self.store.trajectory(which)
            if t is not None and len(t) > 2:
                trajs[{"integrated": self.info.fusion}.get(which, which)] = t
        try:
            write_plots(self.store.folder, gt, trajs)
        except (EvaluationError, ValueError) as e:
            log.warning("session %s: no plots: %s", self.sid, e)

    def _fail(self, result: PipelineResult, error: str) -> None:
        error = error.strip().splitlines()[0] if error.strip() else "failed"
        self.store.close()
        try:
            write_failure(self.store.folder, self.info.fusion, result, error)
        except OSError:
            pass
        log.error("session %s failed: %s", self.sid, error)
        self.emit(Ended({"state": SessionState.failed.value, "error": error, "finished_at": now_iso(), "frames": result.frames}))


def _portable(e: BaseException) -> BaseException:
    """An exception that pickles (its type kept where it can be rebuilt from its message)."""
    try:
        import pickle

        pickle.loads(pickle.dumps(e))
        return e
    except Exception:  # noqa: BLE001
        return SessionError(f"{type(e).__name__}: {e}")


def _json_safe(d: dict[str, Any]) -> dict[str, Any]:
    """NaN and inf become None (JSON has neither)."""
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}


class _Described:
    """A session source seen by the run factory."""

    def __init__(self, src: SessionSource) -> None:
        if src.intrinsics is None:
            raise InputError("the source has not said which camera it is; an ingest client must send its camera first")
        self.intrinsics = src.intrinsics
        self._rig = src.rig

    def rig(self):  # noqa: ANN201 - slam.rig.Rig
        return self._rig()


def notice_handler(emit: Any) -> logging.Handler:
    """Log records of the simulated robot (a tour lap ended) also go to the page as notices."""

    class _ToNotice(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            try:
                emit(Notice(record.getMessage()))
            except Exception:  # noqa: BLE001 - a notice must never stop the engine
                pass

    h = _ToNotice(logging.INFO)
    return h
