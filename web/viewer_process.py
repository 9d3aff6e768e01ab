"""The live 3D view in a process of its own: ``LiveViewer``'s service-facing calls, relayed down a pipe.

viser builds its scene in Python (a message per node, type hints read per handle): in the
service's process it shared one GIL with every HTTP route and doubled the pose route's p99 while
a session mapped. Here the service only appends to a queue; one sender thread pickles what is
queued, in batches, onto a pipe; the child process (``python -m web.viewer_process``, a fresh
interpreter like an engine, a little below the service's priority) runs the ``LiveViewer`` and
its scene. The wiring does not change::

    viewer = ViewerProcess("127.0.0.1", 8080)   # starts the child; returns at once
    view = viewer.session(session_id, title)    # -> RemoteSessionView (update_frame, update_map, ...)
    viewer.close()                              # the child ends; so it does when the service dies

A crash of the view (a native fault in a browser's message, the memory killer) ends neither the
service nor a session: the child is started again (at most ``MAX_RESTARTS`` in ``RESTART_WINDOW_S``),
the sessions it knew are opened again, and ``on_restart`` is told their ids so that running
sessions send their whole map again. The child counts the browsers connected to it and says so
whenever that changes (``watchers``; ``on_watchers(True | False)`` when the view becomes watched or
unwatched): while nobody watches, the engines send no map updates at all. Queued frames are coalesced before they are sent (only the
newest frame of a batch keeps its thumbnail); when the child stops reading, frames beyond
``MAX_QUEUED`` are dropped (the trajectory shows a gap), map updates are kept.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from multiprocessing import Pipe
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from slam.map_delta import MapDelta
from web.scene import FrameView
from web.viewer import viewer_url

log = logging.getLogger("fusemap.viewer")

__all__ = ["RemoteSessionView", "ViewerProcess", "ViewerUnavailable"]

VIEWER_NICE = 5  # below the service (0), above the engines (10)


class ViewerUnavailable(RuntimeError):
    """The live view's process is not running (it could not be started, or was closed)."""


class RemoteSessionView:
    """A session's handle on the view in the child process; every method only appends to a queue."""

    def __init__(self, viewer: "ViewerProcess", session_id: str, title: str) -> None:
        self.viewer = viewer
        self.session_id = session_id
        self.title = title
        self.running = True
        self.removed = False

    def update_frame(self, frame: FrameView) -> None:
        self.viewer._put(("frame", self.session_id, frame))

    def update_map(self, delta: MapDelta | None) -> None:
        if delta is not None:
            self.viewer._put(("map", self.session_id, delta))

    def update_loop_closure(self, i_pos: npt.ArrayLike, j_pos: npt.ArrayLike) -> None:
        """A loop closure between frames at world positions i_pos and j_pos (3,), metres."""
        ends = (np.asarray(i_pos, np.float64).reshape(3), np.asarray(j_pos, np.float64).reshape(3))
        self.viewer._put(("loop", self.session_id, ends))

    def finish(self) -> None:
        self.running = False
        self.viewer._put(("finish", self.session_id, None))

    def remove(self) -> None:
        self.removed = True
        self.viewer._put(("remove", self.session_id, None))
        self.viewer._forget(self.session_id)


def coalesce(batch: Sequence[tuple[str, str, Any]]) -> list[tuple[str, str, Any]]:
    """A batch as it is sent: the thumbnails of all but each session's newest queued frame dropped
    (the view shows only the newest one; every frame still extends the trajectories)."""
    newest: dict[str, int] = {}
    for k, (op, sid, _) in enumerate(batch):
        if op == "frame":
            newest[sid] = k
    out = []
    for k, (op, sid, payload) in enumerate(batch):
        if op == "frame" and newest[sid] != k and payload.colour_thumbnail is not None:
            payload = dataclasses.replace(payload, colour_thumbnail=None)
        out.append((op, sid, payload))
    return out


