"""The engine process's life: read the spec, wire the pipes, run the session, say it ended."""

from __future__ import annotations

import logging
import sys
from multiprocessing.connection import Connection

from app.engine.inputs import ControlReader, PipeIngest
from app.engine.protocol import EngineSpec


def run_engine(control_fd: int, data_fd: int, events_fd: int) -> int:
    control_conn = Connection(control_fd, writable=False)
    data_conn = Connection(data_fd, writable=False)
    events_conn = Connection(events_fd, readable=False)
    try:
        spec = control_conn.recv()
    except (EOFError, OSError):
        return 3  # the service went away before it said what to run
    if not isinstance(spec, EngineSpec):
        print(f"engine: expected an EngineSpec first, got {type(spec).__name__}", file=sys.stderr)
        return 2
    sid = spec.session.get("id", "?")
    logging.basicConfig(level=spec.log_level, stream=sys.stderr,
                        format=f"%(asctime)s %(levelname)s %(name)s [engine {sid}] %(message)s")
    from app.engine.worker import EngineWorker, notice_handler

    worker: EngineWorker | None = None

    def on_drive(v: float, w: float) -> None:
        if worker is not None:
            worker.drive(v, w)

    control = ControlReader(control_conn, on_drive, map_watched=spec.map_watched)
    ingest = PipeIngest(data_conn, control.stop) if spec.ingest else None
    worker = EngineWorker(spec, events_conn, control, ingest)
    logging.getLogger("fusemap.sim").addHandler(notice_handler(worker.emit))
    worker.run_session()
    try:
        events_conn.close()
    except OSError:
        pass
    return 0
