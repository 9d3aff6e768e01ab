"""Velocity commands to a drivable session (the simulated rig; a robot-side bridge for a real one).

A command holds for 0.5 s; without a new one the robot stops (the dead-man rule). Speeds are
clamped to the service's limits (``service.max_drive_speed_m_s``, ``max_drive_turn_rad_s``).
"""

from __future__ import annotations

import json

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from app.service.deps import Manager, Service, websocket_authorised
from app.service.routes import AUTH, CONFLICT, INVALID, NOT_FOUND
from app.service.schemas import DriveAccepted, DriveCommand
from app.sessions.model import SessionConflict, SessionError
from app.sessions.session import Session

router = APIRouter(tags=["drive"])
socket_router = APIRouter(tags=["drive"])  # WebSockets check the token themselves


def _clamp(cmd: DriveCommand, service) -> tuple[float, float]:  # noqa: ANN001
    svc = service.config.settings.service
    v = max(-svc.max_drive_speed_m_s, min(svc.max_drive_speed_m_s, cmd.linear_m_s))
    w = max(-svc.max_drive_turn_rad_s, min(svc.max_drive_turn_rad_s, cmd.angular_rad_s))
    return v, w


def _drive(s, v: float, w: float) -> tuple[float, float]:  # noqa: ANN001
    if not isinstance(s, Session):
        raise SessionConflict(f"session {s.info.id} is {s.info.state.value}; it cannot be driven")
    out = s.drive(v, w)
    return tuple(out) if out is not None else (v, w)  # type: ignore[return-value]


@router.post("/sessions/{session_id}/drive", status_code=202, response_model=DriveAccepted,
             responses={**AUTH, **NOT_FOUND, **CONFLICT, **INVALID})
def drive(session_id: str, body: DriveCommand, manager: Manager, service: Service) -> DriveAccepted:
    v, w = _drive(manager.get(session_id), *_clamp(body, service))
    return DriveAccepted(accepted=True, linear_m_s=v, angular_rad_s=w)


@socket_router.websocket("/sessions/{session_id}/drive")
async def drive_socket(ws: WebSocket, session_id: str) -> None:
    if not websocket_authorised(ws):
        await ws.close(code=1008, reason="missing or wrong token")
        return
    service = ws.app.state.service
    try:
        s = service.manager.get(session_id)
    except SessionError as e:
        await ws.close(code=1008, reason=str(e)[:120])
        return
    await ws.accept()
    try:
        while True:
            text = await ws.receive_text()
            try:
                cmd = DriveCommand(**json.loads(text))
                v, w = _drive(s, *_clamp(cmd, service))
                await ws.send_json({"accepted": True, "linear_m_s": v, "angular_rad_s": w})
            except (ValueError, TypeError, ValidationError) as e:
                await ws.send_json({"accepted": False, "error": str(e).splitlines()[0]})
            except SessionError as e:
                await ws.send_json({"accepted": False, "error": str(e)})
    except WebSocketDisconnect:
        pass
    finally:
        try:  # the page went away: stop the robot now rather than after the dead-man delay
            _drive(s, 0.0, 0.0)
        except SessionError:
            pass
