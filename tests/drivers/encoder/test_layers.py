"""Layering: the engine never needs pyserial or the drivers; the TCP path works without pyserial."""

from __future__ import annotations

import subprocess
import sys

BLOCK = "import sys\nfor name in {names}: sys.modules[name] = None\n"


def run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def test_slam_types_and_wheel_odometry_import_without_pyserial_or_drivers() -> None:
    r = run(BLOCK.format(names=["serial", "drivers", "drivers.encoder"]) + "import slam.types, slam.wheel_odometry")
    assert r.returncode == 0, r.stderr


def test_encoder_tcp_path_imports_without_pyserial() -> None:
    r = run(BLOCK.format(names=["serial"]) + "import drivers.encoder.source, drivers.encoder.virtual_board")
    assert r.returncode == 0, r.stderr
