"""What the page needs to know of the service."""

from __future__ import annotations

from fastapi import APIRouter

from app.runs import FUSION_CHOICES
from app.service.deps import Service
from app.service.routes import AUTH
from app.service.schemas import Info
from app.sessions.sources import SOURCE_EXAMPLES

router = APIRouter(tags=["info"])


@router.get("/info", response_model=Info, responses=AUTH)
def info(service: Service) -> Info:
    svc = service.config.settings.service
    return Info(
        version=service.config.version, viewer_port=service.config.viewer_port if service.viewer is not None else None,
        fusion_modes=list(FUSION_CHOICES), source_examples=SOURCE_EXAMPLES,
        max_drive_speed_m_s=svc.max_drive_speed_m_s, max_drive_turn_rad_s=svc.max_drive_turn_rad_s,
        max_upload_mb=svc.max_upload_mb, max_running=service.manager.max_running,
    )
