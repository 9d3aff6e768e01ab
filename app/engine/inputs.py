"""The engine's end of its two inbound pipes: the control commands and an ingest client's stream.

The control reader is a thread of its own, so a stop, a drive command or a request reaches the
engine while its loop maps a frame; the loop picks requests and external poses up between frames.
The ingest stream is read by the feed's reader thread (``PipeIngest.events``): frames arrive as the
client's undecoded bytes and wait in the feed, the one bounded queue, until the loop takes them.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from multiprocessing.connection import Connection
from typing import Any

from app.engine.protocol import Drive, ExternalPose, Request, ResendMap, Stop, WatchMap
from app.sessions.ingest import END_OF_INGEST, CameraAnnouncement, RawFrame, decode_frame
from slam.rig import HANDHELD, Rig
from slam.types import CameraIntrinsics, RgbdFrame

log = logging.getLogger("fusemap.engine")

PARENT_GONE_GRACE_S = 5.0  # after the service is gone the engine flushes what it has, then exits


class ControlReader:
    """Reads commands from the service; EOF means the service is gone (killed or exited)."""

    def __init__(self, conn: Connection, on_drive: Callable[[float, float], None],
                 exit_grace_s: float | None = PARENT_GONE_GRACE_S, map_watched: bool = True) -> None:
        self.conn = conn
        self.exit_grace_s = exit_grace_s  # None: the process is not ended when the service is gone (tests)
        self.on_drive = on_drive
        self.stop = threading.Event()
        self.parent_gone = threading.Event()
        self.resend_map = threading.Event()  # the next map update is the whole map
        self.map_watched = map_watched  # a browser watches the live view: map updates are wanted
        self._lock = threading.Lock()
        self._requests: deque[Request] = deque()
        self._poses: deque[ExternalPose] = deque()
        self._thread = threading.Thread(target=self._read, name="engine-control", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while True:
            try:
                cmd = self.conn.recv()
            except (EOFError, OSError):
                self._service_gone()
                return
            if isinstance(cmd, Stop):
                self.stop.set()
            elif isinstance(cmd, Drive):
                try:
                    self.on_drive(cmd.linear_m_s, cmd.angular_rad_s)
                except Exception as e:  # noqa: BLE001 - a bad command must not end the engine
                    log.warning("drive command refused: %s", e)
            elif isinstance(cmd, ExternalPose):
                with self._lock:
                    self._poses.append(cmd)
            elif isinstance(cmd, Request):
                with self._lock:
                    self._requests.append(cmd)
            elif isinstance(cmd, ResendMap):
                self.resend_map.set()
            elif isinstance(cmd, WatchMap):
                self.map_watched = cmd.watched

    def _service_gone(self) -> None:
        self.parent_gone.set()
        self.stop.set()
        # the loop stops at its next frame; if it is stuck inside a native call, do not outlive the service
        if self.exit_grace_s is not None:
            t = threading.Timer(self.exit_grace_s, lambda: os._exit(3))
            t.daemon = True
            t.start()

    def take(self) -> tuple[list[ExternalPose], list[Request]]:
        """The poses and requests that arrived since the last call, in order."""
        with self._lock:
            poses, self._poses = list(self._poses), deque()
            reqs, self._requests = list(self._requests), deque()
        return poses, reqs


class PipeIngest:
    """An ingest client's stream as the session source reads it (the consumer of ``IngestChannel``)."""

    def __init__(self, conn: Connection, stop: threading.Event) -> None:
        self.conn = conn
        self._stop = stop
        self.camera: CameraAnnouncement | None = None
        self._early: deque[Any] = deque()  # samples sent before the camera (kept, in order)
        self._ended = False
        self.dropped_frames = 0  # the feed drops, not this

    def _recv(self, timeout: float) -> Any:
        if self._ended or not self.conn.poll(timeout):
            return None
        try:
            item = self.conn.recv()
        except (EOFError, OSError):
            self._ended = True
            return None
        if item == END_OF_INGEST:
            self._ended = True
            return None
        if isinstance(item, CameraAnnouncement):
            self.camera = item
            return None
        return item

    def wait_ready(self, timeout: float) -> bool:
        """Reads until the client has announced its camera (or ``timeout``)."""
        deadline = time.monotonic() + timeout
        while self.camera is None and not self._ended:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            item = self._recv(left)
            if item is not None:
                self._early.append(item)
        return self.camera is not None or self._ended

    @property
    def intrinsics(self) -> CameraIntrinsics | None:
        return self.camera.intrinsics if self.camera is not None else None

    def rig(self) -> Rig:
        return self.camera.rig if self.camera is not None else HANDHELD

    def events(self) -> Iterator[Any]:
        while self._early:
            yield self._early.popleft()
        while not self._ended and not self._stop.is_set():
            item = self._recv(0.2)
            if item is not None:
                yield item

    def close(self) -> None:
        self._ended = True

    def decode(self, raw: RawFrame) -> RgbdFrame:
        """A frame's images (``IngestError`` when they do not decode)."""
        assert self.camera is not None
        return decode_frame(raw, self.camera)
