"""Uploads: a recording sent to the service becomes a session mapped as a job."""

from __future__ import annotations

import secrets

from fastapi import APIRouter, HTTPException, Request
from starlette.concurrency import run_in_threadpool

from app.service.deps import Service
from app.service.routes import AUTH
from app.service.schemas import Problem, UploadAccepted
from app.service.upload_receiver import UploadError, receive_multipart, unpack
from app.sessions.model import SessionError

router = APIRouter(tags=["uploads"])

MULTIPART = {
    "requestBody": {
        "required": True,
        "content": {"multipart/form-data": {"schema": {
            "type": "object", "required": ["file"],
            "properties": {"file": {"type": "string", "format": "binary",
                                    "description": "a zip of a TUM / 3DMatch / simulator folder, or a log the source registry reads"}},
        }}},
    }
}


@router.post("/uploads", status_code=202, response_model=UploadAccepted, openapi_extra=MULTIPART,
             responses={**AUTH, 400: {"model": Problem, "description": "not a multipart upload with a 'file' field"},
                        413: {"model": Problem, "description": "over the size limit"},
                        422: {"model": Problem, "description": "not a recording fusemap can read, or an unsafe archive"},
                        429: {"model": Problem, "description": "too many sessions"},
                        503: {"model": Problem, "description": "too many uploads at once"}})
async def upload(request: Request, service: Service) -> UploadAccepted:
    svc = service.config.settings.service
    max_bytes = int(svc.max_upload_mb * 1e6)
    declared = request.headers.get("content-length")
    if declared and declared.isdigit() and int(declared) > max_bytes + 1_000_000:
        raise HTTPException(413, f"upload of {int(declared) / 1e6:.0f} MB is over the limit of {svc.max_upload_mb:.0f} MB")
    with service.uploads_lock:
        if service.uploads_in_progress >= svc.max_uploads_at_once:
            raise HTTPException(503, f"{service.uploads_in_progress} uploads are arriving already; try again when one ends",
                                headers={"Retry-After": "5"})
        service.uploads_in_progress += 1
    folder = service.config.data_dir / "uploads" / secrets.token_hex(6)
    try:
        path, size = await receive_multipart(request.stream(), request.headers.get("content-type", ""), folder, max_bytes)
        root = await run_in_threadpool(unpack, path, folder, 4 * max_bytes)
        try:
            s = await run_in_threadpool(service.manager.create_upload, root, path.name, "auto", None)
        except SessionError as e:
            raise UploadError(f"{path.name} is not a recording fusemap can read: {e}") from None
    except UploadError as e:
        import shutil

        shutil.rmtree(folder, ignore_errors=True)
        service.metrics.uploads.labels("refused").inc()
        status = 422 if e.status == 400 and "not a recording" in str(e) else e.status
        raise HTTPException(status, str(e)) from None
    finally:
        with service.uploads_lock:
            service.uploads_in_progress -= 1
    service.metrics.uploads.labels("accepted").inc()
    return UploadAccepted(session_id=s.info.id, source=path.name, bytes=size)
