"""The live view through the API's port, behind the token (a real ``fusemap serve`` on 0.0.0.0 and Debian's
headless chromium): viser listens on loopback only; /viewer/ answers 401 without the token, serves the
page with it and sets an HttpOnly, SameSite=Strict cookie scoped to the view; the view draws in the
browser through the relay; a WebSocket to the view without the token is refused."""

from __future__ import annotations

import asyncio

import httpx
import numpy as np
import psutil
import pytest

from browser_kit import CHROMIUM, FLAGS, serve, wait_for

TOKEN = "viewer-proxy-token-0123456789"


@pytest.fixture(scope="module")
def service(tmp_path_factory):
    with serve(tmp_path_factory.mktemp("viewer-proxy"), TOKEN, host="0.0.0.0") as s:
        yield s


def _listening(pid: int) -> list:
    tree = psutil.Process(pid)
    return [c for p in [tree, *tree.children(recursive=True)] for c in p.net_connections("inet")
            if c.status == psutil.CONN_LISTEN]


def _beyond_loopback(pid: int) -> set[tuple[str, int]]:
    return {(c.laddr.ip, c.laddr.port) for c in _listening(pid) if not c.laddr.ip.startswith("127.") and c.laddr.ip != "::1"}


def test_only_the_api_port_listens_beyond_loopback(service):
    # the view's process starts beside the service: its port listens a moment after /healthz answers
    wait_for(lambda: ("127.0.0.1", service["viewer_port"]) in {(c.laddr.ip, c.laddr.port) for c in _listening(service["pid"])},
             60, "the live view never listened on its loopback port")
    assert _beyond_loopback(service["pid"]) == {("0.0.0.0", service["port"])}


def test_the_view_is_served_by_a_child_process_of_its_own(service):
    """viser builds its scene in Python: in its own process, not under the service's GIL."""
    wait_for(lambda: httpx.get(f"{service['base']}/viewer/?token={TOKEN}", timeout=30).status_code == 200, 60,
             "the live view never answered through /viewer/")
    service_proc = psutil.Process(service["pid"])
    own = {c.laddr.port for c in service_proc.net_connections("inet") if c.status == psutil.CONN_LISTEN}
    assert service["viewer_port"] not in own
    holders = [p for p in service_proc.children(recursive=True)
               if any(c.status == psutil.CONN_LISTEN and c.laddr.port == service["viewer_port"] for c in p.net_connections("inet"))]
    assert len(holders) == 1 and "web.viewer_process" in " ".join(holders[0].cmdline())


def test_the_view_needs_the_token_and_the_first_answer_sets_a_strict_cookie(service):
    base = service["base"]
    r = httpx.get(base + "/viewer/")
    assert r.status_code == 401 and "token" in r.json()["detail"]
    assert httpx.get(base + "/viewer/?token=wrong-token-0123456789").status_code == 401
    assert httpx.get(base + "/viewer/", cookies={"fusemap_viewer": "forged"}).status_code == 401
    r = httpx.get(base + "/viewer/", params={"token": TOKEN})
    assert r.status_code == 200 and "<html" in r.text.lower()
    cookie = r.headers["set-cookie"]
    assert "HttpOnly" in cookie and "samesite=strict" in cookie.lower() and "Path=/viewer" in cookie
    assert TOKEN not in cookie  # the cookie proves the token was shown; it is not the token
    value = r.cookies["fusemap_viewer"]
    again = httpx.get(base + "/viewer/", cookies={"fusemap_viewer": value})
    assert again.status_code == 200 and "set-cookie" not in again.headers
    assert httpx.get(base + "/viewer/", headers={"Authorization": f"Bearer {TOKEN}"}).status_code == 200
    # the cookie opens the view only, not the API
    assert httpx.get(base + "/api/v1/sessions", cookies={"fusemap_viewer": value}).status_code == 401
    # viser's page asks for no file of its own beyond the page; a missing one is viser's 404 behind the token
    assert httpx.get(base + "/viewer/no-such-file.js", params={"token": TOKEN}).status_code == 404
    assert httpx.get(base + "/viewer", params={"token": TOKEN}, follow_redirects=False).headers["location"].startswith("/viewer/")


