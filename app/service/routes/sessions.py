"""Sessions: create from a source, list, get, stop, delete."""

from __future__ import annotations

from fastapi import APIRouter, Response
from starlette.concurrency import run_in_threadpool

from app.service.deps import Manager
from app.service.routes import AUTH, INVALID, NOT_FOUND
from app.service.schemas import Problem, SessionCreate, SessionPublic

router = APIRouter(tags=["sessions"])


def public(s) -> SessionPublic:  # noqa: ANN001 - Session | StoredSession
    return SessionPublic(**{k: v for k, v in s.snapshot().as_dict().items() if k in SessionPublic.model_fields})


@router.get("/sessions", response_model=list[SessionPublic], responses=AUTH)
def list_sessions(manager: Manager) -> list[SessionPublic]:
    return [public(s) for s in manager.list()]


@router.post("/sessions", response_model=SessionPublic, status_code=201,
             responses={**AUTH, **INVALID, 400: {"model": Problem, "description": "the source cannot be opened"},
                        429: {"model": Problem, "description": "too many sessions at once"}})
async def create_session(body: SessionCreate, manager: Manager) -> SessionPublic:
    # opening a source reads files or plans a simulation: off the event loop
    s = await run_in_threadpool(manager.create, body.source, body.fusion, body.name, body.settings, body.drive)
    return public(s)


@router.get("/sessions/{session_id}", response_model=SessionPublic, responses={**AUTH, **NOT_FOUND})
def get_session(session_id: str, manager: Manager) -> SessionPublic:
    return public(manager.get(session_id))


@router.post("/sessions/{session_id}/stop", response_model=SessionPublic, responses={**AUTH, **NOT_FOUND})
async def stop_session(session_id: str, manager: Manager) -> SessionPublic:
    s = await run_in_threadpool(manager.stop, session_id, 10.0)
    return public(s)


@router.delete("/sessions/{session_id}", status_code=204, response_class=Response, responses={**AUTH, **NOT_FOUND})
async def delete_session(session_id: str, manager: Manager) -> Response:
    await run_in_threadpool(manager.delete, session_id)
    return Response(status_code=204)
