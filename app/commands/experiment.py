"""``fusemap experiment corridor|lab --out DIR``: the thesis's Table 7.1 on a simulated run.

Simulates the run (seeded), maps it with each fusion mode, measures the corridor in each
mesh and writes ``experiment.json`` / ``experiment.md``, per-mode folders with
``trajectory_<mode>.tum``, ``mesh.ply`` and ``summary.json``, and PNG plots.
"""

from __future__ import annotations

import json
import time
from enum import Enum
from pathlib import Path
from typing import Annotated, Any, Optional

import numpy as np
import typer
from rich.console import Console

from app.plots import write_plots
from slam.experiment import score_mode, table_markdown, write_results
from slam.modes import MODES, make_prior
from slam.rig import Rig
from slam.trajectory_io import Trajectory, write_tum
from slam.types import PoseStamped


class _World(str, Enum):
    corridor = "corridor"
    lab = "lab"


def external_poses(
    stamps_ns: np.ndarray, T_world_camera: np.ndarray, sigma_m: float, rate_hz: float, seed: int
) -> list[PoseStamped]:
    """Ground-truth camera poses with Gaussian position noise at ``rate_hz``, as external measurements."""
    rng = np.random.default_rng([seed, 77])
    out, next_ns = [], int(stamps_ns[0])
    for t, T in zip(stamps_ns, T_world_camera):
        if t < next_ns:
            continue
        Tn = np.array(T, dtype=np.float64)
        Tn[:3, 3] += rng.normal(0.0, sigma_m, 3)
        cov = np.diag([sigma_m**2] * 3 + [0.01**2] * 3)
        out.append(PoseStamped(int(t), Tn, cov, "map", "camera"))
        next_ns = int(t) + int(1e9 / rate_hz)
    return out


