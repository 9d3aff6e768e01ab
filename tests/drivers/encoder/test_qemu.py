"""The real firmware (simulated-encoder board file) in QEMU netduinoplus2, read by the host driver.

QEMU's second serial port is USART2. Skips when the ARM toolchain or QEMU is not installed.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest

from drivers.encoder.protocol import ERR_RANGE, Command, Reply, crc16
from drivers.encoder.source import EncoderSource
from drivers.encoder.transport import ReconnectingLink, TcpTransport

FIRMWARE = Path(__file__).resolve().parents[3] / "firmware"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def qemu_elf(tmp_path_factory) -> Path:
    for tool in ("qemu-system-arm", "arm-none-eabi-gcc", "cmake"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} not installed: apt-get install qemu-system-arm gcc-arm-none-eabi libnewlib-arm-none-eabi cmake")
    build = tmp_path_factory.mktemp("fw-arm")
    toolchain = FIRMWARE / "cmake" / "arm-none-eabi-toolchain.cmake"
    subprocess.run(["cmake", "-S", FIRMWARE, "-B", build, f"-DCMAKE_TOOLCHAIN_FILE={toolchain}"], check=True, capture_output=True)
    subprocess.run(["cmake", "--build", build, "--target", "fusemap-encoder-qemu.elf", "-j2"], check=True, capture_output=True)
    return build / "fusemap-encoder-qemu.elf"


def test_firmware_in_qemu_streams_clean_samples_and_answers_commands(qemu_elf: Path) -> None:
    port = free_port()
    qemu = subprocess.Popen(
        ["qemu-system-arm", "-M", "netduinoplus2", "-kernel", str(qemu_elf), "-display", "none", "-monitor", "none",
         "-serial", "null", "-serial", f"tcp:127.0.0.1:{port},server=on,wait=off"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )
    try:
        source = EncoderSource(ReconnectingLink(TcpTransport("127.0.0.1", port), 0.05, 0.2))
        ticks = []
        deadline = time.monotonic() + 20.0
        while len(ticks) < 150 and time.monotonic() < deadline:
            ticks += source.poll(0.05)
        assert len(ticks) >= 150, f"only {len(ticks)} samples; {source.link.last_error}"
        assert source.command(Command("PING"), timeout_s=3.0).value == 1
        # out of range: the host encoder refuses it, so frame it by hand to test the board's check
        source.replies.clear()
        source.link.write(b"$RATE,500*" + f"{crc16(b'RATE,500'):04X}".encode() + b"\r\n")
        deadline = time.monotonic() + 3.0
        while not source.replies and time.monotonic() < deadline:
            ticks += source.poll(0.05)
        assert list(source.replies) == [Reply(False, "RATE", ERR_RANGE)]
        ticks += source.poll(0.2)
        source.close()
    finally:
        qemu.terminate()
        qemu.wait(timeout=5)
    stats = source.parser.stats
    # the board streams before we connect (wait=off), so the first bytes may be the tail of a
    # line: one unframed fragment at connection is normal, anything else is not
    assert stats.seq_gaps == 0
    assert stats.bad_lines == 0 or (stats.bad_lines == 1 and dict(stats.errors) == {"no_start": 1}), stats
    # the simulated wheels: left +20 counts/ms, right -10 counts/ms; a sample every 10 ticks of 1 ms
    assert [t.seq for t in ticks] == list(range(ticks[0].seq, ticks[0].seq + len(ticks)))
    assert all((b.left - a.left, b.right - a.right) == (200, -100) for a, b in zip(ticks, ticks[1:]))
    span_us = ticks[-1].device_time_us - ticks[0].device_time_us
    assert span_us == pytest.approx((len(ticks) - 1) * 10_000, rel=0.01)