class ViewerProcess:
    """One live view for every session, served by a child process on ``host:port`` (loopback)."""

    MAX_QUEUED = 20000  # messages waiting for the child before frames are dropped
    MAX_RESTARTS = 5
    RESTART_WINDOW_S = 60.0
    BATCH = 256  # messages per pickled batch at most

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8080,
        on_restart: Callable[[list[str]], None] | None = None,
        nice: int = VIEWER_NICE,
        log_level: int | None = None,
    ) -> None:
        self.host = host
        self.port = port  # the child's viser moves to the next free port if this one is taken: updated when it says so
        self.on_restart = on_restart
        self.nice = nice
        self.log_level = log_level if log_level is not None else logging.getLogger().getEffectiveLevel()
        self.pid: int | None = None
        self.watchers = 0  # browsers connected to the view now
        self.on_watchers: Callable[[bool], None] | None = None  # told when the view becomes watched or unwatched
        self.restarts = 0
        self.dropped_frames = 0
        self._views: dict[str, RemoteSessionView] = {}
        self._queue: collections.deque[tuple[str, str, Any]] = collections.deque()
        self._cond = threading.Condition()
        self._closed = False
        self._ready = threading.Event()
        self._restart_times: collections.deque[float] = collections.deque()
        self._given_up = False
        self._proc: subprocess.Popen | None = None
        self._conn: Connection | None = None
        self._replies: Connection | None = None
        self._described: dict[str, dict[str, Any]] = {}
        self._start_child()
        self._sender = threading.Thread(target=self._send_loop, name="fusemap-viewer-sender", daemon=True)
        self._sender.start()
        self._reader = threading.Thread(target=self._read_replies, name="fusemap-viewer-replies", daemon=True)
        self._reader.start()

    @property
    def url(self) -> str:
        return viewer_url(self.host, self.port)

    @property
    def ready(self) -> bool:
        """The child's server is listening (on ``port``)."""
        return self._ready.is_set()

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    # -- the service-facing calls --------------------------------------------------------------
    def session(self, session_id: str, title: str | None = None) -> RemoteSessionView:
        """The view of a session (opened in the child on first call). Returns at once."""
        with self._cond:
            view = self._views.get(session_id)
            if view is None:
                view = self._views[session_id] = RemoteSessionView(self, session_id, title or session_id)
                self._put(("open", session_id, view.title))
        return view

    def wait_ready(self, timeout_s: float = 60.0) -> bool:
        """Whether the child's server is listening (its port known) within ``timeout_s``."""
        return self._ready.wait(timeout_s)

    def describe(self, timeout_s: float = 10.0) -> dict[str, dict[str, Any]]:
        """What the child's scene holds, per session: map points and chunks, map updates applied,
        frames seen, running, shown; the view's errors under ``"errors"``. Waits until everything queued before the call
        is on screen (or ``timeout_s``); raises ``ViewerUnavailable`` when the child does not answer."""
        token = f"{time.monotonic_ns()}-{threading.get_ident()}"
        self._put(("describe", token, timeout_s))
        deadline = time.monotonic() + timeout_s + 5.0
        with self._cond:
            while token not in self._described:
                left = deadline - time.monotonic()
                if left <= 0 or self._closed:
                    raise ViewerUnavailable("the live view's process did not answer; see the service's log")
                self._cond.wait(min(left, 0.5))
            return self._described.pop(token)

    def close(self) -> None:
        """End the child (its pipe closes; it exits) and the sender."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
            self._cond.notify_all()
        self._sender.join(timeout=5.0)
        self._stop_child()
        self._reader.join(timeout=2.0)

    # -- queue -----------------------------------------------------------------------------------
    def _put(self, msg: tuple[str, str, Any]) -> None:
        with self._cond:
            if self._closed or self._given_up:
                return
            if msg[0] == "frame" and len(self._queue) >= self.MAX_QUEUED:
                self.dropped_frames += 1
                if self.dropped_frames == 1:
                    log.warning("the live view is not keeping up: frames are dropped from its trajectories")
                return
            self._queue.append(msg)
            self._cond.notify()

    def _forget(self, session_id: str) -> None:
        with self._cond:
            self._views.pop(session_id, None)

    def _take(self) -> list[tuple[str, str, Any]] | None:
        with self._cond:
            while not self._queue and not self._closed:
                self._cond.wait(timeout=1.0)
                if not self._queue:
                    return []  # a tick: the child is looked at even when nothing is sent
            if self._closed and not self._queue:
                return None
            n = min(len(self._queue), self.BATCH)
            return [self._queue.popleft() for _ in range(n)]

    # -- the sender thread -----------------------------------------------------------------------
    def _send_loop(self) -> None:
        while True:
            batch = self._take()
            if batch is None:
                return
            if not self.alive and not self._revive():
                continue  # given up: messages are dropped until close()
            if not batch:
                continue
            try:
                self._conn.send(coalesce(batch))  # type: ignore[union-attr]
            except (BrokenPipeError, OSError, EOFError):
                self._revive()

    def _read_replies(self) -> None:
        """The reader thread: the child's ready message (its port) and its answers to describe()."""
        while not self._closed:
            conn = self._replies
            try:
                if conn is None or not conn.poll(0.2):
                    continue
                kind, *rest = conn.recv()
            except (EOFError, OSError):
                time.sleep(0.1)  # the child is gone: the sender starts it again with new pipes
                continue
            if kind == "ready":
                self._on_ready(int(rest[0]))
            elif kind == "watchers":
                self._on_watchers(int(rest[0]))
            elif kind == "described":
                with self._cond:
                    self._described[rest[0]] = rest[1]
                    self._cond.notify_all()

    def _on_ready(self, port: int) -> None:
        if port != self.port:
            log.info("the live view listens on port %d", port)
        self.port = port
        self._ready.set()

    def _on_watchers(self, n: int) -> None:
        with self._cond:  # the reader (the child's count) and the sender (a restart: none) both set it
            was, self.watchers = self.watchers, n
        if (was > 0) != (n > 0) and self.on_watchers is not None:
            try:
                self.on_watchers(n > 0)
            except Exception:  # noqa: BLE001 - the view must not take the service down
                log.exception("telling the sessions whether the live view is watched failed")

    def _revive(self) -> bool:
        """Start the child again after it ended; False once it has ended too often."""
        if self._given_up:
            return False
        cause = self._exit_cause()
        now = time.monotonic()
        while self._restart_times and now - self._restart_times[0] > self.RESTART_WINDOW_S:
            self._restart_times.popleft()
        if len(self._restart_times) >= self.MAX_RESTARTS:
            log.error("the live view's process ended again (%s), %d times in %.0f s; it is not started again: restart "
                      "the service to have the 3D view back (mapping is not affected)", cause, len(self._restart_times) + 1,
                      self.RESTART_WINDOW_S)
            self._given_up = True
            with self._cond:
                self._queue.clear()
            return False
        self._restart_times.append(now)
        log.warning("the live view's process ended (%s); starting it again", cause)
        self._start_child()
        self.restarts += 1
        self._on_watchers(0)  # its browsers reconnect to the new one (viser's page retries) and are counted again
        with self._cond:
            views = list(self._views.values())
            # the sessions it knew, opened again first; what was queued meanwhile follows
            for v in reversed(views):
                if not v.running:
                    self._queue.appendleft(("finish", v.session_id, None))
                self._queue.appendleft(("open", v.session_id, v.title))
        running = [v.session_id for v in views if v.running]
        if self.on_restart is not None and running:
            try:
                self.on_restart(running)
            except Exception:  # noqa: BLE001 - the view must not take the service down
                log.exception("asking the sessions for their maps again failed")
        return True

    def _exit_cause(self) -> str:
        if self._proc is None:
            return "not started"
        rc = self._proc.poll()
        if rc is None:
            self._proc.kill()
            rc = self._proc.wait(5)
            return "its pipe broke"
        if rc < 0:
            try:
                return f"killed by {signal.Signals(-rc).name}"
            except ValueError:
                return f"killed by signal {-rc}"
        return f"exit status {rc}"

    # -- the child -------------------------------------------------------------------------------
    def _start_child(self) -> None:
        self._ready.clear()
        self._close_pipes()
        cmd_r, cmd_w = Pipe(duplex=False)
        rep_r, rep_w = Pipe(duplex=False)
        env = dict(os.environ)
        env.setdefault("OMP_NUM_THREADS", "1")
        root = Path(__file__).resolve().parents[1]
        env["PYTHONPATH"] = os.pathsep.join([str(root), *filter(None, [env.get("PYTHONPATH")])])
        fds = (cmd_r.fileno(), rep_w.fileno())
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "web.viewer_process", *(str(fd) for fd in fds), str(self.nice), self.host,
             str(self.port), str(self.log_level)],
            pass_fds=fds, env=env, start_new_session=True,  # a Ctrl-C in the service's terminal is the service's
            stdout=subprocess.DEVNULL,  # viser's banner names its loopback port, which browsers do not use (/viewer/)
        )
        self.pid = self._proc.pid
        cmd_r.close()  # the child's ends: without the parent's copies, EOF tells each side the other is gone
        rep_w.close()
        self._conn, self._replies = cmd_w, rep_r

    def _close_pipes(self) -> None:
        for conn in (self._conn, self._replies):
            if conn is not None:
                try:
                    conn.close()
                except OSError:
                    pass
        self._conn = self._replies = None

    def _stop_child(self) -> None:
        proc = self._proc
        if self._conn is not None:
            try:
                self._conn.close()  # EOF: the child closes its server and exits
            except OSError:
                pass
            self._conn = None
        if proc is not None:
            try:
                proc.wait(5.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5.0)
        self._close_pipes()


