"""The ``fusemap`` command line: thin shells over functions in slam/ and drivers/."""

from __future__ import annotations

import faulthandler
import importlib
import pkgutil

import typer

from app import commands as _commands

app = typer.Typer(add_completion=False, no_args_is_help=True, help="fusemap: dense RGB-D mapping with wheel/IMU fusion")

# Each command group lives in app/commands/<name>.py and registers itself (``register(app)``);
# the help lists the ones named here first, then the rest by name.
FIRST = ["demo", "serve", "map", "simulate", "eval"]
_FOUND = {m.name for m in pkgutil.iter_modules(_commands.__path__) if not m.name.startswith("_")}
COMMAND_MODULES = [m for m in FIRST if m in _FOUND] + sorted(_FOUND - set(FIRST))

for _name in COMMAND_MODULES:
    importlib.import_module(f"app.commands.{_name}").register(app)


def main() -> None:
    # a crash inside a native library (Open3D, OpenCV) prints the Python stack that led to it
    faulthandler.enable()
    app()


if __name__ == "__main__":
    main()
