"""Byte transports to the encoder board: serial port (pyserial) and TCP (the WiFi serial bridge).

``open_transport(url)`` picks one from the URL scheme; ``ReconnectingLink`` wraps either and keeps
reconnecting with exponential backoff, recording every outage instead of raising.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol
from urllib.parse import parse_qs, urlparse

from drivers import DriverError


class LinkLost(DriverError):
    """The transport cannot deliver bytes now (closed, unplugged, refused); reconnecting may help."""


class Transport(Protocol):
    description: str

    def open(self) -> None: ...
    def read(self, timeout: float) -> bytes: ...  # b"" on timeout; LinkLost when the link is gone
    def write(self, data: bytes) -> None: ...
    def close(self) -> None: ...


class SerialTransport:
    """A serial port; ``serial:///dev/ttyUSB0?baud=115200``. 8N1, no flow control."""

    def __init__(self, port: str, baud: int = 115200) -> None:
        self.port, self.baud = port, baud
        self.description = f"serial {port} at {baud} baud"
        self._ser = None

    def open(self) -> None:
        import serial  # pyserial; imported here so the TCP path does not need it

        try:
            self._ser = serial.Serial(self.port, self.baud, bytesize=8, parity="N", stopbits=1, timeout=0.1)
        except (serial.SerialException, OSError) as err:
            raise LinkLost(
                f"cannot open {self.port}: {err}; check the cable, the device name (ls /dev/ttyUSB* /dev/ttyACM*) "
                "and that your user is in the dialout group"
            ) from err

    def read(self, timeout: float) -> bytes:
        import serial

        if self._ser is None:
            raise LinkLost(f"{self.description} is not open")
        try:
            self._ser.timeout = timeout
            return self._ser.read(self._ser.in_waiting or 1)
        except (serial.SerialException, OSError) as err:
            raise LinkLost(f"{self.description} failed while reading: {err}; was the adapter unplugged?") from err

    def write(self, data: bytes) -> None:
        import serial

        if self._ser is None:
            raise LinkLost(f"{self.description} is not open")
        try:
            self._ser.write(data)
        except (serial.SerialException, OSError) as err:
            raise LinkLost(f"{self.description} failed while writing: {err}") from err

    def close(self) -> None:
        if self._ser is not None:
            try:
                self._ser.close()
            finally:
                self._ser = None


class TcpTransport:
    """A TCP client to the serial-to-TCP bridge; ``tcp://192.168.4.1:8880``."""

    def __init__(self, host: str, port: int, connect_timeout: float = 2.0) -> None:
        self.host, self.port, self.connect_timeout = host, port, connect_timeout
        self.description = f"tcp {host}:{port}"
        self._sock: socket.socket | None = None

    def open(self) -> None:
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout)
        except OSError as err:
            raise LinkLost(
                f"cannot connect to {self.host}:{self.port}: {err}; check that the bridge is powered, on the same "
                "network, and listening on that port"
            ) from err
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._sock = sock

    def read(self, timeout: float) -> bytes:
        if self._sock is None:
            raise LinkLost(f"{self.description} is not connected")
        self._sock.settimeout(timeout)
        try:
            data = self._sock.recv(4096)
        except TimeoutError:
            return b""
        except OSError as err:
            raise LinkLost(f"{self.description} failed while reading: {err}") from err
        if not data:
            raise LinkLost(f"{self.description} was closed by the bridge")
        return data

    def write(self, data: bytes) -> None:
        if self._sock is None:
            raise LinkLost(f"{self.description} is not connected")
        try:
            self._sock.sendall(data)
        except OSError as err:
            raise LinkLost(f"{self.description} failed while writing: {err}") from err

    def close(self) -> None:
        if self._sock is not None:
            try:
                self._sock.close()
            finally:
                self._sock = None


