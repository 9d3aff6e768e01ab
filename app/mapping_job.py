"""One mapping run over a recorded dataset: source -> pipeline -> files in an output folder.

Writes ``trajectory.tum`` (the poses frames were integrated with), ``mesh.ply``,
``map.npz`` (the TSDF), ``config.yaml`` (the settings used) and ``summary.json``.
"""

from __future__ import annotations

import json
import resource
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import open3d as o3d

from app.runs import Run, build_run
from app.settings import FusemapSettings
from drivers.base import DatasetSource
from slam.evaluation import EvaluationError, ate, rpe, still_camera
from slam.mesh_export import ply_complete
from slam.occupancy import Floor, OccupancyBuilder, render_png, write_nav2
from slam.localization import KEYFRAMES_FILE, map_keyframes, save_keyframes
from slam.pipeline import FrameOutcome, PipelineResult
from slam.trajectory_io import Trajectory, write_tum
from slam.types import SlamError


@dataclass(frozen=True)
class MappingRun:
    result: PipelineResult
    trajectory: Trajectory
    summary: dict[str, Any]
    out_dir: Path


def trajectory_of(result: PipelineResult, tracked: bool = False) -> Trajectory:
    poses = result.tracked_poses() if tracked else result.poses()
    return Trajectory(result.stamps_ns(), poses)


def evaluate(gt: Trajectory | None, est: Trajectory) -> dict[str, Any]:
    """ATE (SE(3)-aligned) and RPE per frame and per second, when ground truth exists."""
    if gt is None:
        return {}
    out: dict[str, Any] = {}
    try:
        a = ate(gt, est, align=True)
        out["ate_rmse_m"] = a.rmse
        out["ate"] = {k: v for k, v in a.as_dict().items() if k != "T_ref_est"}
        out["rpe_frame"] = rpe(gt, est, 1, "frames").as_dict()
        span_s = (est.stamps_ns[-1] - est.stamps_ns[0]) / 1e9 if len(est) else 0.0
        if span_s > 1.2:
            out["rpe_second"] = rpe(gt, est, 1.0, "seconds").as_dict()
        out["still_camera"] = still_camera(gt, est.stamps_ns)  # what a camera that never moves scores
    except EvaluationError as e:
        out["evaluation_error"] = str(e)
    return out


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_mapping(
    source: DatasetSource,
    out_dir: Path,
    settings: FusemapSettings,
    fusion: str = "auto",
    on_frame: Callable[[FrameOutcome], None] | None = None,
    write_mesh: bool = True,
    write_map: bool = True,
    write_grid: bool = True,
) -> MappingRun:
    run = build_run(source, settings, fusion)  # ValueError for an unknown mode, before any file is written
    fusion, prior, pipeline = run.fusion, run.prior, run.pipeline
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "config.yaml").write_text(settings.to_yaml())
    t_wall = time.perf_counter()
    try:
        try:
            # external poses (a log's Odometry or PoseStamped topics) reach the prior as the service's sessions do
            poses = source.poses() if hasattr(source, "poses") else ()
            result = pipeline.run(source, source.wheel_ticks(), source.imu(), poses, on_frame)
        except SlamError as e:
            # keep what was mapped before the failure: its trajectory and a summary saying why it stopped
            write_failure(out_dir, fusion, pipeline.last_result or PipelineResult(), str(e))
            raise
        return write_results(run, result, out_dir, source_name=str(getattr(source, "root", source.name)),
                             groundtruth=source.groundtruth(), wall_seconds=time.perf_counter() - t_wall,
                             write_mesh=write_mesh, write_map=write_map, write_grid=write_grid)
    finally:
        run.close()  # results written (or the failure): the spilled submaps go


_grid_builders: "weakref.WeakKeyDictionary[object, OccupancyBuilder]" = weakref.WeakKeyDictionary()


