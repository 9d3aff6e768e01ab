"""scripts/setup.sh waits for a package manager that holds the dpkg/apt lock, with a timeout.

The lock is a temporary file (FUSEMAP_APT_LOCKS), held the way dpkg and apt hold theirs (an fcntl
write lock) or with flock(1); the wait function is cut out of setup.sh and run on its own, so the
test never blocks the machine's real package manager.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

SETUP = Path(__file__).resolve().parents[2] / "scripts" / "setup.sh"
RUN_WAIT = (
    f'source <(sed -n "/^# --- apt lock wait/,/^# --- end apt lock wait/p" {SETUP}); '
    "wait_for_apt_lock; echo status=$?"
)

HOLD_FCNTL = """
import fcntl, sys, time
f = open(sys.argv[1], "w")
fcntl.lockf(f, fcntl.LOCK_EX)  # what dpkg and apt do: an fcntl write lock on the whole file
print("held", flush=True)
time.sleep(float(sys.argv[2]))
"""


def holder_fcntl(lock: Path, seconds: float) -> subprocess.Popen:
    p = subprocess.Popen([sys.executable, "-c", HOLD_FCNTL, str(lock), str(seconds)], stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stdout.readline().strip() == "held"
    return p


def holder_flock(lock: Path, seconds: float) -> subprocess.Popen:
    p = subprocess.Popen(["flock", str(lock), "sh", "-c", f"echo held; sleep {seconds}"], stdout=subprocess.PIPE, text=True)
    assert p.stdout is not None and p.stdout.readline().strip() == "held"
    return p


def run_wait(lock: Path, timeout_s: int) -> subprocess.CompletedProcess:
    env = dict(os.environ, FUSEMAP_APT_LOCKS=f"{lock.parent / 'absent'} {lock}", FUSEMAP_APT_LOCK_TIMEOUT=str(timeout_s))
    return subprocess.run(["bash", "-c", RUN_WAIT], env=env, capture_output=True, text=True, timeout=60)


@pytest.fixture
def lock(tmp_path) -> Path:
    p = tmp_path / "lock-frontend"
    p.touch()
    return p


def test_no_holder_no_wait_no_message(lock) -> None:
    r = run_wait(lock, 5)
    assert r.stdout.strip() == "status=0" and r.stderr == ""


def test_a_holder_that_never_lets_go_times_out_with_a_message(lock) -> None:
    p = holder_fcntl(lock, 60)
    try:
        r = run_wait(lock, 2)
    finally:
        p.kill()
        p.wait()
    assert r.stdout.strip() == "status=1", r.stderr
    assert f"process {p.pid} (" in r.stderr and f"on {lock}" in r.stderr
    assert "waiting up to 2 s" in r.stderr
    assert "gave up after 2 s" in r.stderr and "run scripts/setup.sh again" in r.stderr


def test_waits_for_a_holder_that_finishes(lock) -> None:
    p = holder_flock(lock, 2)
    try:
        r = run_wait(lock, 30)
    finally:
        p.wait()
    assert r.stdout.strip() == "status=0", r.stderr
    assert "holds the package lock; waiting up to 30 s" in r.stderr
    assert "the package lock was released after" in r.stderr


def test_setup_sh_waits_before_each_apt_get() -> None:
    text = SETUP.read_text()
    body = text.split("# --- end apt lock wait", 1)[1]
    lines = [line.strip() for line in body.splitlines()]
    apt = [i for i, line in enumerate(lines) if "apt-get" in line and not line.startswith("#")]
    assert len(apt) == 2
    for i in apt:
        assert "DPkg::Lock::Timeout" in lines[i]
        assert any(lines[j].startswith("wait_for_apt_lock") for j in range(i - 2, i))
