"""Mapping jobs on Ray: one task per recording, each running ``run_mapping`` (what ``fusemap map`` runs).

A task opens its source through the source registry on the worker, maps it into a temporary folder
on the worker's disk, and returns the folder's files as bytes through Ray's object store; the driver
writes them under ``OUT/<name>/``. Workers therefore need to read the recordings (same machine or a
shared file system) but not to share the driver's disk for the results.

Ray is an optional dependency (``pip install 'fusemap[ray]'``): this module imports it only when a
function here needs it, and says how to install it when it is missing.

    cluster = connect()                                # a local Ray, started quietly; or connect("auto")
    report = run_batch(["a/", "b/"], Path("out"), settings)
    handle = submit_mapping("a/", Path("out/a"), settings)   # one job, for the service
"""

from __future__ import annotations

import json
import logging
import os
import re
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

from app.settings import FusemapSettings

RAY_INSTALL_HINT = "Ray is not installed; install it with: pip install 'fusemap[ray]'"
LOCAL = "local"  # the address of a cluster started for this process
DEFAULT_OBJECT_STORE_MB = 256  # room for a few jobs' outputs (a TUM desk run returns ~22 MB); more spills to disk
PROGRESS_EVERY_S = 0.5  # how often a task reports its frame count to the driver


class BatchError(Exception):
    """Ray is missing, the cluster cannot be reached, or it cannot run the jobs as asked."""


def ray_module() -> Any:
    """The ``ray`` module, or ``BatchError`` saying how to install it."""
    try:
        import ray
    except ImportError as e:
        raise BatchError(RAY_INSTALL_HINT) from e
    return ray


# ---------------------------------------------------------------------------------------- the cluster


