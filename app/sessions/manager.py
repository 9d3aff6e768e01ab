"""The sessions of one service: created, queued, run, stopped, deleted, and found again after a restart.

At most ``max_running`` sessions map at once (the CPU is shared: one per two cores by default);
the rest wait ``queued`` and start in order as running ones end. Each running session's engine is a
process of its own (``app.engine``), or a Ray task for recordings when ``FUSEMAP_RAY_ADDRESS`` names
a cluster; a source is checked here when the session is created and opened by its engine.
"""

from __future__ import annotations

import logging
import os
import secrets
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from app.engine.process import EngineHandle, LocalEngine, engine_threads
from app.engine.protocol import EngineSpec
from app.sessions.ingest import IngestChannel
from app.sessions.model import SessionError, SessionInfo, SessionKind, SessionLimit, SessionNotFound, SessionState
from app.sessions.session import EngineLimits, Observers, Session
from app.sessions.sources import SessionSource, open_recording, open_session_source
from app.sessions.store import SessionsFolder, SessionStore
from app.settings import FusemapSettings

log = logging.getLogger("fusemap.sessions")


def default_max_running() -> int:
    return max(1, (os.cpu_count() or 2) // 2)


class StoredSession:
    """A session of an earlier run of the service: its folder, nothing running."""

    def __init__(self, info: SessionInfo, store: SessionStore) -> None:
        self.info = info
        self.store = store
        self.run = None
        self.source = None
        self.ingest = None

    def snapshot(self) -> SessionInfo:
        return self.info

    def pose(self):  # noqa: ANN201
        return None

    def trajectory(self, which: str):  # noqa: ANN201
        return None


class SessionManager:
    def __init__(
        self, data_dir: Path, settings: FusemapSettings, max_running: int | None = None, max_sessions: int = 100,
        observers: Callable[[SessionInfo], Observers] | None = None,
    ) -> None:
        self.data_dir = data_dir
        self.settings = settings
        self.max_running = max_running or default_max_running()
        self.max_sessions = max_sessions
        self.folder = SessionsFolder(data_dir)
        # with a Ray cluster named, recordings and uploads map as Ray tasks instead of in this process
        self.ray_address = os.environ.get("FUSEMAP_RAY_ADDRESS") or None
        self._observers = observers or (lambda info: Observers())
        self._lock = threading.RLock()
        self._sessions: dict[str, Session | StoredSession] = {}
        self._queue: list[Session] = []
        self.map_watched = True  # a browser watches the live view (the service says otherwise: watch_maps)
        for info, store in self.folder.recover():
            self._sessions[info.id] = StoredSession(info, store)
        self._closed = False

    # -- creating -------------------------------------------------------------------------------
    def _new_id(self) -> str:
        while True:
            sid = secrets.token_hex(6)
            if sid not in self._sessions:
                return sid

    def create(
        self, source: str, fusion: str = "auto", name: str = "", settings: dict[str, Any] | None = None,
        drive: bool = False, kind: SessionKind | None = None, checked: SessionSource | None = None,
    ) -> Session:
        """A new session over ``source``; checked now (a bad URL or path fails here, not later)."""
        with self._lock:
            active = sum(1 for s in self._sessions.values() if isinstance(s, Session) and s.info.state.active)
            if active >= self.max_sessions:
                raise SessionLimit(f"{active} sessions are queued or running (limit {self.max_sessions}); stop one first")
        self._check_fusion(fusion)
        self._check_settings(settings)
        takes_ingest = source.strip() == "ingest" or "camera=ingest" in source or (
            source.startswith(("tcp://", "serial://")) and "camera=" not in source)
        if checked is None:
            try:
                svc = self.settings.service
                checked = open_session_source(source, self.data_dir, drive=drive, check_only=True,
                                              drive_limits=(svc.max_drive_speed_m_s, svc.max_drive_turn_rad_s),
                                              source_roots=svc.source_roots, allowed_links=svc.allowed_links)
            except OSError as e:
                raise SessionError(f"cannot open {source[:80]!r}: {e.strerror or e}") from None
        kind = kind or checked.kind
        sid = self._new_id()
        info = SessionInfo(sid, source, kind, name=self._unique_name(name or source), fusion=fusion,
                           settings=settings or {}, drive=drive or "drive=1" in source, total_frames=checked.total_frames)
        store = self.folder.store(sid)
        store.create(info)
        obs = self._observers(info)
        session = Session(info, store, self._engine(info, store, takes_ingest, obs), obs, self._limits())
        if takes_ingest:
            session.ingest = IngestChannel(forward=session.forward_ingest)
        with self._lock:
            self._sessions[sid] = session
            self._queue.append(session)
        log.info("session %s created: %s (%s)", sid, source, info.kind.value)
        self._schedule()
        return session

    def _unique_name(self, name: str) -> str:
        """``name``, or ``name #2``, ``#3``... when a session listed has it already."""
        with self._lock:
            taken = {s.info.name for s in self._sessions.values()}
        if name not in taken:
            return name
        n = 2
        while f"{name} #{n}" in taken:
            n += 1
        return f"{name} #{n}"

    def _engine(self, info: SessionInfo, store: SessionStore, ingest: bool, obs: Observers) -> EngineHandle:
        svc = self.settings.service
        spec = EngineSpec(
            session=info.as_dict(), folder=store.folder, data_dir=self.data_dir,
            settings=self.settings.model_dump(mode="json"),
            drive_limits=(svc.max_drive_speed_m_s, svc.max_drive_turn_rad_s),
            record_mcap=obs.record_mcap, map_deltas=obs.view is not None, map_watched=self.map_watched,
            map_update_period_s=obs.map_update_period_s,
            ingest=ingest, log_level=logging.getLogger().getEffectiveLevel(),
        )
        if self.ray_address and info.kind in (SessionKind.upload, SessionKind.recording):
            from app.engine.ray_engine import RayEngine

            return RayEngine(spec, self.ray_address)
        return LocalEngine(spec, nice=svc.engine_nice, threads=engine_threads(self.max_running))

    def _limits(self) -> EngineLimits:
        svc = self.settings.service
        return EngineLimits(memory_mb=svc.engine_memory_mb or None, watchdog_s=svc.engine_watchdog_s)

    def create_upload(self, folder: Path, display: str, fusion: str = "auto", settings: dict[str, Any] | None = None) -> Session:
        """A session mapping an uploaded recording (``folder`` under the data dir's uploads/, removed
        with the session); ``SessionError`` when it is not a recording fusemap reads."""
        src = open_recording(folder, SessionKind.upload)
        s = self.create(str(folder), fusion, display, settings, kind=SessionKind.upload, checked=src)
        uploads = (self.data_dir / "uploads").resolve()
        if folder.resolve().is_relative_to(uploads):
            s.info.upload_dir = str(uploads / folder.resolve().relative_to(uploads).parts[0])
        s.store.save_info(s.info)
        return s

    def _check_fusion(self, fusion: str) -> None:
        from app.runs import FUSION_CHOICES

        if fusion not in FUSION_CHOICES:
            raise SessionError(f"unknown fusion mode {fusion!r}; choose one of {', '.join(FUSION_CHOICES)}")

    def _check_settings(self, settings: dict[str, Any] | None) -> None:
        if not settings:
            return
        from app.settings import SettingsError, load_settings

        try:
            load_settings(None, settings)
        except SettingsError as e:
            raise SessionError(str(e).splitlines()[0]) from e

    # -- running ---------------------------------------------------------------------------------
    def _schedule(self) -> None:
        with self._lock:
            if self._closed:
                return
            running = sum(1 for s in self._sessions.values() if isinstance(s, Session) and s.info.state == SessionState.running)
            while self._queue and running < self.max_running:
                s = self._queue.pop(0)
                if s.info.state != SessionState.queued:
                    continue
                s.info.state = SessionState.running
                threading.Thread(target=self._run, args=(s,), name=f"run-{s.info.id}", daemon=True).start()
                running += 1

    def _run(self, s: Session) -> None:
        s.start()
        s.finished.wait()
        self._schedule()

    # -- reading ---------------------------------------------------------------------------------
    def get(self, sid: str) -> Session | StoredSession:
        with self._lock:
            s = self._sessions.get(sid)
        if s is None:
            raise SessionNotFound(f"no session {sid!r}; GET /api/v1/sessions lists them")
        return s

    def list(self) -> list[Session | StoredSession]:
        with self._lock:
            return sorted(self._sessions.values(), key=lambda s: s.info.created_at)

    def running(self) -> list[Session]:
        return [s for s in self.list() if isinstance(s, Session) and s.info.state == SessionState.running]

    # -- ending ----------------------------------------------------------------------------------
    def stop(self, sid: str, wait_s: float = 0.0) -> Session | StoredSession:
        s = self.get(sid)
        if isinstance(s, Session):
            with self._lock:
                if s.info.state == SessionState.queued:
                    if s in self._queue:
                        self._queue.remove(s)
                    s.cancel_queued()
                    s.finished.set()
                    return s
            s.request_stop()
            if wait_s:
                s.finished.wait(wait_s)
        return s

    def watch_maps(self, watched: bool) -> None:
        """A browser began (True) or stopped (False) watching the live view: running engines send map
        updates only while one does; an engine started later is told at its start."""
        self.map_watched = watched
        with self._lock:
            running = [s for s in self._sessions.values() if isinstance(s, Session)]
        for s in running:
            s.watch_map(watched)

    def resend_maps(self, ids: list[str]) -> None:
        """The live view started again: these running sessions send their whole maps to it."""
        for sid in ids:
            with self._lock:
                s = self._sessions.get(sid)
            if isinstance(s, Session):
                s.resend_map()

    def delete(self, sid: str) -> None:
        s = self.get(sid)
        if isinstance(s, Session) and s.info.state.active:
            self.stop(sid)
            s.finished.wait(30)
        with self._lock:
            self._sessions.pop(sid, None)
        s.store.remove()
        view = getattr(getattr(s, "obs", None), "view", None)
        if view is not None:
            view.remove()
        up = getattr(s.info, "upload_dir", None)
        if up and Path(up).resolve().is_relative_to((self.data_dir / "uploads").resolve()):
            import shutil

            shutil.rmtree(Path(up), ignore_errors=True)
        log.info("session %s deleted", sid)

    def close(self, wait_s: float = 8.0) -> None:
        """Stop every session (the service is shutting down): each engine writes its results within
        ``wait_s`` in all (a container's stop grants 10 s), else it is killed and keeps what it flushed."""
        import time

        with self._lock:
            self._closed = True
            live = [s for s in self._sessions.values() if isinstance(s, Session) and s.info.state.active]
        for s in live:
            if s.info.state == SessionState.queued:
                s.cancel_queued()
                continue
            s.request_stop()
        deadline = time.monotonic() + wait_s
        for s in live:
            s.finished.wait(max(0.0, deadline - time.monotonic()))
        for s in live:
            if not s.finished.is_set():
                log.warning("session %s: its engine did not finish in %.0f s; ended", s.info.id, wait_s)
                s.engine.kill()
        for s in live:
            s.finished.wait(5.0)