def _serial_from_url(url: str) -> Transport:
    u = urlparse(url)
    port = (u.netloc + u.path) or ""
    if not port:
        raise DriverError(f"serial URL {url!r} names no device; write it as serial:///dev/ttyUSB0?baud=115200")
    query = parse_qs(u.query)
    baud_text = query.get("baud", ["115200"])[0]
    if not baud_text.isdigit() or int(baud_text) <= 0:
        raise DriverError(f"baud {baud_text!r} in {url!r} is not a positive integer; the board uses ?baud=115200")
    return SerialTransport(port, int(baud_text))


def _tcp_from_url(url: str) -> Transport:
    u = urlparse(url)
    try:
        port = u.port
    except ValueError as err:
        raise DriverError(f"bad port in {url!r}: {err}; write it as tcp://HOST:PORT") from err
    if not u.hostname or port is None:
        raise DriverError(f"TCP URL {url!r} needs a host and a port: write it as tcp://HOST:PORT, e.g. tcp://192.168.4.1:8880")
    return TcpTransport(u.hostname, port)


TRANSPORTS: dict[str, Callable[[str], Transport]] = {"serial": _serial_from_url, "tcp": _tcp_from_url}


def open_transport(url: str) -> Transport:
    """The transport for a URL (not yet opened): serial:///dev/ttyUSB0?baud=115200 or tcp://HOST:PORT."""
    scheme = urlparse(url).scheme
    if scheme not in TRANSPORTS:
        raise DriverError(
            f"unknown encoder link {url!r}; use one of: serial:///dev/ttyUSB0?baud=115200, tcp://HOST:PORT"
        )
    return TRANSPORTS[scheme](url)


@dataclass(frozen=True)
class LinkEvent:
    kind: str  # "connected", "lost", "reconnected"
    at_s: float  # monotonic seconds
    down_s: float = 0.0  # for "reconnected": how long the link was down
    error: str = ""


class ReconnectingLink:
    """A transport that reconnects by itself: read() returns b"" while the link is down, never raises."""

    def __init__(
        self,
        transport: Transport,
        backoff_initial_s: float = 0.05,
        backoff_max_s: float = 2.0,
        monotonic: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.transport = transport
        self.backoff_initial_s = backoff_initial_s
        self.backoff_max_s = backoff_max_s
        self._monotonic, self._sleep = monotonic, sleep
        self.connected = False
        self.events: list[LinkEvent] = []
        self.last_error = ""
        self.reconnects = 0
        self._backoff = backoff_initial_s
        self._next_try = 0.0
        self._down_since: float | None = None
        self._ever_connected = False

    def _try_connect(self) -> None:
        now = self._monotonic()
        if now < self._next_try:
            return
        try:
            self.transport.open()
        except LinkLost as err:
            self.last_error = str(err)
            self._next_try = now + self._backoff
            self._backoff = min(self._backoff * 2.0, self.backoff_max_s)
            return
        self.connected = True
        self._backoff = self.backoff_initial_s
        if self._ever_connected:
            self.reconnects += 1
            down = now - (self._down_since if self._down_since is not None else now)
            self.events.append(LinkEvent("reconnected", now, down_s=down))
        else:
            self.events.append(LinkEvent("connected", now))
        self._ever_connected = True
        self._down_since = None

    def _lost(self, err: LinkLost) -> None:
        now = self._monotonic()
        self.last_error = str(err)
        self.connected = False
        self._down_since = now
        self._next_try = now + self._backoff
        self.events.append(LinkEvent("lost", now, error=str(err)))
        self.transport.close()

    def read(self, timeout: float) -> bytes:
        if not self.connected:
            self._try_connect()
            if not self.connected:
                wait = max(0.0, min(timeout, self._next_try - self._monotonic()))
                self._sleep(wait)
                return b""
        try:
            return self.transport.read(timeout)
        except LinkLost as err:
            self._lost(err)
            return b""

    def write(self, data: bytes) -> bool:
        """Sends data; False (and the outage recorded) when the link is down."""
        if not self.connected:
            return False
        try:
            self.transport.write(data)
            return True
        except LinkLost as err:
            self._lost(err)
            return False

    def close(self) -> None:
        self.transport.close()
        self.connected = False
