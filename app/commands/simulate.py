"""``fusemap simulate``: write a simulated robot run as a TUM RGB-D folder with wheel and IMU logs."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Annotated

import typer


class _World(str, Enum):
    corridor = "corridor"
    lab = "lab"
    loop = "loop"


class _Camera(str, Enum):
    kinect2 = "kinect2"
    kinect1 = "kinect1"
    d435 = "d435"


class _Noise(str, Enum):
    default = "default"
    none = "none"


def simulate(
    world: Annotated[_World, typer.Argument(help="corridor (43.47 m, textureless), lab (furniture, textured) or loop (12 x 8 m)")],
    out: Annotated[Path, typer.Option("--out", "-o", help="output folder (must be new or empty)")],
    seed: Annotated[int, typer.Option(help="random seed of all noise")] = 0,
    camera: Annotated[_Camera, typer.Option(help="depth camera model")] = _Camera.kinect2,
    fps: Annotated[float, typer.Option(help="camera frame rate (Hz)")] = 30.0,
    noise: Annotated[_Noise, typer.Option(help="'none' turns every sensor error off")] = _Noise.default,
    scale: Annotated[float, typer.Option(help="image scale (0.5 = half resolution, faster)")] = 1.0,
    calibration_error: Annotated[bool, typer.Option(help="nominal wheel calibration off by 0.2 % linear / 1 % track")] = True,
    speed: Annotated[float | None, typer.Option(help="cruise speed in m/s (default: the script's, 0.5 in the corridor)")] = None,
    duration: Annotated[float | None, typer.Option(help="stop after this many seconds")] = None,
    workers: Annotated[int, typer.Option(help="render threads")] = 2,
    overwrite: Annotated[bool, typer.Option(help="write into a non-empty folder")] = False,
    start_at: Annotated[float, typer.Option("--start-at", help="begin the scripted tour this many seconds into it (a second run starting elsewhere in the same world)")] = 0.0,
    trajectory: Annotated[
        Path | None,
        typer.Option(help="hand-held mode: a camera that follows this TUM trajectory (e.g. a real ground truth) "
                     "from the world's start, no wheels or IMU; use with --camera kinect1"),
    ] = None,
    stamps: Annotated[
        str | None,
        typer.Option(help="with --trajectory: RGB_TXT[,DEPTH_TXT] of a real recording; each colour and depth image is "
                     "rendered at its own listed stamp (with RGB_TXT alone, depth at the colour stamps)"),
    ] = None,
    readout_ms: Annotated[float | None, typer.Option(help="with --trajectory: colour rolling-shutter read-out time (default: the camera's, 0 = global shutter)")] = None,
    exposure_ms: Annotated[float | None, typer.Option(help="with --trajectory: colour exposure time for motion blur (default: the camera's, 0 = none)")] = None,
) -> None:
    """Simulate the rig in a world and write the dataset to OUT."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from drivers.sim.config import CalibrationErrorConfig, NoiseConfig, SimConfig, SimError
    from drivers.sim.dataset import write_dataset

    console = Console(stderr=True)
    if trajectory is None and (stamps or readout_ms is not None or exposure_ms is not None):
        console.print("[red]invalid settings:[/red] --stamps, --readout-ms and --exposure-ms need --trajectory (the hand-held replay)")
        raise typer.Exit(2)
    if trajectory is not None:
        from drivers.sim.handheld import write_handheld
        from drivers.sim.realism import realism_for
        from slam.types import SlamError

        columns = (TextColumn(f"rendering {world.value} (hand-held)"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
        try:
            realism = realism_for(camera.value).with_times(None if readout_ms is None else readout_ms / 1e3,
                                                           None if exposure_ms is None else exposure_ms / 1e3)
            with Progress(*columns, console=console) as bar:
                task = bar.add_task("images", total=None)
                hs = write_handheld(world.value, trajectory, out, camera.value, seed, fps, scale, duration,
                                    NoiseConfig.from_level(noise.value),
                                    progress=lambda done, total: bar.update(task, completed=done, total=total), overwrite=overwrite,
                                    stamps=[p for p in stamps.split(",") if p] if stamps else None, realism=realism)
        except (SimError, SlamError) as e:
            console.print(f"[red]simulate failed:[/red] {e}")
            raise typer.Exit(1) from e
        console.print(f"wrote {hs.path}: {hs.n_frames} frames, {hs.duration_s:.1f} s, camera path {hs.path_length_m:.2f} m, "
                      f"rotation {hs.rotation_deg:.0f} deg, "
                      + ("held as recorded (height and tilt to the floor) at the world's hand stand" if hs.placement == "upright"
                         else "started level at hand height (the trajectory has no floor frame)"))
        return
    try:
        cfg = SimConfig(
            world=world.value, camera=camera.value, fps=fps, scale=scale, seed=seed,
            noise=NoiseConfig.from_level(noise.value),
            calibration_error=CalibrationErrorConfig() if calibration_error else CalibrationErrorConfig(linear_error=0.0, track_error=0.0),
            speed_m_s=speed, max_duration_s=duration, start_at_s=start_at,
        )
    except ValueError as e:
        console.print(f"[red]invalid settings:[/red] {e}")
        raise typer.Exit(2) from e
    columns = (TextColumn(f"rendering {world.value}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TimeRemainingColumn())
    try:
        with Progress(*columns, console=console) as bar:
            task = bar.add_task("frames", total=None)
            summary = write_dataset(cfg, out, progress=lambda done, total: bar.update(task, completed=done, total=total),
                                    workers=workers, overwrite=overwrite)
    except SimError as e:
        console.print(f"[red]simulate failed:[/red] {e}")
        raise typer.Exit(1) from e
    console.print(
        f"wrote {summary.path}: {summary.n_frames} frames, {summary.n_wheel} wheel and {summary.n_imu} IMU samples, "
        f"{summary.duration_s:.1f} s, base path {summary.path_length_m:.2f} m"
    )


def register(app: typer.Typer) -> None:
    app.command("simulate")(simulate)
