"""A virtual encoder board: speaks protocol v1 on a pseudo-terminal or a TCP port.

It samples a motion (a callable ``t_seconds -> (left, right)`` cumulative counts, or an iterator
of such pairs, one per sample) at a rate, sends ``E`` lines, and answers PING / RST / RATE like
the firmware. Used by the tests and by the simulator; ``history`` keeps the true counts per seq.
"""

from __future__ import annotations

import os
import queue
import select
import socket
import threading
import time
import tty
from collections.abc import Callable, Iterable, Iterator

from drivers.encoder.parser import StreamParser
from drivers.encoder.protocol import (
    ERR_CHECKSUM,
    ERR_MALFORMED,
    ERR_RANGE,
    ERR_UNKNOWN_COMMAND,
    PROTOCOL_VERSION,
    RATE_MAX_HZ,
    RATE_MIN_HZ,
    STATUS_BOOT,
    STATUS_COUNTS_RESET,
    STATUS_RATE_CHANGED,
    STATUS_TX_OVERFLOW,
    Command,
    Reply,
    Sample,
    encode_reply,
    encode_sample,
)

Motion = Callable[[float], tuple[int, int]] | Iterable[tuple[int, int]]

TX_BUFFER = 4096  # bytes the board holds back while the link is slow; beyond that lines are dropped


