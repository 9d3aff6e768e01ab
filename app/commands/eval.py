"""``fusemap eval``: compare an estimated trajectory with a reference (ATE, RPE)."""

from __future__ import annotations

import json
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from slam.evaluation import ErrorStatistics, ate, rpe
from drivers import DriverError
from drivers.logs.trajectories import read_trajectory as read_tum
from slam.types import SlamError

eval_app = typer.Typer(
    no_args_is_help=True,
    help="Evaluate a trajectory against a reference (TUM files: timestamp tx ty tz qx qy qz qw).",
)

STAT_KEYS = ("rmse", "mean", "median", "std", "min", "max")


class DeltaUnitOption(str, Enum):
    frames = "frames"
    seconds = "seconds"
    meters = "meters"


RefArg = Annotated[str, typer.Argument(help="Reference (ground-truth) trajectory: TUM file or LOG#TOPIC (pose/odometry topic, /tf:PARENT.CHILD).")]
EstArg = Annotated[str, typer.Argument(help="Estimated trajectory: TUM file or LOG#TOPIC.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print the result as JSON (metres) instead of a table.")]
MaxDiffOpt = Annotated[float, typer.Option("--max-diff", help="Largest time difference (s) for matching stamps.")]
OffsetOpt = Annotated[float, typer.Option("--offset", help="Time offset (s) added to the estimate's stamps.")]
ScaleOpt = Annotated[bool, typer.Option("--correct-scale", help="Also estimate a scale (Sim(3) alignment).")]


def _fail(err: Exception) -> typer.Exit:
    Console(stderr=True, soft_wrap=True).print(f"[bold red]error:[/] {escape(str(err))}", highlight=False)
    return typer.Exit(code=1)


def _table(columns: dict[str, tuple[ErrorStatistics, str]]) -> Table:
    table = Table()
    table.add_column("statistic")
    for name, (_, unit) in columns.items():
        table.add_column(f"{name} ({unit})", justify="right")
    for key in (*STAT_KEYS, "n"):
        cells = []
        for stats, _ in columns.values():
            v = getattr(stats, key)
            cells.append(str(v) if key == "n" else f"{v:.6f}")
        table.add_row(key, *cells)
    return table


@eval_app.command("ate")
def ate_command(
    ref: RefArg,
    est: EstArg,
    json_out: JsonOpt = False,
    align: Annotated[
        bool, typer.Option("--align/--no-align", help="Align the estimate to the reference (Umeyama) first.")
    ] = True,
    correct_scale: ScaleOpt = False,
    max_diff: MaxDiffOpt = 0.01,
    offset: OffsetOpt = 0.0,
) -> None:
    """Absolute trajectory error (translation, metres)."""
    try:
        result = ate(read_tum(ref), read_tum(est), align=align, correct_scale=correct_scale, max_diff_s=max_diff, offset_s=offset)
    except (SlamError, DriverError) as err:
        raise _fail(err) from None
    if json_out:
        typer.echo(json.dumps(result.as_dict(), indent=2))
        return
    how = "Sim(3)-aligned" if align and correct_scale else "SE(3)-aligned" if align else "scale-corrected" if correct_scale else "not aligned"
    console = Console(soft_wrap=True)
    console.print(f"ATE of {est} against {ref} ({how})", highlight=False, markup=False)
    console.print(_table({"translation": (result.statistics(), "m")}))
    if correct_scale:
        console.print(f"scale correction: {result.alignment.scale:.6f}")


@eval_app.command("rpe")
def rpe_command(
    ref: RefArg,
    est: EstArg,
    json_out: JsonOpt = False,
    delta: Annotated[float, typer.Option("--delta", help="Distance between the poses of a pair.")] = 1.0,
    delta_unit: Annotated[
        DeltaUnitOption, typer.Option("--delta-unit", help="Unit of --delta.", case_sensitive=False)
    ] = DeltaUnitOption.frames,
    all_pairs: Annotated[
        bool | None,
        typer.Option(
            "--all-pairs/--consecutive-pairs",
            help="Use a pair starting at every pose, or non-overlapping pairs "
            "(default: consecutive for frames and meters, all pairs for seconds).",
            show_default=False,
        ),
    ] = None,
    align: Annotated[
        bool, typer.Option("--align/--no-align", help="Align the estimate first (only matters with --correct-scale).")
    ] = False,
    correct_scale: ScaleOpt = False,
    max_diff: MaxDiffOpt = 0.01,
    offset: OffsetOpt = 0.0,
) -> None:
    """Relative pose error (translation in metres, rotation in degrees) over pose pairs DELTA apart."""
    try:
        result = rpe(
            read_tum(ref),
            read_tum(est),
            delta=delta,
            delta_unit=delta_unit.value,
            align=align,
            correct_scale=correct_scale,
            max_diff_s=max_diff,
            offset_s=offset,
            all_pairs=all_pairs,
        )
    except (SlamError, DriverError) as err:
        raise _fail(err) from None
    if json_out:
        typer.echo(json.dumps(result.as_dict(), indent=2))
        return
    console = Console(soft_wrap=True)
    console.print(f"RPE of {est} against {ref}, pairs {delta:g} {delta_unit.value} apart", highlight=False, markup=False)
    console.print(_table({"translation": (result.statistics(), "m"), "rotation": (result.rotation, "deg")}))


def register(app: typer.Typer) -> None:
    """Add the ``eval`` command group to the ``fusemap`` CLI."""
    app.add_typer(eval_app, name="eval")
