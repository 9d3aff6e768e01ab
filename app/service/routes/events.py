"""Server-Sent Events of a session: state, pose, loop closures, end (for pages and scripts)."""

from __future__ import annotations

import asyncio
import json
from collections.abc import AsyncIterator

from fastapi import APIRouter, Request
from sse_starlette.sse import EventSourceResponse

from app.service.deps import Manager
from app.service.routes import AUTH, NOT_FOUND
from app.sessions.session import Session

router = APIRouter(tags=["events"])


@router.get("/sessions/{session_id}/events", response_class=EventSourceResponse,
            responses={**AUTH, **NOT_FOUND, 200: {"content": {"text/event-stream": {}}, "description": "the event stream"}})
async def events(session_id: str, request: Request, manager: Manager) -> EventSourceResponse:
    s = manager.get(session_id)

    async def stream() -> AsyncIterator[dict]:
        if not isinstance(s, Session) or not s.info.state.active and s.finished.is_set():
            yield {"event": "state", "data": json.dumps(s.snapshot().as_dict())}
            yield {"event": "end", "data": json.dumps(s.snapshot().as_dict())}
            return
        sub = s.bus.subscribe(asyncio.get_running_loop())
        try:
            while True:
                if await request.is_disconnected():
                    return
                e = await sub.get(timeout=1.0)
                if e is None:  # nothing for a second: the state again, so a page sees the session is alive
                    yield {"event": "state", "data": json.dumps(s.snapshot().as_dict())}
                    if s.finished.is_set():
                        yield {"event": "end", "data": json.dumps(s.snapshot().as_dict())}
                        return
                    continue
                yield {"event": e.name, "data": json.dumps(e.data)}
                if e.name == "end":
                    return
        finally:
            s.bus.unsubscribe(sub)

    return EventSourceResponse(stream(), ping=15)
