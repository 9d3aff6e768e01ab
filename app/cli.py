"""The ``fusemap`` command line: thin shells over functions in slam/ and drivers/."""

from __future__ import annotations

import faulthandler
import importlib

import typer

app = typer.Typer(add_completion=False, no_args_is_help=True, help="fusemap: dense RGB-D mapping with wheel/IMU fusion")

# Each command group lives in app/commands/<name>.py and registers itself here.
COMMAND_MODULES = ["map", "eval", "simulate", "odom", "experiment"]

for _name in COMMAND_MODULES:
    importlib.import_module(f"app.commands.{_name}").register(app)


def main() -> None:
    # a crash inside a native library (Open3D, OpenCV) prints the Python stack that led to it
    faulthandler.enable()
    app()


if __name__ == "__main__":
    main()
