"""``fusemap calibrate``: camera intrinsics from checkerboard images, depth noise of a static scene."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.markup import escape

from drivers import DriverError
from slam.types import SlamError

calibrate_app = typer.Typer(no_args_is_help=True, help="Calibrate the camera: intrinsics, depth noise.")


def _fail(err: Exception) -> typer.Exit:
    Console(stderr=True, soft_wrap=True).print(f"[bold red]error:[/] {escape(str(err))}", highlight=False)
    return typer.Exit(code=2)


def _board(text: str) -> tuple[int, int]:
    try:
        c, r = (int(v) for v in text.lower().split("x"))
        if c < 2 or r < 2:
            raise ValueError
        return c, r
    except ValueError:
        raise typer.BadParameter(f"--board {text!r}: write inner corners as COLSxROWS, e.g. 9x6") from None


def camera_yaml(K, depth_scale: float | None = None, extra: dict | None = None) -> str:
    """The calibration file every source accepts (``calibration=`` / ``camera.yaml`` in a folder)."""
    import yaml

    cam = {"width": K.width, "height": K.height, "fx": K.fx, "fy": K.fy, "cx": K.cx, "cy": K.cy,
           "distortion": [float(d) for d in K.distortion]}
    if depth_scale is not None:
        cam["depth_scale"] = depth_scale
    return yaml.safe_dump({"camera": cam, **(extra or {})}, sort_keys=False)


@calibrate_app.command("intrinsics")
def intrinsics_command(
    images: Annotated[list[Path], typer.Argument(help="checkerboard images (PNG/JPEG), 10-30 views")],
    board: Annotated[str, typer.Option("--board", help="inner corners, COLSxROWS")] = "9x6",
    square: Annotated[float, typer.Option("--square", help="square size, metres")] = 0.025,
    out: Annotated[Path, typer.Option("--out", "-o", help="calibration file to write")] = Path("camera.yaml"),
    report: Annotated[Optional[Path], typer.Option("--report", help="JSON report (per-image errors)")] = None,
) -> None:
    """Intrinsics and distortion from checkerboard views; writes a camera.yaml any source accepts."""
    import cv2

    from slam.intrinsics_calibration import calibrate_intrinsics

    b = _board(board)
    grey = []
    for p in images:
        img = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise _fail(DriverError(f"cannot read image {p}: missing or not an image file"))
        grey.append((str(p), img))
    try:
        cal = calibrate_intrinsics(grey, b, square)
    except SlamError as e:
        raise _fail(e) from None
    K = cal.intrinsics
    out.write_text(camera_yaml(K, extra={"calibration": {"rms_px": cal.rms_px, "images_used": len(cal.used),
                                                          "board": board, "square_m": square}}))
    if report is not None:
        report.write_text(json.dumps(cal.as_dict(), indent=2))
    con = Console(soft_wrap=True, width=160)
    for i in cal.images:
        err = f"{i.rms_px:.3f} px" if i.rms_px is not None else "-"
        state = "used" if i.used else f"rejected: {i.reason}"
        con.print(f"{i.name}  {err}  {state}", highlight=False, markup=False)
    con.print(f"fx {K.fx:.3f} fy {K.fy:.3f} cx {K.cx:.3f} cy {K.cy:.3f} distortion "
              f"{', '.join(f'{d:.5f}' for d in K.distortion)}; RMS {cal.rms_px:.3f} px over {len(cal.used)} images",
              highlight=False, markup=False)
    con.print(f"wrote {out}", highlight=False, markup=False)


@calibrate_app.command("depth-noise")
def depth_noise_command(
    source: Annotated[str, typer.Argument(help="a recording of a static scene (any source fusemap map reads)")],
    frames: Annotated[int, typer.Option("--frames", help="frames to use")] = 100,
    out: Annotated[Path, typer.Option("--out", "-o", help="folder for mean.png, std.png, invalid.png, summary.json")] = Path("depth_noise"),
    std_max_mm: Annotated[float, typer.Option(help="top of the std map's colour scale, mm")] = 10.0,
) -> None:
    """Per-pixel mean and standard deviation of a static scene, invalid pixels, a fitted sigma(z)."""
    import cv2
    import numpy as np

    from drivers.registry import open_source
    from slam.depth_noise import depth_noise

    try:
        src = open_source(source, max_frames=frames)
        stats = depth_noise(f.depth_m() for f in src)
        summary = stats.summary()
    except (DriverError, SlamError) as e:
        raise _fail(e) from None
    out.mkdir(parents=True, exist_ok=True)

    def colour(v: np.ndarray, top: float) -> np.ndarray:
        img = cv2.applyColorMap((np.clip(np.nan_to_num(v) / top, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_JET)
        img[~np.isfinite(v)] = 0
        return img

    top_m = float(np.nanpercentile(stats.mean_m, 99)) if np.isfinite(stats.mean_m).any() else 1.0
    cv2.imwrite(str(out / "mean.png"), colour(stats.mean_m, top_m))
    cv2.imwrite(str(out / "std.png"), colour(stats.std_m * 1000, std_max_mm))
    cv2.imwrite(str(out / "invalid.png"), (stats.invalid * 255).astype(np.uint8))
    np.savez_compressed(out / "depth_noise.npz", mean_m=stats.mean_m, std_m=stats.std_m, invalid=stats.invalid)
    summary.update(source=source, maps={"mean.png": f"0..{top_m:.2f} m", "std.png": f"0..{std_max_mm:g} mm",
                                        "invalid.png": "white = a reading in fewer than half the frames"})
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    m = summary["sigma_model"]
    Console(stderr=True, soft_wrap=True).print(
        f"{summary['frames']} frames: std {summary['principal_std_median_m'] * 1000:.2f} mm (median, principal field of view), "
        f"invalid {summary['invalid_fraction'] * 100:.1f} %; sigma(z) = {m['a_m'] * 1000:.3f} mm + "
        f"{m['b_per_m'] * 1000:.3f} mm/m^2 (z - {m['z0_m']:.2f} m)^2; wrote {out}", highlight=False, markup=False)


def register(app: typer.Typer) -> None:
    app.add_typer(calibrate_app, name="calibrate")
