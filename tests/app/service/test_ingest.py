"""A remote client streams a TUM folder over the ingest WebSocket, with wheel ticks at 100 Hz."""

from __future__ import annotations

import json
import subprocess
import sys

from slam.evaluation import ate
from slam.trajectory_io import read_tum

from service_server import ROOT, TOKEN, wait_state


def _client(server, folder, *extra):
    r = subprocess.run([sys.executable, "examples/ingest_client.py", str(folder), "--url", server.url, "--token", TOKEN, *extra],
                       cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def _mapped_ate(api, sid, gt, tmp_path):
    p = tmp_path / f"{sid}.tum"
    p.write_text(api.get(f"/api/v1/sessions/{sid}/trajectory").text)
    return ate(gt, read_tum(p), align=True).rmse


def test_streaming_at_30_hz_loses_no_tick_and_counts_the_dropped_frames(server, api, fr1_rpy_head, tmp_path):
    out = _client(server, fr1_rpy_head, "--rate", "30", "--ticks-hz", "100")
    s = wait_state(api, out["session"], ("done",))
    assert out["errors"] == []
    assert s["ticks_received"] == out["sent"]["ticks"] > 400  # every tick reached the engine
    assert s["imu_received"] == out["sent"]["imu"]
    # every frame sent was mapped or counted as dropped
    assert s["frames"] + s["dropped_frames"] == out["sent"]["frames"] == 150
    assert out["acknowledged"]["frames"] == 150


def test_a_throttled_stream_maps_like_the_folder(server, api, fr1_rpy_head, tmp_path):
    out = _client(server, fr1_rpy_head, "--lockstep", "--ticks-hz", "0")
    s = wait_state(api, out["session"], ("done",))
    assert s["dropped_frames"] == 0 and s["frames"] == 150 and s["lost_frames"] == 0
    gt = read_tum(fr1_rpy_head / "groundtruth.txt")
    streamed = _mapped_ate(api, out["session"], gt, tmp_path)
    sid = api.post("/api/v1/sessions", json={"source": str(fr1_rpy_head)}).json()["id"]
    wait_state(api, sid, ("done",))
    folder = _mapped_ate(api, sid, gt, tmp_path)
    # JPEG colour is the only difference from the folder's PNG frames
    assert abs(streamed - folder) <= 0.1 * folder, (streamed, folder)