# -- the child's side -------------------------------------------------------------------------------
def serve_view(commands: Connection, replies: Connection, host: str, port: int) -> int:
    """The child's loop: a ``LiveViewer`` fed from ``commands`` until it ends (the service is gone)."""
    from web.viewer import LiveViewer

    viewer = LiveViewer(host, port)
    lock = threading.Lock()  # viser's callbacks and this loop both answer on ``replies``

    def reply(msg: tuple) -> None:
        with lock:
            try:
                replies.send(msg)
            except (BrokenPipeError, OSError):
                pass  # the service is gone: the command pipe ends too

    def watchers(_client: object) -> None:  # a browser came or went: how many watch now
        reply(("watchers", len(viewer.server.get_clients())))

    viewer.server.on_client_connect(watchers)
    viewer.server.on_client_disconnect(watchers)
    reply(("ready", viewer.port))
    views: dict[str, Any] = {}
    try:
        while True:
            try:
                batch = commands.recv()
            except (EOFError, OSError):
                return 0
            for op, sid, payload in batch:
                try:
                    _dispatch(viewer, views, reply, op, sid, payload)
                except Exception as e:  # noqa: BLE001 - one bad message must not end every session's view
                    log.warning("the live view could not apply %s for session %s: %s", op, sid, e)
    finally:
        viewer.close()