@dataclass(frozen=True)
class Cluster:
    """The Ray cluster the jobs ran on, as batch.json reports it."""

    address: str  # the GCS address (host:port), or the ray:// address given
    requested: str  # what the user asked for: "local", "auto", host:port or ray://...
    nodes: int
    resources: dict[str, float]  # the cluster's total resources (CPU, GPU, memory, ...)
    node_names: list[str]
    ray_version: str

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def machine_cpus() -> int:
    """The CPUs this process may use (the affinity mask, not the machine's total)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def _quiet_environment() -> None:
    # no usage-statistics notice, and Ray's own processes log errors only
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    os.environ.setdefault("RAY_DEDUP_LOGS", "1")
    os.environ.setdefault("RAY_ACCEL_ENV_VAR_OVERRIDE_ON_ZERO", "0")


def connect(
    address: str | None = None,
    num_cpus: int | None = None,
    object_store_mb: int = DEFAULT_OBJECT_STORE_MB,
) -> Cluster:
    """Join the Ray cluster at ``address`` (``auto``, ``host:port``, ``ray://host:10001``), or start a
    local one when ``address`` is None or ``local``: no dashboard, worker logs kept off the terminal, a
    small object store, ``num_cpus`` (default: this machine's) job slots. Reuses a connection this
    process already has."""
    ray = ray_module()
    global _BOARD
    requested = address or LOCAL
    if not ray.is_initialized():
        _BOARD = None  # a board of an earlier connection is gone with it
        _quiet_environment()
        kwargs: dict[str, Any] = {
            "log_to_driver": False,
            "logging_level": logging.ERROR,
            "include_dashboard": False,
        }
        if requested == LOCAL:
            kwargs["num_cpus"] = num_cpus or machine_cpus()
            kwargs["object_store_memory"] = int(object_store_mb) * 1024 * 1024
        elif num_cpus:
            raise BatchError("--workers sets the size of a local cluster; a running cluster has its own (drop --workers or --address)")
        if requested.startswith("ray://"):
            kwargs.pop("include_dashboard")  # a Ray Client connection takes no dashboard settings
        try:
            ray.init(address=requested, **kwargs)
        except KeyboardInterrupt:
            ray.shutdown()  # stop what a half-started local Ray has running (its agents outlive a dead driver)
            raise
        except ConnectionError as e:
            raise BatchError(f"cannot reach the Ray cluster at {requested}: {_one_line(e)}; is `ray start --head` running there?") from e
        except (RuntimeError, ValueError) as e:
            raise BatchError(f"cannot start or join Ray ({requested}): {_one_line(e)}") from e
    return describe_cluster(requested)


def describe_cluster(requested: str = LOCAL) -> Cluster:
    ray = ray_module()
    try:
        address = ray.get_runtime_context().gcs_address or requested
    except Exception:  # a Ray Client connection (ray://) has no GCS address of its own to show
        address = requested
    alive = [n for n in ray.nodes() if n.get("Alive")]
    names = sorted({str(n.get("NodeManagerHostname") or n.get("NodeManagerAddress")) for n in alive})
    resources = {k: float(v) for k, v in sorted(ray.cluster_resources().items()) if not k.startswith("node:")}
    return Cluster(address, requested, len(alive), resources, names, ray.__version__)


def shutdown() -> None:
    """Leave the cluster (a local one stops with it)."""
    global _BOARD
    ray = ray_module()
    _BOARD = None
    if ray.is_initialized():
        ray.shutdown()


def _one_line(e: BaseException) -> str:
    lines = [ln.strip() for ln in str(e).strip().splitlines() if ln.strip()]
    return lines[-1] if lines else type(e).__name__


# ------------------------------------------------------------------------------------ one mapping job


@dataclass
class JobOutput:
    """What a task sends back through the object store: the run's figures and its output files."""

    state: str  # "done" | "failed"
    error: str | None
    summary: dict[str, Any]
    files: dict[str, bytes]  # file name -> contents, as run_mapping wrote them
    node: str  # host name of the worker's machine
    node_ip: str
    seconds: float  # the task's wall time on the worker (open, map, pack)

    @property
    def bytes_returned(self) -> int:
        return sum(len(b) for b in self.files.values())

    def write(self, out_dir: Path) -> list[Path]:
        """Write the files under ``out_dir`` (created), replacing what a previous attempt left."""
        out_dir.mkdir(parents=True, exist_ok=True)
        paths = []
        for name, data in self.files.items():
            p = out_dir / name
            p.write_bytes(data)
            paths.append(p)
        return paths


@dataclass(frozen=True)
class JobOptions:
    """How each job maps, besides the settings: what ``fusemap map``'s flags choose."""

    fusion: str = "auto"
    max_frames: int = 0
    write_mesh: bool = True
    write_map: bool = True


def map_recording(
    source: str,
    settings: FusemapSettings,
    options: JobOptions = JobOptions(),
    key: str = "",
    board: Any = None,
) -> JobOutput:
    """One recording mapped by ``run_mapping`` into a temporary folder, returned as a ``JobOutput``.

    This is the body of a Ray task (``board`` is the driver's progress actor), and runs as well in any
    process. A source that cannot be read or a run that fails comes back as ``state="failed"`` with the
    error and whatever the run kept (its summary and trajectory); anything else raises."""
    t0 = time.perf_counter()
    node, node_ip = socket.gethostname(), _node_ip()
    _report(board, "started", key, node, os.getpid())  # first: an attempt lost while loading counts too
    from app.mapping_job import run_mapping  # Open3D loads in the worker, not where jobs are submitted
    from app.settings import SettingsError
    from drivers import DriverError
    from drivers.registry import open_dataset
    from slam.types import SlamError

    state, error = "done", None
    with tempfile.TemporaryDirectory(prefix="fusemap-job-") as tmp:
        out = Path(tmp) / "out"
        try:
            kwargs = {"max_frames": options.max_frames} if options.max_frames else {}
            dataset = open_dataset(source, **kwargs)
            _report(board, "total", key, len(dataset))
            run_mapping(dataset, out, settings, options.fusion, _frame_reporter(board, key),
                        write_mesh=options.write_mesh, write_map=options.write_map)
        except (DriverError, SlamError, SettingsError, ValueError) as e:
            state, error = "failed", _one_line(e)
        files = {p.name: p.read_bytes() for p in sorted(out.glob("*")) if p.is_file()} if out.is_dir() else {}
    summary = json.loads(files["summary.json"]) if "summary.json" in files else {}
    return JobOutput(state, error, summary, files, node, node_ip, round(time.perf_counter() - t0, 3))


def _node_ip() -> str:
    try:
        import ray

        if ray.is_initialized():
            return str(ray.util.get_node_ip_address())
    except ImportError:
        pass
    return "127.0.0.1"


def _report(board: Any, method: str, *args: Any) -> None:
    if board is not None:
        getattr(board, method).remote(*args)  # fire and forget: progress must never stall the job


def _frame_reporter(board: Any, key: str) -> Callable[[Any], None] | None:
    if board is None:
        return None
    count, last = 0, 0.0

    def on_frame(_: Any) -> None:
        nonlocal count, last
        count += 1
        now = time.monotonic()
        if now - last >= PROGRESS_EVERY_S:
            last = now
            _report(board, "frames", key, count)

    return on_frame


class ProgressBoard:
    """A Ray actor the tasks tell how far they are (and the driver reads): per job its attempts,
    the node and process running it, the frame count and the number of frames."""

    def __init__(self) -> None:
        self.jobs: dict[str, dict[str, Any]] = {}

    def _job(self, key: str) -> dict[str, Any]:
        return self.jobs.setdefault(key, {"attempts": 0, "node": None, "pid": None, "frames": 0, "total": None})

    def started(self, key: str, node: str, pid: int) -> None:
        j = self._job(key)
        j.update(attempts=j["attempts"] + 1, node=node, pid=pid, frames=0)

    def total(self, key: str, n: int) -> None:
        self._job(key)["total"] = n

    def frames(self, key: str, n: int) -> None:
        self._job(key)["frames"] = n

    def snapshot(self) -> dict[str, dict[str, Any]]:
        return self.jobs


_BOARD: Any = None
_TASK: Any = None  # map_recording as a Ray remote function, made once


def _board() -> Any:
    """This driver's progress actor (one per connection, no CPU reserved)."""
    global _BOARD
    if _BOARD is None:
        _BOARD = ray_module().remote(num_cpus=0, max_restarts=-1)(ProgressBoard).remote()
    return _BOARD


def _read_board(timeout: float = 1.0) -> dict[str, dict[str, Any]]:
    ray = ray_module()
    try:
        return ray.get(_board().snapshot.remote(), timeout=timeout)
    except Exception:  # a slow or restarting board only delays the display
        return {}


def submit_task(
    source: str,
    settings: FusemapSettings,
    options: JobOptions = JobOptions(),
    key: str = "",
    cpus: float = 1.0,
    gpus: float = 0.0,
    max_retries: int = 3,
) -> Any:
    """Start ``map_recording`` as a Ray task with its resources declared; returns its ObjectRef.
    A task whose worker or node dies is run again, up to ``max_retries`` times."""
    global _TASK
    if _TASK is None:
        _TASK = ray_module().remote(map_recording)
    task = _TASK.options(
        num_cpus=cpus, num_gpus=gpus or 0, max_retries=max_retries, retry_exceptions=False,
        name=f"map {key}" if key else "map",
    )
    return task.remote(source, settings, options, key, _board())


def gpus_for(settings: FusemapSettings, gpus_per_job: float | None) -> float:
    """The GPUs a job declares: none on CPU, ``gpus_per_job`` (default 1) with a CUDA device."""
    if not settings.device.upper().startswith("CUDA"):
        if gpus_per_job:
            raise BatchError(f"--gpus-per-job {gpus_per_job} needs --device CUDA:0 (the settings say {settings.device})")
        return 0.0
    g = 1.0 if gpus_per_job is None else float(gpus_per_job)
    if g < 0 or (g > 1 and not g.is_integer()):
        raise BatchError(f"--gpus-per-job must be a fraction in (0, 1] or a whole number, got {g}")
    return g


def check_feasible(cluster: Cluster, cpus: float, gpus: float) -> None:
    """Refuse jobs no node can run (Ray would queue them for ever)."""
    ray = ray_module()
    per_node = [n.get("Resources", {}) for n in ray.nodes() if n.get("Alive")]
    if not any(r.get("CPU", 0) >= cpus and r.get("GPU", 0) >= gpus for r in per_node):
        have = ", ".join(f"{r.get('CPU', 0):g} CPU / {r.get('GPU', 0):g} GPU" for r in per_node) or "no nodes"
        raise BatchError(
            f"no node of the cluster at {cluster.address} can run a job of {cpus:g} CPU and {gpus:g} GPU "
            f"(nodes: {have}); lower --cpus-per-job / --gpus-per-job or add a node that has them"
        )


# ---------------------------------------------------------------------------------- one job, a handle


class MappingHandle:
    """One mapping job running on Ray, for a caller that polls (the service's upload jobs)."""

    def __init__(self, ref: Any, key: str, out_dir: Path, source: str) -> None:
        self.ref, self.key, self.out_dir, self.source = ref, key, out_dir, source
        self._output: JobOutput | None = None
        self._cancelled = False

    def done(self) -> bool:
        """True once the job has finished (done, failed or cancelled)."""
        if self._output is not None or self._cancelled:
            return True
        ready, _ = ray_module().wait([self.ref], timeout=0)
        return bool(ready)

    def progress(self) -> dict[str, Any]:
        """{"attempts", "node", "pid", "frames", "total"} as the task last reported (empty before it starts)."""
        if self._output is not None:
            return {"attempts": None, "node": self._output.node, "pid": None,
                    "frames": self._output.summary.get("frames", 0), "total": self._output.summary.get("frames")}
        return _read_board().get(self.key, {})

    @property
    def ran_on(self) -> str | None:
        """The node's host name, once known."""
        return self._output.node if self._output else self.progress().get("node")

    def result(self, timeout: float | None = None) -> JobOutput:
        """Wait for the job, write its files into ``out_dir`` (once) and return its output. A job that
        failed returns ``state="failed"`` with its error; a lost worker beyond the retries, or a
        cancelled job, also comes back as failed, never as an exception from Ray."""
        if self._output is None:
            self._output = collect(self.ref, timeout=timeout)
            if self._output.files:
                self._output.write(self.out_dir)
        return self._output

    def cancel(self) -> None:
        """Stop the job (its worker is interrupted; a job already finished keeps its result)."""
        if self._output is None and not self._cancelled:
            cancel([self.ref])
            self._cancelled = True


def submit_mapping(
    source_path: str | Path,
    out_dir: Path,
    settings: FusemapSettings,
    fusion: str = "auto",
    address: str | None = None,
    cpus: float = 1.0,
    gpus_per_job: float | None = None,
    max_retries: int = 3,
) -> MappingHandle:
    """Map one recording as a Ray task on the cluster at ``address`` (None: ``$FUSEMAP_RAY_ADDRESS``,
    else a local Ray); ``handle.result()`` writes what ``fusemap map`` would into ``out_dir``."""
    cluster = connect(address or os.environ.get("FUSEMAP_RAY_ADDRESS") or None)
    gpus = gpus_for(settings, gpus_per_job)
    check_feasible(cluster, cpus, gpus)
    key = f"{Path(str(source_path)).name}-{os.urandom(4).hex()}"
    ref = submit_task(_source_arg(source_path), settings, JobOptions(fusion=fusion), key, cpus, gpus, max_retries)
    return MappingHandle(ref, key, Path(out_dir), str(source_path))


def collect(ref: Any, timeout: float | None = None) -> JobOutput:
    """The output of a finished task; Ray's own failures (worker lost after its retries, cancelled,
    an unexpected exception in the job) become a failed ``JobOutput`` naming them."""
    ray = ray_module()
    from ray import exceptions as rex

    try:
        return ray.get(ref, timeout=timeout)
    except rex.GetTimeoutError:
        raise
    except rex.TaskCancelledError:
        return _failed("cancelled")
    except (rex.WorkerCrashedError, rex.NodeDiedError, rex.OutOfMemoryError) as e:
        return _failed(f"the worker was lost and the retries ran out: {_one_line(e)}")
    except rex.RayTaskError as e:
        cause = getattr(e, "cause", None)
        return _failed(f"{type(cause).__name__}: {_one_line(cause)}" if cause is not None else _one_line(e))
    except rex.RayError as e:
        return _failed(f"{type(e).__name__}: {_one_line(e)}")


def _failed(error: str) -> JobOutput:
    return JobOutput("failed", error, {}, {}, "", "", 0.0)


def cancel(refs: Sequence[Any], grace_s: float = 5.0) -> None:
    """Interrupt the tasks (KeyboardInterrupt in the job); those still running after ``grace_s``
    have their worker killed. Cancelled tasks are not retried."""
    ray = ray_module()
    refs = list(refs)
    for r in refs:
        ray.cancel(r, force=False)
    _, running = ray.wait(refs, num_returns=len(refs), timeout=grace_s) if refs else ([], [])
    for r in running:
        try:
            ray.cancel(r, force=True)
        except Exception:  # already finished between the two calls
            pass


def _source_arg(source: str | Path) -> str:
    """A path as an absolute path (workers do not share the driver's working directory); a URL as given."""
    s = str(source)
    if "://" in s:
        return s
    return str(Path(s).expanduser().absolute())


# ------------------------------------------------------------------------------------------- a batch


@dataclass
class RunRecord:
    """One recording of a batch, as batch.json lists it."""

    source: str
    name: str  # the folder under OUT
    state: str = "queued"  # queued | running | done | failed
    error: str | None = None
    frames: int | None = None
    fps: float | None = None
    ate_rmse_m: float | None = None
    seconds: float | None = None
    node: str | None = None
    node_ip: str | None = None
    attempts: int = 0
    bytes_returned: int = 0
    progress_frames: int = 0
    total_frames: int | None = None

    def public(self) -> dict[str, Any]:
        d = asdict(self)
        d.pop("progress_frames")
        d.pop("total_frames")
        return d


@dataclass
class BatchReport:
    runs: list[RunRecord]
    cluster: Cluster
    out_dir: Path
    settings: dict[str, Any]
    options: JobOptions
    cpus_per_job: float
    gpus_per_job: float
    started_at: str
    wall_seconds: float = 0.0
    cancelled: bool = False
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def failed(self) -> list[RunRecord]:
        return [r for r in self.runs if r.state == "failed"]

    def as_dict(self) -> dict[str, Any]:
        return {
            "runs": [r.public() for r in self.runs],
            "ray": self.cluster.as_dict(),
            "jobs": {"cpus_per_job": self.cpus_per_job, "gpus_per_job": self.gpus_per_job, **asdict(self.options)},
            "started_at": self.started_at,
            "wall_seconds": round(self.wall_seconds, 3),
            "cancelled": self.cancelled,
            "settings": self.settings,
            **self.extra,
        }

    def markdown(self) -> str:
        c = self.cluster
        res = ", ".join(f"{k} {v:g}" for k, v in c.resources.items() if k in ("CPU", "GPU"))
        lines = [
            "# fusemap batch",
            "",
            f"Ray {c.ray_version} at `{c.address}` ({c.requested}): {c.nodes} node(s) ({', '.join(c.node_names)}), {res}; "
            f"{self.cpus_per_job:g} CPU and {self.gpus_per_job:g} GPU per job, fusion `{self.options.fusion}`.",
            f"Started {self.started_at}, {self.wall_seconds:.1f} s wall; "
            f"{len(self.runs) - len(self.failed)} done, {len(self.failed)} failed{' (cancelled)' if self.cancelled else ''}.",
            "",
            "| recording | state | frames | fps | ATE RMSE (m) | seconds | node | attempts | MB returned | error |",
            "|---|---|---:|---:|---:|---:|---|---:|---:|---|",
        ]
        for r in self.runs:
            ate = f"{r.ate_rmse_m:.4f}" if r.ate_rmse_m is not None else ""
            fps = f"{r.fps:.2f}" if r.fps is not None else ""
            sec = f"{r.seconds:.1f}" if r.seconds is not None else ""
            err = (r.error or "").replace("|", "\\|")
            lines.append(
                f"| [{r.name}]({r.name}/) `{r.source}` | {r.state} | {r.frames if r.frames is not None else ''} | {fps} | {ate} "
                f"| {sec} | {r.node or ''} | {r.attempts} | {r.bytes_returned / 1e6:.1f} | {err} |"
            )
        return "\n".join(lines) + "\n"

    def write(self) -> None:
        self.out_dir.mkdir(parents=True, exist_ok=True)
        (self.out_dir / "batch.json").write_text(json.dumps(self.as_dict(), indent=2))
        (self.out_dir / "batch.md").write_text(self.markdown())


def job_names(sources: Sequence[str]) -> list[str]:
    """A folder name per source: its last path part (``rec``, ``rec-2`` for a repeat), safe for a file system."""
    names: list[str] = []
    seen: dict[str, int] = {}
    for s in sources:
        base = Path(s.rstrip("/")).name if "://" not in s else s.split("://", 1)[1] or s.split("://", 1)[0]
        base = re.sub(r"[^A-Za-z0-9._-]+", "_", base).strip("._") or "recording"
        if base in ("batch.json", "batch.md"):
            base = f"{base}_"
        seen[base] = seen.get(base, 0) + 1
        names.append(base if seen[base] == 1 else f"{base}-{seen[base]}")
    return names


def _record_output(rec: RunRecord, out: JobOutput) -> None:
    s = out.summary
    rec.state, rec.error = out.state, out.error
    rec.frames = s.get("frames")
    rec.fps = s.get("fps")
    rec.ate_rmse_m = s.get("ate_rmse_m")
    rec.seconds = out.seconds or None
    rec.node = out.node or rec.node
    rec.node_ip = out.node_ip or rec.node_ip
    rec.bytes_returned = out.bytes_returned


class BatchCancelled(Exception):
    """Ctrl-C during a batch: the jobs were cancelled; the report holds what had finished."""

    def __init__(self, report: BatchReport) -> None:
        super().__init__("batch cancelled")
        self.report = report


def run_batch(
    sources: Sequence[str | Path],
    out_dir: Path,
    settings: FusemapSettings,
    options: JobOptions = JobOptions(),
    cluster: Cluster | None = None,
    cpus_per_job: float = 1.0,
    gpus_per_job: float | None = None,
    max_retries: int = 3,
    on_update: Callable[[list[RunRecord]], None] | None = None,
    poll_s: float = 0.5,
) -> BatchReport:
    """Map every source as its own Ray task and write ``out_dir/<name>/``, ``batch.json`` and
    ``batch.md`` (rewritten as each job finishes, so a driver that dies keeps what it received).

    A source that fails is recorded with its error while the others go on. Ctrl-C cancels the jobs
    still running and raises ``BatchCancelled`` with the report of what finished."""
    ray = ray_module()
    cluster = cluster or connect()
    gpus = gpus_for(settings, gpus_per_job)
    check_feasible(cluster, cpus_per_job, gpus)
    srcs = [_source_arg(s) for s in sources]
    names = job_names([str(s) for s in sources])
    run_id = os.urandom(3).hex()
    records = [RunRecord(source=str(s), name=n) for s, n in zip(sources, names)]
    report = BatchReport(records, cluster, out_dir, settings.model_dump(mode="json", exclude={"service"}), options,
                         cpus_per_job, gpus, datetime.now(timezone.utc).isoformat(timespec="seconds"))
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    refs = {}
    for rec, src in zip(records, srcs):
        refs[submit_task(src, settings, options, f"{run_id}/{rec.name}", cpus_per_job, gpus, max_retries)] = rec
    pending = list(refs)
    report.write()
    try:
        while pending:
            ready, pending = ray.wait(pending, num_returns=1, timeout=poll_s)
            _merge_board(records, run_id)
            for ref in ready:
                rec = refs.pop(ref)  # dropping the last reference frees the result in the object store
                out = collect(ref)
                if out.files:
                    target = out_dir / rec.name
                    if target.exists():
                        shutil.rmtree(target)
                    out.write(target)
                _record_output(rec, out)
                del out, ref
                report.wall_seconds = time.perf_counter() - t0
                report.write()
            if on_update:
                on_update(records)
    except KeyboardInterrupt:
        cancel(pending)
        for ref in pending:
            rec = refs[ref]
            rec.state, rec.error = "failed", "cancelled (Ctrl-C)"
        report.cancelled = True
        report.wall_seconds = time.perf_counter() - t0
        report.write()
        raise BatchCancelled(report) from None
    _merge_board(records, run_id)
    report.wall_seconds = time.perf_counter() - t0
    report.write()
    return report


def _merge_board(records: list[RunRecord], run_id: str) -> None:
    board = _read_board()
    for rec in records:
        j = board.get(f"{run_id}/{rec.name}")
        if not j:
            continue
        rec.attempts = j["attempts"]
        rec.node = rec.node or j["node"]
        rec.progress_frames, rec.total_frames = j["frames"], j["total"]
        if rec.state == "queued":
            rec.state = "running"
