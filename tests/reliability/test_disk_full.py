"""The disk fills during a live session (a file-size limit on the running service, prlimit
--fsize: every write past it fails with EFBIG like ENOSPC on a full disk): the recording stops with
a logged error and keeps what it had, a live mesh that does not fit is a 507 (the session goes
on), and when the session ends its mesh cannot be written, so the
session fails with one clear line, keeps no partial mesh, and its trajectory is still served."""

from __future__ import annotations

import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "app" / "service"))
from service_server import Server, wait_state  # noqa: E402

from drivers.logs.reader import open_log  # noqa: E402


def limit_file_size(pid: int, nbytes: int | str) -> None:
    subprocess.run(["prlimit", "--pid", str(pid), f"--fsize={nbytes}"], check=True)


def wait_for(cond, limit_s: float = 240.0) -> None:
    deadline = time.monotonic() + limit_s
    while not cond():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.5)


@pytest.mark.skipif(shutil.which("prlimit") is None, reason="needs prlimit (util-linux) to limit the service's file size")
def test_disk_full_mid_session_fails_cleanly_and_keeps_what_was_written(tmp_path) -> None:
    server = Server(tmp_path / "data").start()
    try:
        with server.client() as c:
            sid = c.post("/api/v1/sessions", json={"source": "sim://lab?seed=1&scale=0.25"}).json()["id"]
            wait_state(c, sid, ("running",), frames=3)
            folder = next((tmp_path / "data").rglob(f"{sid}/session.json")).parent
            rec = folder / "recording.mcap"
            wait_for(lambda: rec.is_file() and rec.stat().st_size >= 1_000_000)  # its first chunk is on disk
            # a live mesh that does not fit: 507 with one line and no partial file
            limit_file_size(server.proc.pid, 4_000)
            r = c.get(f"/api/v1/sessions/{sid}/mesh")
            limit_file_size(server.proc.pid, "unlimited")
            assert r.status_code == 507, r.text
            assert "disk full" in r.json()["detail"] and "\n" not in r.json()["detail"]
            assert not (folder / "mesh_live.tmp.ply").exists()
            limit_file_size(server.proc.pid, rec.stat().st_size + 200_000)  # the next chunk does not fit
            wait_for(lambda: "recording stopped" in server.log.read_text())
            assert "File too large" in server.log.read_text()
            # the session stops itself cleanly and says why (the files that fit are written whole)
            limit_file_size(server.proc.pid, 150_000)
            c.post(f"/api/v1/sessions/{sid}/stop")
            s = wait_state(c, sid, ("failed", "stopped", "done"), timeout=240)
            assert s["state"] == "failed", s
            assert "could not be written" in s["error"] and "disk full" in s["error"] and "\n" not in s["error"]
            text = c.get(f"/api/v1/sessions/{sid}/trajectory", params={"format": "tum"}).text
            kept = [x for x in text.splitlines() if x.strip() and not x.startswith("#")]
            assert len(kept) >= 3
        assert not (folder / "mesh.tmp.ply").exists()  # no partial mesh
    finally:
        server.stop()
    log = open_log(rec)
    chans = log.channels()
    n = sum(1 for _ in log.messages([ch.topic for ch in chans]))
    assert n == sum(ch.count for ch in chans) > 0  # the complete chunk reads; the cut one is reported, not raised
    assert log.problems, "the cut chunk should be named among the problems"