def _dispatch(viewer: Any, views: dict[str, Any], reply: Callable[[tuple], None], op: str, sid: str, payload: Any) -> None:
    if op == "open":
        views[sid] = viewer.session(sid, payload)
    elif op == "describe":
        viewer.flush(float(payload))
        reply(("described", sid, _describe(viewer)))
    elif sid in views:
        view = views[sid]
        if op == "frame":
            view.update_frame(payload)
        elif op == "map":
            view.update_map(payload)
        elif op == "loop":
            view.update_loop_closure(*payload)
        elif op == "finish":
            view.finish()
        elif op == "remove":
            view.remove()
            del views[sid]


def _describe(viewer: Any) -> dict[str, Any]:
    out: dict[str, Any] = {"errors": list(viewer.errors)}
    for v in viewer.sessions():
        s = v.scene
        out[v.session_id] = {
            "title": v.title, "running": v.running, "shown": viewer.shown == v.session_id,
            "map_points": s.map_points(), "map_chunks": len(s.map_node_names()), "frames": s.frames_seen,
            "map_updates": sum(1 for u in list(v.stats) if u.kind == "map"),  # list(): a copy taken at once
        }
    return out


def main(argv: list[str]) -> int:
    cmd_fd, rep_fd, nice, host, port, level = int(argv[0]), int(argv[1]), int(argv[2]), argv[3], int(argv[4]), int(argv[5])
    if nice:
        try:
            os.nice(nice)
        except OSError:
            pass
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    logging.getLogger("websockets").setLevel(max(level, logging.WARNING))  # a line per browser otherwise
    return serve_view(Connection(cmd_fd, writable=False), Connection(rep_fd, readable=False), host, port)


if __name__ == "__main__":
    code = main(sys.argv[1:])
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)  # no interpreter teardown: viser's threads and Open3D's destructors are left to the OS
