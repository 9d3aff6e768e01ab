"""``fusemap serve``: the appliance service (REST API, events, ingest, the operator page, the live view)."""

from __future__ import annotations

import errno
import logging
import os
import socket
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console

from app.settings import SettingsError, default_data_dir, load_settings


class ServeError(Exception):
    pass


def check_port(host: str, port: int, what: str) -> None:
    """Fail now, with one line, when the port cannot be bound (in use, or a bad host)."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as e:
        raise ServeError(f"cannot listen on {host!r}: {e.strerror}; give --host an address of this machine (127.0.0.1, 0.0.0.0)") from None
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(addr)
        except OSError as e:
            if e.errno == errno.EADDRINUSE:
                raise ServeError(f"port {port} ({what}) on {host} is in use; stop what holds it or choose another with --{what.replace(' ', '-')}") from None
            raise ServeError(f"cannot listen on {host}:{port} ({what}): {e.strerror}") from None


def serve_service(
    host: str | None, port: int | None, viewer_port: int | None, data_dir: Path | None, config: Path | None,
    no_viewer: bool = False, on_ready: Callable[[str, object], None] | None = None,
) -> None:
    """Run the service until interrupted. ``on_ready(url_with_token, service_state)`` is called (on
    a thread) once it listens: the demo starts its session there."""
    import uvicorn

    from app.service.main import create_app
    from app.service.security import TokenError, load_or_create_token
    from app.service.state import ServiceConfig

    console = Console(stderr=True)
    settings = load_settings(config)
    svc = settings.service
    host = host or svc.host
    port = port or svc.port
    viewer_port = None if no_viewer else (viewer_port or svc.viewer_port)
    data = Path(data_dir or os.environ.get("FUSEMAP_DATA_DIR") or svc.data_dir or default_data_dir()).expanduser().resolve()
    try:
        data.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ServeError(f"cannot use data dir {data}: {e.strerror}; give --data-dir a folder you can write") from None
    scratch = os.environ.get("TMPDIR")
    if scratch:  # the container points it into the data volume, which a bind mount may bring empty
        try:
            Path(scratch).mkdir(parents=True, exist_ok=True)
        except OSError:
            pass  # the system's temporary folder is used instead
    check_port(host, port, "port")
    if viewer_port is not None:
        if viewer_port == port:
            raise ServeError(f"--viewer-port {viewer_port} is the API's port; choose another")
        check_port("127.0.0.1", viewer_port, "viewer port")  # viser listens on loopback; /viewer/ relays it
    try:
        token, made = load_or_create_token(data, os.environ.get("FUSEMAP_TOKEN"))
    except TokenError as e:
        raise ServeError(str(e)) from None
    cfg = ServiceConfig(data_dir=data, token=token, settings=settings, viewer_port=viewer_port)
    app = create_app(cfg)
    shown = "127.0.0.1" if host in ("0.0.0.0", "::") else host
    url = f"http://{shown}:{port}/?token={token}"
    if made:
        console.print(f"a new token was made and kept in {data / 'token'} (mode 0600)")
    console.print(f"[bold]fusemap[/bold] serving on http://{host}:{port} (data {data}); the page, signed in by its token:")
    print(url, file=sys.stderr, flush=True)  # whole on one line whatever the terminal's width, to copy as it is
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s %(message)s", stream=sys.stderr)
    server = uvicorn.Server(uvicorn.Config(app, host=host, port=port, log_level="warning", ws_max_size=int(svc.max_ws_message_mb * 1e6),
                                           # a robot on WiFi and a busy CPU answer pings late: allow a minute
                                           ws_ping_interval=20.0, ws_ping_timeout=60.0, timeout_graceful_shutdown=20))
    if on_ready is not None:
        _call_when_started(server, lambda: on_ready(url, app.state.service))
    server.run()


def _call_when_started(server, fn: Callable[[], None]) -> None:  # noqa: ANN001 - uvicorn.Server
    import threading
    import time

    def wait() -> None:
        while not server.started and not server.should_exit:
            time.sleep(0.1)
        if server.started:
            fn()

    threading.Thread(target=wait, daemon=True).start()


def serve(
    host: Annotated[Optional[str], typer.Option(help="address to listen on (default 127.0.0.1: this machine only)")] = None,
    port: Annotated[Optional[int], typer.Option(help="API and page port (default 8000)")] = None,
    viewer_port: Annotated[Optional[int], typer.Option("--viewer-port", help="live 3D view port (default 8080)")] = None,
    data_dir: Annotated[Optional[Path], typer.Option("--data-dir", help="sessions, uploads and the token (default $FUSEMAP_DATA_DIR, else $XDG_DATA_HOME/fusemap: ~/.local/share/fusemap)")] = None,
    config: Annotated[Optional[Path], typer.Option("--config", help="YAML settings file")] = None,
    no_viewer: Annotated[bool, typer.Option("--no-viewer", help="run without the live 3D view")] = False,
) -> None:
    """Serve the REST API, the events stream, ingest, the operator page and the live 3D view."""
    console = Console(stderr=True)
    try:
        serve_service(host, port, viewer_port, data_dir, config, no_viewer)
    except (ServeError, SettingsError) as e:
        console.print(f"[red]error:[/red] {e}", soft_wrap=True, markup=True, highlight=False)
        raise typer.Exit(2) from None


def register(app: typer.Typer) -> None:
    app.command("serve")(serve)
