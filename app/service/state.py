"""What the service holds while it runs (built in the lifespan, kept on ``app.state.service``)."""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from app.service.metrics import ServiceMetrics
from app.sessions.manager import SessionManager
from app.sessions.model import SessionInfo
from app.sessions.session import Observers
from app.settings import FusemapSettings

log = logging.getLogger("fusemap.service")


@dataclass
class ServiceConfig:
    """How ``create_app`` builds the service (from the CLI's flags, the environment and settings)."""

    data_dir: Path
    token: str
    settings: FusemapSettings = field(default_factory=FusemapSettings)
    viewer_port: int | None = 8080  # None: no live view
    viewer_host: str = "127.0.0.1"
    public_host: str | None = None  # the host name the page should use for the viewer (default: the page's)
    version: str = "0.1.0"


@dataclass
class ServiceState:
    config: ServiceConfig
    manager: SessionManager
    metrics: ServiceMetrics
    viewer: Any = None
    uploads_in_progress: int = 0
    uploads_lock: threading.Lock = field(default_factory=threading.Lock)

    @classmethod
    def build(cls, config: ServiceConfig) -> "ServiceState":
        metrics = ServiceMetrics()
        viewer = _start_viewer(config)
        svc = config.settings.service

        def observers(info: SessionInfo) -> Observers:
            view = viewer.session(info.id, info.name or info.source) if viewer is not None else None
            return Observers(view=view, metrics=metrics, record_mcap=svc.record_mcap)

        manager = SessionManager(config.data_dir, config.settings, max_running=svc.max_running or None,
                                 max_sessions=svc.max_sessions, observers=observers)
        manager.map_watched = viewer is not None and viewer.watchers > 0
        if viewer is not None:
            viewer.on_restart = manager.resend_maps  # a view started again gets the running sessions' maps
            viewer.on_watchers = manager.watch_maps  # map updates flow only while a browser watches
        return cls(config, manager, metrics, viewer)

    def close(self) -> None:
        self.manager.close()
        if self.viewer is not None:
            try:
                self.viewer.close()
            except Exception:  # noqa: BLE001 - shutting down
                log.warning("the live view did not close cleanly")


def _start_viewer(config: ServiceConfig) -> Any:
    if config.viewer_port is None or not config.settings.service.viewer:
        return None
    try:
        from web.viewer_process import ViewerProcess
    except ImportError as e:
        log.warning("no live 3D view: %s", e)
        return None
    # a process of its own (viser builds its scene in Python: not under the service's GIL);
    # loopback only: browsers reach it through /viewer/
    return ViewerProcess("127.0.0.1", config.viewer_port)


def data_dir_writable(path: Path) -> bool:
    try:
        probe = path / ".probe"
        probe.write_text("ok")
        probe.unlink()
        return True
    except OSError:
        return False