def experiment(
    world: Annotated[_World, typer.Argument(help="corridor (the thesis's 43.47 m corridor) or lab")],
    out: Annotated[Path, typer.Option("--out", "-o", help="output folder")],
    seed: Annotated[int, typer.Option(help="random seed of the simulated run")] = 0,
    scale: Annotated[float, typer.Option(help="camera image scale (0.5 = half resolution, for speed)")] = 0.5,
    fps: Annotated[float, typer.Option(help="camera frame rate of the simulated run (Hz)")] = 15.0,
    voxel_size: Annotated[float, typer.Option("--voxel-size", help="TSDF voxel size, metres")] = 0.02,
    modes: Annotated[str, typer.Option(help="comma-separated modes")] = ",".join(MODES),
    force_every: Annotated[int, typer.Option(help="thesis mode: force the fused pose every N frames")] = 2,
    external: Annotated[bool, typer.Option(help="also run 'external': fused with ground truth + 2 cm noise at 10 Hz")] = False,
    device: Annotated[Optional[str], typer.Option(help="Open3D device: auto (the default), CPU:0 or CUDA:0")] = None,
    max_duration: Annotated[Optional[float], typer.Option(help="cut the run after this many seconds")] = None,
) -> None:
    """Simulate, map in every fusion mode, and compare with the thesis's Table 7.1."""
    from app.settings import load_settings
    from drivers.sim import SimConfig, SimRun, write_dataset
    from drivers.tum import TumFolderSource
    from slam.pipeline import MappingPipeline

    console = Console(stderr=True)
    out.mkdir(parents=True, exist_ok=True)
    data = out / "data"
    config = SimConfig(world=world.value, seed=seed, scale=scale, fps=fps, max_duration_s=max_duration)
    if not (data / "groundtruth.txt").is_file():
        console.print(f"simulating {world.value} (seed {seed}, scale {scale}, {fps} fps) -> {data}")
        write_dataset(config, data, overwrite=True)
    run = SimRun.plan(config)
    rig = Rig.from_yaml(data / "calibration.yaml")
    source = TumFolderSource.open(data)
    gt = source.groundtruth()
    assert gt is not None
    T0 = gt.poses[0]
    ticks, imu = source.wheel_ticks(), source.imu()
    doors = run.world.door_centres[:2] if len(run.world.door_centres) >= 2 else None
    true_length = run.world.door_distance_m if doors else None
    overrides: dict[str, Any] = {
        "mapping": {"voxel_size_m": voxel_size, "block_count": 30000},
        # track at the pixel count `fusemap map` tracks full-resolution frames at (half): the
        # recorded images are already scaled, and a quarter-resolution Kinect v2 (128x106)
        # loses tracking even in the furnished lab
        "tracking": {"scale": min(1.0, 0.5 / scale)},
        # the experiment measures odometry fusion, as the thesis's Table 7.1 does: a pose graph
        # closing loops would correct the very drift it compares
        "loop_closure": {"enabled": False},
    }
    if device:
        overrides["device"] = device
    settings = load_settings(None, overrides)
    (out / "config.yaml").write_text(settings.to_yaml())
    wanted = [m.strip() for m in modes.split(",") if m.strip()] + (["external"] if external else [])
    rows: dict[str, dict[str, Any]] = {}
    trajectories: dict[str, Trajectory] = {}
    s_true = run.true_calibration.radius_left_m / rig.calibration.radius_left_m
    for mode in wanted:
        t_start = time.perf_counter()
        prior = make_prior("fused" if mode == "external" else mode, rig, T0, force_every=force_every,
                           fusion_settings=settings.fusion.overrides())
        poses = external_poses(gt.stamps_ns, gt.poses, 0.02, 10.0, seed) if mode == "external" else []
        pipeline = MappingPipeline.from_config(source.intrinsics, settings.engine(), prior)
        result = pipeline.run(source, ticks, imu, poses)
        est = Trajectory(result.stamps_ns(), result.poses())
        mdir = out / mode
        mdir.mkdir(exist_ok=True)
        write_tum(mdir / f"trajectory_{mode}.tum", est)
        mesh = pipeline.map.mesh(settings.mapping.mesh_weight_threshold)
        import open3d as o3d

        o3d.t.io.write_triangle_mesh(str(mdir / "mesh.ply"), mesh)
        pipeline.close()
        verts = mesh.vertex.positions.numpy().astype(np.float64)
        stats = prior.stats()
        lost = result.lost_frames if mode == "visual" else int(stats.get("lost_frames", 0))
        extra: dict[str, Any] = {
            "tracking_lost_frames": result.lost_frames,
            "degenerate_frames": result.degenerate_frames,
            "fps": result.fps,
            "seconds": round(time.perf_counter() - t_start, 1),
        }
        if "wheel_scale" in stats:
            extra.update(
                wheel_scale=float(stats["wheel_scale"]),
                wheel_scale_true=s_true,
                wheel_scale_error_pct=(float(stats["wheel_scale"]) - s_true) / s_true * 100.0,
                track_scale=float(stats["track_scale"]),
                track_scale_true=run.true_calibration.track_width_m / rig.calibration.track_width_m,
                rejected_visual_updates=stats.get("rejected_visual_updates", 0),
            )
        row = score_mode(est, gt, verts, doors, true_length, lost, extra)
        rows[mode] = row
        trajectories[mode] = est
        (mdir / "summary.json").write_text(json.dumps({"mode": mode, **row, "prior": stats}, indent=2, default=float))
        console.print(
            f"{mode}: ATE {row['ate_rmse_m']:.4f} m, length error {row.get('length_error_pct')}, lost {lost}, {extra['seconds']} s"
        )
    md = table_markdown(rows, true_length, f"fusemap experiment {world.value} (seed {seed}, scale {scale}, {fps} fps)")
    plots = write_plots(out, gt, trajectories)
    meta = {"world": world.value, "seed": seed, "scale": scale, "fps": fps, "voxel_size_m": voxel_size,
            "true_length_m": true_length, "plots": plots, "frames": len(source)}
    write_results(out, rows, meta, md)
    (out / "summary.json").write_text(json.dumps({"modes": rows, **meta}, indent=2, default=float))
    console.print(md)


def register(app: typer.Typer) -> None:
    app.command("experiment")(experiment)