def write_occupancy(run: Run, stamps_ns: npt.NDArray[np.int64], poses: npt.NDArray[np.float64], folder: Path) -> Path:
    """``folder/occupancy/``: ``map.pgm`` + ``map.yaml`` (nav2 map_server), ``map.png`` (the grid with
    ``poses``, (N, 4, 4) T_world_camera, drawn) and ``grid.json``, for the run's map as it is now; returns
    that folder. Only the submaps that changed since the run's last grid are read again."""
    out = Path(folder) / "occupancy"
    pipeline = run.pipeline
    builder = _grid_builders.get(pipeline)
    if builder is None or builder.cfg != run.settings.grid:
        builder = _grid_builders[pipeline] = OccupancyBuilder(run.settings.grid)
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 4, 4)
    # what the grid is made of, in trajectory.tum's frame (a run in a saved map: both maps placed there)
    maps = pipeline.grid_maps() if hasattr(pipeline, "grid_maps") else [(pipeline.map, np.eye(4))]
    if run.rig.has_wheels:
        floor = Floor.from_rig()
    else:
        floor = getattr(run, "_fitted_floor", None)
        if floor is None or len(poses) > getattr(run, "_fitted_floor_frames", 0) * 2:
            from slam.occupancy import fit_floor

            pc = pipeline.map.point_cloud(run.settings.grid.min_weight)
            pts = pc.point.positions.numpy() if "positions" in pc.point else np.zeros((0, 3))
            floor = fit_floor(pts[:: max(1, len(pts) // 200000)], poses)
            run._fitted_floor, run._fitted_floor_frames = floor, len(poses)  # type: ignore[attr-defined]
    grid = builder.grid(maps, floor, poses)
    write_nav2(grid, out)
    render_png(grid, out / "map.png", poses)
    return out


def write_failure(out_dir: Path, fusion: str, done: PipelineResult, error: str) -> None:
    """What a run that stopped half-way keeps: its trajectory and a summary saying why."""
    if done.frames:
        write_tum(out_dir / "trajectory.tum", trajectory_of(done))
    (out_dir / "summary.json").write_text(json.dumps(
        {"fusion": fusion, "frames": done.frames, "lost_frames": done.lost_frames, "error": error,
         "files": {"trajectory": "trajectory.tum"} if done.frames else {}}, indent=2))


def write_results(
    run: Run,
    result: PipelineResult,
    out_dir: Path,
    source_name: str,
    groundtruth: Trajectory | None,
    wall_seconds: float,
    write_mesh: bool = True,
    write_map: bool = True,
    extra: dict[str, Any] | None = None,
    write_grid: bool = True,
) -> MappingRun:
    """The files of a finished run: trajectories, mesh, map and ``summary.json`` (with ATE/RPE
    when there is ground truth). ``fusemap map`` and the service's sessions both end here."""
    fusion, prior, pipeline, settings = run.fusion, run.prior, run.pipeline, run.settings
    est = trajectory_of(result)
    write_tum(out_dir / "trajectory.tum", est)
    write_tum(out_dir / f"trajectory_{fusion}.tum", est)  # the same poses, named by mode for side-by-side runs
    files = {"trajectory": "trajectory.tum", f"trajectory_{fusion}": f"trajectory_{fusion}.tum"}
    notes: dict[str, str] = {}
    # a run in a saved map writes its map placed in that map's frame (with the saved one: extend)
    out_map = pipeline.output_map() if hasattr(pipeline, "output_map") else pipeline.map
    mesh = out_map.mesh(settings.mapping.mesh_weight_threshold) if write_mesh else None
    if mesh is not None and ("positions" not in mesh.vertex or len(mesh.vertex.positions) == 0):
        notes["mesh_note"] = (f"no mesh: no surface was seen {settings.mapping.mesh_weight_threshold:g} times "
                              "(mapping.mesh_weight_threshold); map more frames or lower the threshold")
        mesh = None
    if mesh is not None:
        tmp = out_dir / "mesh.tmp.ply"
        # Open3D says False (disk full, ...) instead of raising, or True for a file cut short: its size is checked
        if not (o3d.t.io.write_triangle_mesh(str(tmp), mesh) and ply_complete(tmp)):
            tmp.unlink(missing_ok=True)
            raise OSError(f"could not write {out_dir / 'mesh.ply'} (is the disk full?)")
        tmp.replace(out_dir / "mesh.ply")
        files["mesh"] = "mesh.ply"
    if write_map:
        out_map.save(out_dir / "map.npz")
        files["map"] = "map.npz"
        keyframes = pipeline.output_keyframes() if hasattr(pipeline, "output_keyframes") else map_keyframes(pipeline)
        if keyframes:  # what a later run localizes against (slam.localization)
            save_keyframes(out_dir / KEYFRAMES_FILE, keyframes)
            files["keyframes"] = KEYFRAMES_FILE
    grid_info = None
    if write_grid and settings.grid.enabled and result.frames:
        occ = write_occupancy(run, est.stamps_ns, est.poses, out_dir)
        files["occupancy"] = "occupancy/map.yaml"
        grid_info = json.loads((occ / "grid.json").read_text())
    summary: dict[str, Any] = {
        "source": source_name,
        "fusion": fusion,
        "frames": result.frames,
        "seconds": round(result.seconds, 3),
        "fps": round(result.fps, 3),
        "lost_frames": result.lost_frames,
        "lost_spans": result.lost_spans(),
        "degenerate_frames": result.degenerate_frames,
        "mean_fitness": float(np.mean([o.tracking.fitness for o in result.outcomes])) if result.outcomes else 0.0,
        "peak_rss_mb": round(peak_rss_mb(), 1),
        "wall_seconds": round(wall_seconds, 3),
        "device": settings.device,
        "settings": settings.model_dump(mode="json", exclude={"service"}),
        "files": files,
    }
    if hasattr(prior, "stats"):
        summary["prior"] = json.loads(json.dumps(prior.stats(), default=float))
    loop = getattr(pipeline, "loop", None)  # loop closures: accepted, rejected, each with its frames and residual
    summary["loop_closures"] = loop.summary() if loop is not None else {"enabled": False, "accepted": 0}
    summary.update(notes)
    if hasattr(pipeline, "localization_summary"):
        summary["localization"] = pipeline.localization_summary()
        if "map_version" in summary["localization"]:
            summary["map_version"] = summary["localization"]["map_version"]
    if grid_info is not None:
        summary["occupancy"] = grid_info
    if extra:
        summary.update(extra)
    summary.update(evaluate(groundtruth, est))
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    return MappingRun(result, est, summary, out_dir)
