"""Faults at the service's edges, on a real ``fusemap serve``: an oversize WebSocket message is
refused (1009) and the session goes on; a client cut off in the middle of a WebSocket frame
leaves the session as it was; a client gone mid-upload leaves no partial file and frees
its upload slot; too many uploads at once get 503 with Retry-After; too many sessions get 429."""

from __future__ import annotations

import json
import socket
import sys
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "app" / "service"))
from service_server import TOKEN, Server  # noqa: E402

BOUNDARY = "fusemapboundary"


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    d = tmp_path_factory.mktemp("faults")
    cfg = d / "config.yaml"
    cfg.write_text("service:\n  max_sessions: 2\n  max_uploads_at_once: 1\n  max_ws_message_mb: 1\n  max_upload_mb: 5\n")
    s = Server(d / "data", config=cfg).start()
    yield s
    s.stop()


def upload_files(server: Server) -> list[Path]:
    up = server.data_dir / "uploads"
    return [p for p in up.rglob("*") if p.is_file()] if up.exists() else []


def partial_upload(server: Server, body_bytes: int) -> socket.socket:
    """An upload whose client sends the headers and ``body_bytes`` of a 4 MB file, then stalls."""
    head = (f'--{BOUNDARY}\r\nContent-Disposition: form-data; name="file"; filename="rec.zip"\r\n'
            "Content-Type: application/zip\r\n\r\n").encode()
    total = len(head) + 4_000_000 + len(f"\r\n--{BOUNDARY}--\r\n")
    s = socket.create_connection(("127.0.0.1", server.port), timeout=30)
    s.sendall((f"POST /api/v1/uploads HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {TOKEN}\r\n"
               f"Content-Type: multipart/form-data; boundary={BOUNDARY}\r\nContent-Length: {total}\r\n\r\n").encode())
    s.sendall(head + b"PK\x03\x04" + b"\0" * (body_bytes - 4))
    return s


def wait_for(cond, limit_s: float = 30.0) -> bool:
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.2)
    return False


def test_a_client_gone_mid_upload_leaves_no_partial_file_and_frees_the_slot(server) -> None:
    s = partial_upload(server, 1_000_000)
    assert wait_for(lambda: sum(p.stat().st_size for p in upload_files(server)) > 0), "the upload never reached the disk"
    with server.client() as c:  # meanwhile the one upload slot is taken
        r = c.post("/api/v1/uploads", files={"file": ("other.zip", b"PK", "application/zip")})
        assert r.status_code == 503, r.text
        assert r.headers.get("retry-after") and "try again" in r.json()["detail"]
    s.close()  # the client goes away half-way
    assert wait_for(lambda: upload_files(server) == []), upload_files(server)
    with server.client() as c:  # the slot is free again: this upload is read (and refused as no recording)
        assert wait_for(lambda: c.post("/api/v1/uploads", files={"file": ("n.txt", b"hello", "text/plain")}).status_code == 422)
    assert upload_files(server) == []


def test_an_oversize_websocket_message_is_refused_and_the_session_goes_on(server) -> None:
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    with server.client() as c:
        sid = c.post("/api/v1/sessions", json={"source": "ingest"}).json()["id"]
    url = server.url.replace("http", "ws") + f"/api/v1/sessions/{sid}/ingest?token={TOKEN}"
    try:
        with connect(url, max_size=2**24, open_timeout=30) as ws:
            ws.send(json.dumps({"type": "camera", "width": 8, "height": 6, "fx": 10, "fy": 10, "cx": 4, "cy": 3}))
            ws.send(json.dumps({"type": "ticks", "stamp_ns": 1, "left": 0, "right": 0}))
            with pytest.raises(ConnectionClosed) as closed:
                ws.send(b"FMF1" + b"\0" * 2_000_000)  # over max_ws_message_mb: 1
                ws.recv(timeout=30)
                ws.recv(timeout=30)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009, closed.value
        with connect(url, open_timeout=30) as ws:  # the client reconnects; what was received is kept
            ws.send(json.dumps({"type": "ticks", "stamp_ns": 2, "left": 1, "right": 1}))
            time.sleep(1.0)
        with server.client() as c:
            s = c.get(f"/api/v1/sessions/{sid}").json()
            assert s["state"] == "running", s
            assert wait_for(lambda: c.get(f"/api/v1/sessions/{sid}/ingest").json()["received"]["ticks"] == 2)
    finally:
        with server.client() as c:
            c.post(f"/api/v1/sessions/{sid}/stop")