def test_the_view_socket_is_refused_without_the_token_and_relayed_with_it(service):
    import websockets
    from websockets.asyncio.client import connect

    url = service["base"].replace("http", "ws", 1) + "/viewer"

    async def run() -> None:
        with pytest.raises(websockets.InvalidStatus) as e:
            async with connect(url, subprotocols=["viser-v1.1.1"]):
                pass
        assert e.value.response.status_code == 403
        async with connect(url, subprotocols=["viser-v1.1.1"], additional_headers={"Authorization": f"Bearer {TOKEN}"},
                           max_size=None) as ws:
            assert ws.subprotocol == "viser-v1.1.1"
            first = await asyncio.wait_for(ws.recv(), timeout=60)  # viser greets every client with its scene
            assert isinstance(first, bytes) and len(first) > 0

    asyncio.run(run())


@pytest.mark.skipif(not CHROMIUM.exists(), reason=f"no chromium at {CHROMIUM}: apt-get install -y chromium for the browser tests")
def test_the_view_draws_in_chromium_through_the_relay_and_a_socket_without_the_token_is_refused(service):
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    import cv2

    api = httpx.Client(base_url=service["base"] + "/api/v1", headers={"Authorization": f"Bearer {TOKEN}"}, timeout=60)
    sid = api.post("/sessions", json={"source": "sim://lab?seed=1"}).json()["id"]
    wait_for(lambda: api.get(f"/sessions/{sid}").json()["frames"] >= 10, 180, "the simulated session mapped no frames")
    # with a session's engine running too, still only the API's port beyond loopback
    assert _beyond_loopback(service["pid"]) == {("0.0.0.0", service["port"])}
    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS)
        try:
            # the view, through the relay: the page, then its WebSocket on the cookie the first answer set
            ctx = browser.new_context(viewport={"width": 1000, "height": 700})
            page = ctx.new_page()
            sockets, received = [], []
            page.on("websocket", lambda ws: (sockets.append(ws.url), ws.on("framereceived", lambda f: received.append(1))))
            page.goto(f"{service['base']}/viewer/?token={TOKEN}", timeout=120_000)
            page.wait_for_selector("canvas", timeout=120_000)
            # the scene as it is, then the running session's updates
            wait_for(lambda: len(received) >= 2, 300, "no scene messages reached the view through the relay", page=page)
            assert sockets and all(u.startswith(service["base"].replace("http", "ws", 1) + "/viewer") for u in sockets)
            assert all(str(service["viewer_port"]) not in u for u in sockets)

            def drawn() -> float:
                box = page.locator("canvas").first.bounding_box()  # the page's shot: no wait for a still canvas
                png = page.screenshot(clip=box, timeout=120_000)
                img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
                return float(img.std())

            wait_for(lambda: drawn() > 8, 300, "the view's canvas stayed blank", page=page)
            cookie = next(c for c in ctx.cookies() if c["name"] == "fusemap_viewer")
            assert cookie["httpOnly"] and cookie["sameSite"] == "Strict" and cookie["path"] == "/viewer"
            assert page.evaluate("document.cookie") == ""  # HttpOnly: the page's scripts cannot read it
            ctx.close()

            # another browser without the token: the page is refused, and so is a WebSocket opened by hand
            other = browser.new_context()
            page = other.new_page()
            assert page.goto(f"{service['base']}/healthz").ok
            assert page.goto(f"{service['base']}/viewer/").status == 401
            outcome = page.evaluate(
                """(url) => new Promise((done) => {
                     const ws = new WebSocket(url, "viser-v1.1.1");
                     ws.onopen = () => { done("open"); ws.close(); };
                     ws.onclose = (e) => done("closed " + e.code);
                   })""",
                service["base"].replace("http", "ws", 1) + "/viewer",
            )
            assert outcome.startswith("closed"), outcome
            other.close()
        finally:
            browser.close()
            api.post(f"/sessions/{sid}/stop")
            api.close()