class VirtualBoard:
    def __init__(self, motion: Motion, rate_hz: int = 100, start_seq: int = 0, history: bool = True) -> None:
        if not RATE_MIN_HZ <= rate_hz <= RATE_MAX_HZ:
            raise ValueError(f"rate_hz must be {RATE_MIN_HZ}..{RATE_MAX_HZ} like the firmware, got {rate_hz}")
        self._motion_fn = motion if callable(motion) else None
        self._motion_it: Iterator[tuple[int, int]] | None = None if callable(motion) else iter(motion)
        self.rate_hz = rate_hz
        self.seq = start_seq
        self.history: dict[int, tuple[int, int]] | None = {} if history else None
        self.sent = 0
        self.dropped = 0
        self.finished = threading.Event()  # set when an iterator motion is exhausted
        self._offset = (0, 0)
        self._last_counts = (0, 0)
        self._status = STATUS_BOOT
        self._rx = StreamParser()
        self._out = bytearray()
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0 = 0.0
        # endpoints
        self._master: int | None = None
        self._slave: int | None = None
        self.pty_path: str | None = None
        self._server: socket.socket | None = None
        self._conn: socket.socket | None = None
        self.address: tuple[str, int] | None = None
        self.link_path: str | None = None  # a stable name for the pty, like /dev/serial/by-id/...
        self._requests: queue.Queue[tuple[Callable[[], None], threading.Event]] = queue.Queue()

    # -- endpoints --------------------------------------------------------------------------------
    def serve_pty(self, link_path: str | None = None) -> str:
        """Start sending on a new pseudo-terminal; returns the path for the host (pyserial) side.

        With ``link_path`` that path is a symbolic link to the pty (as udev's /dev/serial/by-id/
        names are) and is returned instead; ``unplug``/``replug`` then remove and recreate it."""
        self.link_path = link_path
        self._open_pty()
        self._start()
        return link_path or self.pty_path  # type: ignore[return-value]

    def _open_pty(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line editing: a plain 8-bit link like a USB-serial adapter
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        self.pty_path = os.ttyname(slave)
        if self.link_path is not None:
            tmp = f"{self.link_path}.new"
            os.symlink(self.pty_path, tmp)
            os.replace(tmp, self.link_path)

    def _in_board_thread(self, fn: Callable[[], None]) -> None:
        """Run fn between two steps of the board's loop (so no read or write is using the fds)."""
        done = threading.Event()
        self._requests.put((fn, done))
        if not done.wait(5.0):
            raise RuntimeError("the virtual board did not take the request within 5 s")

    def unplug(self) -> None:
        """The USB adapter is pulled: the pty hangs up (the host's reads fail) and its name is gone.
        The board keeps sampling; lines meanwhile are lost."""

        def pull() -> None:
            with self._lock:
                for fd in (self._master, self._slave):
                    if fd is not None:
                        os.close(fd)
                self._master = self._slave = None
                self._out.clear()
            if self.link_path is not None and os.path.lexists(self.link_path):
                os.unlink(self.link_path)

        self._in_board_thread(pull)

    def replug(self) -> str:
        """The adapter is plugged back in: a new pty (a new /dev/pts number) behind the same link path."""
        self._in_board_thread(self._open_pty)
        return self.link_path or self.pty_path  # type: ignore[return-value]

    def bridge_off(self) -> None:
        """The TCP bridge loses power: the connection drops and connections are refused."""

        def off() -> None:
            with self._lock:
                for sock in (self._conn, self._server):
                    if sock is not None:
                        sock.close()
                self._conn = self._server = None
                self._out.clear()

        self._in_board_thread(off)

    def bridge_on(self) -> None:
        """The bridge is back, listening on the same address."""
        assert self.address is not None, "serve_tcp first"

        def on() -> None:
            server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            server.bind(self.address)
            server.listen(1)
            server.setblocking(False)
            self._server = server

        self._in_board_thread(on)

    def serve_tcp(self, host: str = "127.0.0.1", port: int = 0) -> tuple[str, int]:
        """Start sending to whoever connects, one client at a time, like a serial-to-TCP bridge."""
        server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        server.bind((host, port))
        server.listen(1)
        server.setblocking(False)
        self._server = server
        self.address = server.getsockname()[:2]
        self._start()
        return self.address

    def drop_clients(self) -> None:
        """Cut the TCP link (the bridge lost WiFi); the board keeps sampling, lines meanwhile are lost."""
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None
            self._out.clear()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        for fd in (self._master, self._slave):
            if fd is not None:
                os.close(fd)
        self._master = self._slave = None
        if self.link_path is not None and os.path.islink(self.link_path):
            os.unlink(self.link_path)
        for s in (self._conn, self._server):
            if s is not None:
                s.close()
        self._conn = self._server = None

    def __enter__(self) -> "VirtualBoard":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the board --------------------------------------------------------------------------------
    def _start(self) -> None:
        self._t0 = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="virtual-encoder-board", daemon=True)
        self._thread.start()

    def _counts(self, t: float) -> tuple[int, int] | None:
        if self._motion_fn is not None:
            return self._motion_fn(t)
        assert self._motion_it is not None
        try:
            return next(self._motion_it)
        except StopIteration:
            self.finished.set()
            return None

    def _sample(self, t: float) -> None:
        counts = self._counts(t)
        if counts is None:
            return
        self._last_counts = counts
        left, right = counts[0] - self._offset[0], counts[1] - self._offset[1]
        if self.history is not None:
            self.history[self.seq] = (left, right)
        line = encode_sample(Sample(self.seq & 0xFFFFFFFF, round(t * 1e6) & 0xFFFFFFFF, left, right, self._status))
        self.seq += 1
        with self._lock:
            if not self._connected():
                return  # nobody listening: the line is lost, like a UART into an unpowered bridge
            if len(self._out) + len(line) > TX_BUFFER:
                self.dropped += 1
                self._status |= STATUS_TX_OVERFLOW
                return
            self._out += line
        self.sent += 1
        self._status = 0

    def _connected(self) -> bool:
        return self._master is not None or self._conn is not None

    def _reply(self, ok: bool, command: str, value: int) -> None:
        with self._lock:
            self._out += encode_reply(Reply(ok, command, value))

    def _handle(self, data: bytes) -> None:
        before = dict(self._rx.stats.errors)
        for msg in self._rx.feed(data):
            if isinstance(msg, Command):
                if msg.name == "PING":
                    self._reply(True, "PING", PROTOCOL_VERSION)
                elif msg.name == "RST":
                    self._offset = self._last_counts
                    self._status |= STATUS_COUNTS_RESET
                    self._reply(True, "RST", 0)
                elif msg.arg is not None and RATE_MIN_HZ <= msg.arg <= RATE_MAX_HZ:
                    self.rate_hz = msg.arg
                    self._status |= STATUS_RATE_CHANGED
                    self._reply(True, "RATE", msg.arg)
                else:
                    self._reply(False, "RATE", ERR_RANGE)
        for kind, n in self._rx.stats.errors.items():
            for _ in range(n - before.get(kind, 0)):
                if kind == "no_start":
                    continue
                code = {"bad_checksum": ERR_CHECKSUM, "unknown_type": ERR_UNKNOWN_COMMAND}.get(kind, ERR_MALFORMED)
                self._reply(False, "?", code)

    def _pump(self, timeout: float) -> None:
        """Wait up to timeout for input, handle commands, flush output."""
        if self._server is not None and self._conn is None:
            try:
                conn, _ = self._server.accept()
                conn.setblocking(False)
                with self._lock:
                    self._conn = conn
            except BlockingIOError:
                pass
        fd = self._master if self._master is not None else self._conn
        if fd is None:
            time.sleep(timeout)
            return
        try:
            readable, _, _ = select.select([fd], [], [], max(0.0, timeout))
            if readable:
                data = os.read(fd, 4096) if isinstance(fd, int) else fd.recv(4096)
                if data:
                    self._handle(data)
                elif not isinstance(fd, int):
                    self.drop_clients()  # the host hung up
                    return
            with self._lock:
                if self._out:
                    n = os.write(fd, self._out) if isinstance(fd, int) else fd.send(self._out)
                    del self._out[:n]
        except (BlockingIOError, InterruptedError):
            pass
        except OSError:
            if not isinstance(fd, int):
                self.drop_clients()

    def _serve_requests(self) -> None:
        while True:
            try:
                fn, done = self._requests.get_nowait()
            except queue.Empty:
                return
            try:
                fn()
            finally:
                done.set()

    def _run(self) -> None:
        next_us = 0  # device time of the next sample, whole microseconds like the firmware's
        while not self._stop.is_set() and not self.finished.is_set():
            self._serve_requests()
            now = time.monotonic() - self._t0
            if now >= next_us / 1e6:
                self._sample(next_us / 1e6)
                next_us += round(1e6 / self.rate_hz)
                continue
            self._pump(min(next_us / 1e6 - now, 0.005))
        # send what is left, then stay reachable for commands until closed
        while not self._stop.is_set():
            self._serve_requests()
            self._pump(0.01)