def half_websocket_frame(server: Server, path: str, claimed: int, sent: int) -> None:
    """A raw WebSocket client: the opening handshake, then one masked binary frame whose header
    claims ``claimed`` payload bytes of which ``sent`` are written before the TCP connection is cut."""
    import base64
    import os
    import struct

    s = socket.create_connection(("127.0.0.1", server.port), timeout=30)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall((f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
               f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    answer = b""
    while b"\r\n\r\n" not in answer:
        answer += s.recv(4096)
    assert answer.startswith(b"HTTP/1.1 101"), answer[:80]
    mask = os.urandom(4)
    body = b"FMF1" + b"\0" * (sent - 4)
    s.sendall(bytes([0x82, 0x80 | 127]) + struct.pack(">Q", claimed) + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(body)))
    s.close()  # gone mid-frame


def test_a_client_gone_mid_websocket_frame_leaves_the_session_unaffected(server) -> None:
    from websockets.sync.client import connect

    with server.client() as c:
        sid = c.post("/api/v1/sessions", json={"source": "ingest"}).json()["id"]
    path = f"/api/v1/sessions/{sid}/ingest?token={TOKEN}"
    url = server.url.replace("http", "ws") + path
    try:
        with connect(url, open_timeout=30) as ws:
            ws.send(json.dumps({"type": "camera", "width": 8, "height": 6, "fx": 10, "fy": 10, "cx": 4, "cy": 3}))
            ws.send(json.dumps({"type": "ticks", "stamp_ns": 1, "left": 0, "right": 0}))
            time.sleep(0.5)
        half_websocket_frame(server, path, claimed=500_000, sent=100_000)
        with connect(url, open_timeout=30) as ws:  # the client comes back; what it sent before is kept
            ws.send(json.dumps({"type": "ticks", "stamp_ns": 2, "left": 1, "right": 1}))
            time.sleep(1.0)
        with server.client() as c:
            assert wait_for(lambda: c.get(f"/api/v1/sessions/{sid}/ingest").json()["received"]["ticks"] == 2)
            got = c.get(f"/api/v1/sessions/{sid}/ingest").json()["received"]
            assert got["frames"] == 0, got  # the cut frame was never taken as one
            s = c.get(f"/api/v1/sessions/{sid}").json()
            assert s["state"] == "running" and not s["error"], s
    finally:
        with server.client() as c:
            c.post(f"/api/v1/sessions/{sid}/stop")


def test_too_many_sessions_get_429_with_a_reason(server) -> None:
    with server.client() as c:
        made = []
        try:
            for _ in range(2):
                r = c.post("/api/v1/sessions", json={"source": "ingest"})
                assert r.status_code == 201, r.text
                made.append(r.json()["id"])
            r = c.post("/api/v1/sessions", json={"source": "ingest"})
            assert r.status_code == 429, r.text
            assert "limit 2" in r.json()["detail"] and "stop one first" in r.json()["detail"]
        finally:
            for sid in made:
                c.post(f"/api/v1/sessions/{sid}/stop")
        r = c.post("/api/v1/sessions", json={"source": "ingest"})  # stopped sessions free their slots
        assert r.status_code == 201, r.text
        c.post(f"/api/v1/sessions/{r.json()['id']}/stop")
