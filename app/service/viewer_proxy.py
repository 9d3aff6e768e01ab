"""The live 3D view through the API's port, behind the token.

viser listens on loopback only (``ServiceConfig.viewer_port``); the service relays its page, its
files and its WebSocket at ``/viewer/``. A browser shows the token once (``/viewer/?token=...``,
the address the operator page embeds); the answer sets a cookie scoped to the view's path
(``HttpOnly``, ``SameSite=Strict``) that carries it for the WebSocket and every later request. A
script may send ``Authorization: Bearer <token>`` instead. Without one of the three: 401 (a
WebSocket is refused before it opens).

The cookie holds an HMAC of the token, not the token: it proves the holder was given the token and
is worth nothing elsewhere (the API does not accept it).
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import logging
from urllib.parse import urlencode

import httpx
import websockets
from websockets.asyncio.client import connect
from fastapi import Request, WebSocket
from fastapi.responses import JSONResponse, RedirectResponse, Response
from starlette.websockets import WebSocketDisconnect

from app.service.security import token_matches

log = logging.getLogger("fusemap.service")
logging.getLogger("httpx").setLevel(logging.WARNING)  # one line per relayed file is noise in the service's log

PREFIX = "/viewer"
COOKIE = "fusemap_viewer"
# hop-by-hop and connection headers are the proxy's own; the rest of viser's answer goes through
_DROP = {"connection", "keep-alive", "transfer-encoding", "te", "trailer", "upgrade", "proxy-authorization",
         "proxy-authenticate", "content-length", "server", "date"}


def cookie_value(token: str) -> str:
    return hmac.new(token.encode("utf-8"), b"fusemap live view", hashlib.sha256).hexdigest()


def authorised(token: str, headers: dict | object, query: dict | object, cookies: dict) -> tuple[bool, bool]:
    """(allowed, by_query): the token in the header, the query or the view's cookie."""
    header = headers.get("authorization", "")  # type: ignore[attr-defined]
    offered = header[7:].strip() if header.lower().startswith("bearer ") else None
    if token_matches(token, offered):
        return True, False
    if token_matches(token, query.get("token")):  # type: ignore[attr-defined]
        return True, True
    return hmac.compare_digest(cookie_value(token), cookies.get(COOKIE, "") or ""), False


def _refused() -> JSONResponse:
    return JSONResponse(
        {"detail": "missing or wrong token: open the live view as /viewer/?token=<token> (the operator page does)"},
        status_code=401, headers={"WWW-Authenticate": "Bearer"},
    )


VIEWER_START_WAIT_S = 30.0  # a request that arrives while the view's process starts waits for it


async def _viewer_port(request_or_ws: Request | WebSocket) -> int | None:
    viewer = request_or_ws.app.state.service.viewer
    if viewer is None:
        return None
    if not viewer.ready and not await asyncio.to_thread(viewer.wait_ready, VIEWER_START_WAIT_S):
        log.warning("live view: its process is not listening after %.0f s", VIEWER_START_WAIT_S)
    return int(viewer.port)


class ViewerProxy:
    """Relays HTTP and WebSocket traffic to viser on ``127.0.0.1:<port>``."""

    def __init__(self) -> None:
        self._client: httpx.AsyncClient | None = None

    def client(self) -> httpx.AsyncClient:
        if self._client is None:
            self._client = httpx.AsyncClient(timeout=httpx.Timeout(30.0, connect=5.0), follow_redirects=False)
        return self._client

    async def close(self) -> None:
        if self._client is not None:
            await self._client.aclose()
            self._client = None

    async def http(self, request: Request, path: str) -> Response:
        token = request.app.state.service.config.token
        ok, by_query = authorised(token, request.headers, request.query_params, request.cookies)
        if not ok:
            return _refused()
        port = await _viewer_port(request)
        if port is None:
            return JSONResponse({"detail": "the live view is off (the service runs with --no-viewer)"}, status_code=404)
        query = urlencode([(k, v) for k, v in request.query_params.multi_items() if k != "token"])
        url = f"http://127.0.0.1:{port}/{path}" + (f"?{query}" if query else "")
        headers = {k: v for k, v in request.headers.items() if k.lower() in ("accept", "accept-language")}
        headers["accept-encoding"] = request.headers.get("accept-encoding", "identity")  # relayed as viser encodes it
        try:
            upstream = await self.client().send(self.client().build_request("GET", url, headers=headers), stream=True)
            try:
                body = b"".join([chunk async for chunk in upstream.aiter_raw()])
            finally:
                await upstream.aclose()
        except httpx.HTTPError as e:
            log.warning("live view: %s: %s", url, e)
            return JSONResponse({"detail": "the live view is not answering; see the service's log"}, status_code=502)
        out = Response(body, status_code=upstream.status_code,
                       headers={k: v for k, v in upstream.headers.items() if k.lower() not in _DROP})
        out.headers["Cache-Control"] = "no-store"
        out.headers["Referrer-Policy"] = "no-referrer"  # the first address holds the token
        out.headers["X-Frame-Options"] = "SAMEORIGIN"
        if by_query:
            out.set_cookie(COOKIE, cookie_value(token), path=PREFIX, httponly=True, samesite="strict",
                           secure=request.url.scheme == "https")
        return out

    async def websocket(self, ws: WebSocket) -> None:
        token = ws.app.state.service.config.token
        ok, _ = authorised(token, ws.headers, ws.query_params, ws.cookies)
        port = await _viewer_port(ws)
        if not ok or port is None:
            await ws.close(code=1008, reason="missing or wrong token" if not ok else "the live view is off")
            return
        subprotocols = list(ws.scope.get("subprotocols") or [])
        try:
            upstream = await connect(f"ws://127.0.0.1:{port}/", subprotocols=subprotocols or None,
                                                max_size=None, compression=None, open_timeout=10)
        except (OSError, websockets.WebSocketException, asyncio.TimeoutError) as e:
            log.warning("live view: WebSocket to viser failed: %s", e)
            await ws.close(code=1011, reason="the live view is not answering")
            return
        await ws.accept(subprotocol=upstream.subprotocol)

        async def to_viser() -> None:
            while True:
                msg = await ws.receive()
                if msg["type"] == "websocket.disconnect":
                    return
                data = msg.get("bytes")
                await upstream.send(data if data is not None else msg.get("text", ""))

        async def to_browser() -> None:
            async for data in upstream:
                if isinstance(data, bytes):
                    await ws.send_bytes(data)
                else:
                    await ws.send_text(data)

        tasks = [asyncio.create_task(to_viser()), asyncio.create_task(to_browser())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            for t in tasks:
                t.cancel()
            for t in tasks:
                with contextlib.suppress(asyncio.CancelledError, WebSocketDisconnect, websockets.WebSocketException,
                                         RuntimeError, OSError):
                    await t
            await upstream.close()
            with contextlib.suppress(RuntimeError, WebSocketDisconnect):
                await ws.close()


def redirect_to_slash(request: Request) -> RedirectResponse:
    q = request.url.query
    return RedirectResponse(f"{PREFIX}/" + (f"?{q}" if q else ""), status_code=307)
