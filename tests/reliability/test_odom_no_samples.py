"""``fusemap odom record`` / ``listen`` that received nothing say why and exit non-zero."""

from __future__ import annotations

import socket
import threading

import typer
from typer.testing import CliRunner

from app.commands import odom


def cli() -> typer.Typer:
    app = typer.Typer()
    odom.register(app)

    @app.callback()
    def _root() -> None:
        """fusemap (test shell)"""

    return app


def closed_port() -> int:
    """A loopback port nobody listens on (bound, then released)."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


class Bridge:
    """A TCP listener that accepts the host and sends ``payload`` (possibly nothing), like a bridge
    whose board is unpowered or speaks something else."""

    def __init__(self, payload: bytes = b"") -> None:
        self.payload = payload
        self.server = socket.socket()
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(1)
        self.port = self.server.getsockname()[1]
        self.conns: list[socket.socket] = []
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            conn, _ = self.server.accept()
        except OSError:
            return
        self.conns.append(conn)
        if self.payload:
            conn.sendall(self.payload)

    def close(self) -> None:
        for c in self.conns:
            c.close()
        self.server.close()


def test_record_with_the_link_down_the_whole_time_says_so_and_exits_1(tmp_path) -> None:
    out = tmp_path / "wheel.txt"
    url = f"tcp://127.0.0.1:{closed_port()}"
    result = CliRunner().invoke(cli(), ["odom", "record", url, "--out", str(out), "--seconds", "0.5"])
    assert result.exit_code == 1, result.output
    assert "wrote 0 samples" not in result.output
    assert f"no samples: the link {url} was down the whole" in result.output
    assert "Connection refused" in result.output and "holds only the header" in result.output
    assert out.read_text().startswith("# stamp left right")  # the file is still there, header only
    assert "Traceback" not in result.output


def test_record_from_a_silent_bridge_says_nothing_arrived(tmp_path) -> None:
    bridge = Bridge()
    try:
        url = f"tcp://127.0.0.1:{bridge.port}"
        result = CliRunner().invoke(
            cli(), ["odom", "record", url, "--out", str(tmp_path / "w.txt"), "--seconds", "0.5"]
        )
    finally:
        bridge.close()
    assert result.exit_code == 1, result.output
    assert "was up but sent no encoder lines" in result.output


def test_record_of_garbage_only_names_the_last_protocol_error(tmp_path) -> None:
    bridge = Bridge(b"$E,0,0,0,0,0*0000\r\n" * 5 + b"hello\n")
    try:
        url = f"tcp://127.0.0.1:{bridge.port}"
        result = CliRunner().invoke(
            cli(), ["odom", "record", url, "--out", str(tmp_path / "w.txt"), "--seconds", "0.5"]
        )
    finally:
        bridge.close()
    assert result.exit_code == 1, result.output
    assert "none of its 6 lines was a valid sample" in result.output
    assert "last error: no_start" in result.output


def test_listen_with_the_link_down_exits_1() -> None:
    url = f"tcp://127.0.0.1:{closed_port()}"
    result = CliRunner().invoke(cli(), ["odom", "listen", url, "--seconds", "0.5"])
    assert result.exit_code == 1, result.output
    assert "was down the whole" in result.output
