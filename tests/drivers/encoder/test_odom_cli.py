"""``fusemap odom listen`` and ``record`` against the virtual board over TCP."""

from __future__ import annotations

import math

import typer
from typer.testing import CliRunner

from app.commands import odom
from drivers.encoder.virtual_board import VirtualBoard


def cli() -> typer.Typer:
    app = typer.Typer()
    odom.register(app)

    @app.callback()
    def _root() -> None:
        """fusemap (test shell)"""

    return app


def straight(t: float) -> tuple[int, int]:
    return int(t * 20_000), int(t * 20_000)  # both wheels 1 rev/s: straight ahead


def test_record_writes_the_wheel_txt_layout(tmp_path) -> None:
    out = tmp_path / "wheel.txt"
    with VirtualBoard(straight, rate_hz=100) as board:
        host, port = board.serve_tcp()
        result = CliRunner().invoke(cli(), ["odom", "record", f"tcp://{host}:{port}", "--out", str(out), "--seconds", "1.5"])
    assert result.exit_code == 0, result.output
    lines = out.read_text().splitlines()
    assert lines[0].startswith("# stamp left right")
    rows = [line.split() for line in lines[1:]]
    assert len(rows) >= 50 and all(len(r) == 5 for r in rows)
    stamps = [float(r[0]) for r in rows]
    assert all(b > a for a, b in zip(stamps, stamps[1:]))
    seqs = [int(r[3]) for r in rows]
    assert seqs == list(range(seqs[0], seqs[0] + len(rows)))
    assert all(int(r[1]) == board.history[int(r[3])][0] for r in rows)
    assert f"wrote {len(rows)} samples" in result.output


def test_listen_prints_rate_errors_and_dead_reckoned_pose() -> None:
    with VirtualBoard(straight, rate_hz=100) as board:
        host, port = board.serve_tcp()
        result = CliRunner().invoke(
            cli(), ["odom", "listen", f"tcp://{host}:{port}", "--seconds", "2.2", "--track-width", "0.4"]
        )
    assert result.exit_code == 0, result.output
    status = [line for line in result.output.splitlines() if " Hz  seq " in line]
    assert len(status) >= 2
    # straight ahead at 2*pi*0.1 m/s: x grows, y and yaw stay 0
    x = float(status[-1].split("pose x ")[1].split()[0])
    assert 0.5 * 2 * math.pi * 0.1 < x < 2.5 * 2 * math.pi * 0.1
    assert "y +0.000 m yaw +0.0 deg" in status[-1] and "bad 0 missed 0" in status[-1]
    assert "0 bad lines" in result.output


def test_bad_url_exits_with_a_hint() -> None:
    result = CliRunner().invoke(cli(), ["odom", "listen", "udp://somewhere:1", "--seconds", "0.1"])
    assert result.exit_code == 2
    assert "tcp://HOST:PORT" in result.output
