"""schemathesis over the whole OpenAPI document of a real ``fusemap serve`` on loopback: with the
token no route answers a server error; without it (or with a wrong one) every /api/v1 route and
WebSocket refuses (401 / close before accept). The session routes get a real session's id."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import httpx
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "app" / "service"))
from service_server import TOKEN, Server, wait_state  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
SCHEMATHESIS = Path(sys.executable).with_name("schemathesis")


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    d = tmp_path_factory.mktemp("apifuzz")
    server = Server(d / "data").start()
    with server.client() as c:
        r = c.post("/api/v1/sessions", json={"source": "sim://lab?seed=1&scale=0.25"})
        assert r.status_code == 201, r.text
        sid = r.json()["id"]
        wait_state(c, sid, ("running", "done"), frames=3)
    yield server, sid, d
    server.stop()


def _schemathesis(server: Server, folder: Path, sid: str, headers: list[str], examples: int) -> subprocess.CompletedProcess:
    cfg = folder / "schemathesis.toml"
    cfg.write_text(f'[parameters]\n"path.session_id" = "{sid}"\n')
    cmd = [str(SCHEMATHESIS), "--config-file", str(cfg), "run", server.url + "/openapi.json", "-c", "not_a_server_error",
           "-n", str(examples), "--request-timeout", "60", "--seed", "1"]
    for h in headers:
        cmd += ["-H", h]
    return subprocess.run(cmd, cwd=folder, capture_output=True, text=True, timeout=900)


def test_every_api_route_refuses_without_the_token(live) -> None:
    server, sid, _ = live
    doc = httpx.get(server.url + "/openapi.json", timeout=30).json()
    checked = 0
    for path, ops in doc["paths"].items():
        if not path.startswith("/api/v1"):
            continue
        url = server.url + path.replace("{session_id}", sid).replace("{name}", "x.png")
        for method in ops:
            for headers in ({}, {"Authorization": "Bearer wrong-" + TOKEN}, {"Authorization": "Basic " + TOKEN}):
                r = httpx.request(method.upper(), url, headers=headers, timeout=30,
                                  params={"token": "nope"} if headers == {} and checked % 2 else None)
                assert r.status_code == 401, (method, path, headers, r.status_code, r.text[:200])
                assert "token" in r.json()["detail"].lower()
            checked += 1
    assert checked >= 15
    with server.client() as c:  # the session was not touched by any of them
        assert c.get(f"/api/v1/sessions/{sid}").status_code == 200


@pytest.mark.parametrize("route", ["ingest", "drive"])
def test_websockets_refuse_without_the_token(live, route) -> None:
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    server, sid, _ = live
    ws_url = server.url.replace("http", "ws") + f"/api/v1/sessions/{sid}/{route}"
    for url in (ws_url, ws_url + "?token=wrong"):
        with pytest.raises(InvalidStatus) as err:
            with connect(url, open_timeout=30):
                pass
        assert err.value.response.status_code in (401, 403)


def test_schemathesis_with_the_token_finds_no_server_error(live) -> None:
    server, sid, folder = live
    r = _schemathesis(server, folder, sid, [f"Authorization: Bearer {TOKEN}"], examples=5)
    summary = r.stdout[-3000:]
    assert r.returncode == 0, summary
    assert "passed" in summary and "failed" not in summary.split("SUMMARY")[-1].lower(), summary
