"""A camera that stops delivering (an ingest client that keeps its socket open and sends only
ticks): the session reports ``stalled`` and keeps answering; when frames return it clears."""

from __future__ import annotations

import json
import struct
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "app" / "service"))
from service_server import TOKEN, Server  # noqa: E402

W, H = 64, 48


def frame(stamp_ns: int) -> bytes:
    yy, xx = np.mgrid[0:H, 0:W]
    depth = (1000 + 5 * xx + 3 * yy).astype("<u2").tobytes()  # a tilted plane, mm
    colour = np.dstack([xx * 4, yy * 5, (xx + yy) * 2]).astype(np.uint8).tobytes()
    header = json.dumps({"stamp_ns": stamp_ns, "depth": {"encoding": "raw16", "width": W, "height": H, "size": len(depth)},
                         "colour": {"encoding": "raw", "width": W, "height": H, "size": len(colour)}}).encode()
    return b"FMF1" + struct.pack("<I", len(header)) + header + depth + colour


def until(cond, limit_s: float = 60.0, step: float = 0.1):
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        v = cond()
        if v:
            return v
        time.sleep(step)
    raise AssertionError("condition not reached")


def test_a_stalled_camera_is_reported_and_clears_when_frames_return(tmp_path) -> None:
    from websockets.sync.client import connect

    server = Server(tmp_path / "data").start()
    try:
        with server.client() as c, connect(server.url.replace("http", "ws") + f"/api/v1/sessions/"
                                           f"{(sid := c.post('/api/v1/sessions', json={'source': 'ingest'}).json()['id'])}"
                                           f"/ingest?token={TOKEN}", open_timeout=30) as ws:
            ws.send(json.dumps({"type": "camera", "width": W, "height": H, "fx": 50.0, "fy": 50.0, "cx": 32.0, "cy": 24.0,
                                "depth_scale": 1000.0}))
            t_ns = time.time_ns()
            for k in range(5):
                ws.send(frame(t_ns + k * 33_000_000))
            until(lambda: c.get(f"/api/v1/sessions/{sid}").json()["frames"] >= 1)
            # the camera stops; the link stays up (ticks keep coming)
            s = until(lambda: (x := c.get(f"/api/v1/sessions/{sid}").json())["stalled"] and x)
            assert s["state"] == "running"
            for k in range(5):
                ws.send(json.dumps({"type": "ticks", "stamp_ns": time.time_ns(), "left": k, "right": k}))
            assert c.get("/healthz").status_code == 200  # the service is not hung
            # frames return
            t_ns = time.time_ns()
            stop_at = time.monotonic() + 60
            while time.monotonic() < stop_at:
                ws.send(frame(t_ns))
                t_ns += 33_000_000
                if not c.get(f"/api/v1/sessions/{sid}").json()["stalled"]:
                    break
                time.sleep(0.05)
            s = c.get(f"/api/v1/sessions/{sid}").json()
            assert not s["stalled"] and s["state"] == "running", s
            assert "camera stalled" in server.log.read_text() and "frames again" in server.log.read_text()
    finally:
        server.stop()
