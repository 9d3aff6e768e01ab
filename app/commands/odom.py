"""``fusemap odom listen URL`` and ``fusemap odom record URL --out FILE``: the wheel-encoder link."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Optional

import typer

from drivers import DriverError
from drivers.encoder.record import StreamReport, record, stream
from drivers.encoder.source import EncoderSource
from slam.types import InputError, PoseStamped, WheelTicks
from slam.wheel_odometry import DiffDriveOdometry, WheelCalibration

odom_app = typer.Typer(no_args_is_help=True, help="Wheel-encoder board link (serial or TCP bridge)")

UrlArg = Annotated[str, typer.Argument(help="serial:///dev/ttyUSB0?baud=115200 or tcp://HOST:PORT")]
SecondsOpt = Annotated[Optional[float], typer.Option("--seconds", "-s", help="stop after this many seconds")]


def _open(url: str) -> EncoderSource:
    try:
        return EncoderSource.from_url(url)
    except DriverError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from err


def _no_samples(source: EncoderSource, url: str, seconds: float) -> str | None:
    """Why nothing was received, in one line, or None when samples arrived."""
    st = source.parser.stats
    if st.samples:
        return None
    link = source.link
    if not any(e.kind in ("connected", "reconnected") for e in link.events):
        return (
            f"no samples: the link {url} was down the whole {seconds:.1f} s ({link.last_error or 'never connected'})"
        )
    if st.bad_lines:
        return (
            f"no samples: the link {url} was up but none of its {st.bad_lines} lines was a valid sample "
            f"(last error: {st.last_error})"
        )
    return (
        f"no samples: the link {url} was up but sent no encoder lines in {seconds:.1f} s; check that the board "
        "is powered and runs fusemap encoder firmware (fusemap odom listen URL --every shows what arrives)"
    )


def _echo_gaps(source: EncoderSource, seen: int) -> int:
    """Print the link gaps found since the first ``seen``; returns how many there are now."""
    for gap in source.gaps[seen:]:
        typer.echo(
            f"gap: {gap.missed} samples from seq {gap.first_missed} ({gap.duration_s:.3f} s, "
            f"{'link lost' if gap.link_lost else 'lines lost'}); recovered left {gap.left_change:+d} "
            f"right {gap.right_change:+d} counts"
        )
    return len(source.gaps)


def _yaw(pose: PoseStamped) -> float:
    T = pose.T_frame_child
    return math.atan2(T[1, 0], T[0, 0])


@odom_app.command("listen")
def listen(
    url: UrlArg,
    seconds: SecondsOpt = None,
    every: Annotated[bool, typer.Option("--every", help="print every decoded sample, not one line a second")] = False,
    radius_left: Annotated[float, typer.Option(help="left wheel radius, m")] = WheelCalibration.radius_left_m,
    radius_right: Annotated[float, typer.Option(help="right wheel radius, m")] = WheelCalibration.radius_right_m,
    track_width: Annotated[float, typer.Option(help="distance between the wheels, m")] = WheelCalibration.track_width_m,
    ticks_per_rev: Annotated[int, typer.Option(help="x4 counts per wheel revolution")] = 20000,
) -> None:
    """Print decoded samples, the sample rate, error counts and the dead-reckoned pose."""
    try:
        calib = WheelCalibration(ticks_per_rev, radius_left, radius_right, track_width)
    except InputError as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(2) from err
    odometry = DiffDriveOdometry(calib)
    source = _open(url)
    state: dict[str, object] = {"tick": None, "pose": None, "gaps": 0, "samples_at": 0}

    def on_tick(t: WheelTicks) -> None:
        state["tick"], state["pose"] = t, odometry.update(t)
        if every:
            typer.echo(f"seq {t.seq} t_dev {t.device_time_us / 1e6:.6f} s left {t.left} right {t.right}")

    def on_second(r: StreamReport) -> None:
        t, pose = state["tick"], state["pose"]
        state["gaps"] = _echo_gaps(source, int(state["gaps"]))
        rate = r.samples - int(state["samples_at"])
        state["samples_at"] = r.samples
        st = source.parser.stats
        link = "up" if source.link.connected else f"down ({source.link.last_error})"
        if isinstance(t, WheelTicks) and isinstance(pose, PoseStamped):
            x, y = pose.T_frame_child[0, 3], pose.T_frame_child[1, 3]
            typer.echo(
                f"{rate:3d} Hz  seq {t.seq}  left {t.left}  right {t.right}  "
                f"pose x {x:+.3f} m y {y:+.3f} m yaw {math.degrees(_yaw(pose)):+.1f} deg  "
                f"bad {st.bad_lines} missed {st.missed_samples}  link {link}"
            )
        else:
            typer.echo(f"no samples yet; bad lines {st.bad_lines}; link {link}")

    report = stream(source, seconds, on_tick, on_second)
    source.close()
    typer.echo(f"{report.samples} samples in {report.seconds:.1f} s ({report.rate_hz:.1f} Hz); {source.parser.stats.summary()}")
    if source.parser.stats.last_error:
        typer.echo(f"last error: {source.parser.stats.last_error}")
    why = _no_samples(source, url, report.seconds)
    if why is not None:
        typer.echo(f"error: {why}", err=True)
        raise typer.Exit(1)


@odom_app.command("record")
def record_command(
    url: UrlArg,
    out: Annotated[Path, typer.Option("--out", "-o", help="text file: stamp(s) left right seq device_time_us")],
    seconds: SecondsOpt = None,
) -> None:
    """Record ticks to a text file in the simulator's wheel.txt layout (plus seq and device time)."""
    source = _open(url)
    seen = {"gaps": 0, "down": False}

    def on_second(r: StreamReport) -> None:
        seen["gaps"] = _echo_gaps(source, seen["gaps"])
        down = not source.link.connected
        if down and not seen["down"]:
            typer.echo(f"link down: {source.link.last_error}; reconnecting (the counts are cumulative: no motion is lost)", err=True)
        elif seen["down"] and not down:
            typer.echo("link up again", err=True)
        seen["down"] = down

    try:
        report = record(source, out, seconds, on_second=on_second)
    except OSError as err:
        typer.echo(f"error: cannot write {out}: {err}", err=True)
        raise typer.Exit(1) from err
    finally:
        source.close()
    why = _no_samples(source, url, report.seconds)
    if why is not None:
        typer.echo(f"error: {why}; {out} holds only the header", err=True)
        raise typer.Exit(1)
    _echo_gaps(source, seen["gaps"])
    typer.echo(
        f"wrote {report.samples} samples to {out} in {report.seconds:.1f} s ({report.rate_hz:.1f} Hz); "
        f"{source.parser.stats.summary()}; {len(source.gaps)} link gaps"
    )


def register(app: typer.Typer) -> None:
    app.add_typer(odom_app, name="odom")
