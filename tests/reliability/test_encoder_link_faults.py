"""Encoder link faults mid-session: the serial adapter unplugged and plugged back (a real
pseudo-terminal behind a stable /dev/serial/by-id-like name), the TCP bridge dropping its
connection, and the bridge losing power (connections refused) and coming back. Each time the gap is
reported once, with the seq numbers missed, and every count afterwards equals the board's."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import pytest
import typer
from typer.testing import CliRunner

from app.commands import odom
from drivers.encoder.source import EncoderSource
from drivers.encoder.transport import ReconnectingLink, SerialTransport, TcpTransport
from drivers.encoder.virtual_board import VirtualBoard
from slam.types import WheelTicks

RATE_HZ = 100


def motion(t: float) -> tuple[int, int]:
    """Both wheels turning (left forward, right back), from just below the signed 32-bit wrap."""
    return 2**31 - 5_000 + int(t * 20_000), -int(t * 7_000)


def poll_until(source: EncoderSource, ticks: list[WheelTicks], done: Callable[[], bool], limit_s: float) -> None:
    deadline = time.monotonic() + limit_s
    while not done():
        assert time.monotonic() < deadline, f"condition not reached in {limit_s} s; link: {source.link.last_error}"
        ticks += source.poll(0.02)


def assert_exact(board: VirtualBoard, source: EncoderSource, ticks: list[WheelTicks], before: int) -> None:
    """One gap between ticks[before-1] and ticks[before], reported as a link loss, and every count
    relative to the first tick equal to the board's own."""
    seqs = [t.seq for t in ticks]
    assert seqs == sorted(set(seqs)), "ticks out of order or repeated"
    assert len(source.gaps) == 1, source.gaps
    gap = source.gaps[0]
    last, first_after = ticks[before - 1], ticks[before]
    assert gap.link_lost
    assert gap.first_missed == last.seq + 1 and gap.missed == first_after.seq - last.seq - 1 >= 10
    assert gap.duration_s == pytest.approx((gap.missed + 1) / RATE_HZ, abs=1e-6)
    assert source.parser.stats.missed_samples == gap.missed
    assert seqs[:before] == list(range(seqs[0], last.seq + 1)) and seqs[before:] == list(range(first_after.seq, seqs[-1] + 1))
    h0 = board.history[ticks[0].seq]
    for t in ticks:
        truth = board.history[t.seq]
        assert (t.left - ticks[0].left, t.right - ticks[0].right) == (truth[0] - h0[0], truth[1] - h0[1]), t.seq
    truth_gap = [board.history[first_after.seq][i] - board.history[last.seq][i] for i in (0, 1)]
    assert [gap.left_change, gap.right_change] == truth_gap  # the motion during the outage, recovered


def test_serial_adapter_unplugged_and_back(tmp_path) -> None:
    with VirtualBoard(motion, rate_hz=RATE_HZ) as board:
        path = board.serve_pty(str(tmp_path / "usb-fusemap-encoder-if00"))
        link = ReconnectingLink(SerialTransport(path), backoff_initial_s=0.05, backoff_max_s=0.2)
        source = EncoderSource(link)
        ticks: list[WheelTicks] = []
        poll_until(source, ticks, lambda: len(ticks) >= 50, 10)
        board.unplug()
        poll_until(source, ticks, lambda: not link.connected, 5)
        before = len(ticks)
        # unplugged for a while: the device name is gone, reopening fails and backs off
        t_end = time.monotonic() + 0.4
        poll_until(source, ticks, lambda: time.monotonic() > t_end, 5)
        assert len(ticks) == before and not link.connected
        assert "cannot open" in link.last_error and "usb-fusemap-encoder-if00" in link.last_error
        board.replug()
        poll_until(source, ticks, lambda: len(ticks) >= before + 50, 10)
        source.close()
    assert [e.kind for e in link.events] == ["connected", "lost", "reconnected"]
    assert link.events[2].down_s >= 0.4
    assert_exact(board, source, ticks, before)


def test_tcp_bridge_powered_off_refuses_then_comes_back() -> None:
    with VirtualBoard(motion, rate_hz=RATE_HZ) as board:
        host, port = board.serve_tcp()
        link = ReconnectingLink(TcpTransport(host, port), backoff_initial_s=0.05, backoff_max_s=0.2)
        source = EncoderSource(link)
        ticks: list[WheelTicks] = []
        poll_until(source, ticks, lambda: len(ticks) >= 50, 10)
        board.bridge_off()
        poll_until(source, ticks, lambda: not link.connected, 5)
        before = len(ticks)
        t_end = time.monotonic() + 0.4
        poll_until(source, ticks, lambda: time.monotonic() > t_end, 5)
        assert len(ticks) == before and "Connection refused" in link.last_error
        board.bridge_on()
        poll_until(source, ticks, lambda: len(ticks) >= before + 50, 10)
        source.close()
    assert [e.kind for e in link.events] == ["connected", "lost", "reconnected"]
    assert_exact(board, source, ticks, before)


def cli() -> typer.Typer:
    app = typer.Typer()
    odom.register(app)

    @app.callback()
    def _root() -> None:
        """fusemap (test shell)"""

    return app


def test_record_across_a_bridge_drop_reports_the_gap_and_keeps_exact_counts(tmp_path) -> None:
    out = tmp_path / "wheel.txt"
    with VirtualBoard(motion, rate_hz=RATE_HZ) as board:
        host, port = board.serve_tcp()

        def drop_mid_recording() -> None:
            while board.sent < 60:
                time.sleep(0.01)
            board.bridge_off()
            time.sleep(0.5)
            board.bridge_on()

        cutter = threading.Thread(target=drop_mid_recording, daemon=True)
        cutter.start()
        result = CliRunner().invoke(cli(), ["odom", "record", f"tcp://{host}:{port}", "--out", str(out), "--seconds", "3"])
        cutter.join(5)
    assert result.exit_code == 0, result.output
    rows = [line.split() for line in out.read_text().splitlines()[1:]]
    seqs = [int(r[3]) for r in rows]
    jumps = [(a, b) for a, b in zip(seqs, seqs[1:]) if b != a + 1]
    assert len(jumps) == 1 and jumps[0][1] - jumps[0][0] - 1 >= 20  # 0.5 s off at 100 Hz
    first = board.history[seqs[0]]
    for r in rows:
        truth = board.history[int(r[3])]
        assert (int(r[1]) - int(rows[0][1]), int(r[2]) - int(rows[0][2])) == (truth[0] - first[0], truth[1] - first[1])
    missed = jumps[0][1] - jumps[0][0] - 1
    assert f"gap: {missed} samples from seq {jumps[0][0] + 1}" in result.output and "link lost" in result.output
    assert "link down: " in result.output and "link up again" in result.output
    assert "1 link gaps" in result.output
