"""The layer rule: drivers -> slam -> app -> web, never backwards.

A static scan of every ``import`` statement in a package's source, wherever it stands: at module
level, inside a function, under ``try:`` or ``if TYPE_CHECKING:`` (a function-level import of an
outer layer breaks the rule as surely as one at the top, only later). Relative imports are
resolved against the module's package. Importing the packages with the outer layers blocked
checks the same at import time.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

SLAM_BLOCKED = {"app", "web", "drivers", "fastapi", "viser", "serial", "uvicorn", "starlette"}
DRIVERS_BLOCKED = {"app", "web", "fastapi", "viser"}


def imported_modules(source: str, module: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``source`` (the text of ``module``)."""
    package = module.rsplit(".", 1)[0] if "." in module else module
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                name = ".".join(base + ([node.module] if node.module else []))
            else:
                name = node.module or ""
            found.append((node.lineno, name))
        elif isinstance(node, ast.Call) and getattr(node.func, "id", getattr(node.func, "attr", "")) in (
            "import_module", "__import__"
        ):
            if node.args and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str):
                found.append((node.lineno, node.args[0].value))
    return found


def violations(package: str, blocked: set[str]) -> list[str]:
    """``path:line imports name`` for each import of a blocked top-level package under ``package``/."""
    out = []
    for path in sorted((ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT)
        module = ".".join(rel.with_suffix("").parts)  # a package's __init__ keeps its package as parent
        for line, name in imported_modules(path.read_text(encoding="utf-8"), module):
            if name.split(".")[0] in blocked:
                out.append(f"{rel}:{line} imports {name}")
    return out


def test_slam_imports_no_outer_layer_anywhere():
    assert violations("slam", SLAM_BLOCKED) == []


def test_drivers_import_no_app_or_web_anywhere():
    assert violations("drivers", DRIVERS_BLOCKED) == []


def test_the_scan_catches_imports_an_import_time_check_misses(tmp_path):
    """A test of the test: function-level, guarded and relative imports are all found."""
    source = '''
import numpy as np

def later():
    import drivers.tum
    from app.runs import build_run

try:
    import serial
except ImportError:
    serial = None

def by_name():
    import importlib
    return importlib.import_module("web.viewer")
'''
    names = {n for _, n in imported_modules(source, "slam.example")}
    assert {"drivers.tum", "app.runs", "serial", "web.viewer"} <= names
    assert [n for n in names if n.split(".")[0] in SLAM_BLOCKED]
    # relative imports resolve inside the package
    assert ("1", "slam.geometry") in {(str(l), n) for l, n in imported_modules("from .geometry import se3_exp\n", "slam.x")}
    assert {n for _, n in imported_modules("from ..app import runs\n", "slam.sub.x")} == {"slam.app"}


_CHECK = """
import importlib, pkgutil, sys
blocked = {blocked!r}
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in blocked:
            raise ImportError('{package} must not import ' + name)
sys.meta_path.insert(0, Block())
import {package}
for m in pkgutil.walk_packages({package}.__path__, '{package}.'):
    importlib.import_module(m.name)
print('ok')
"""


def _imports_cleanly(package: str, blocked: set[str]) -> subprocess.CompletedProcess:
    code = _CHECK.format(package=package, blocked=blocked)
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)


def test_slam_imports_no_outer_layer_at_import_time():
    r = _imports_cleanly("slam", SLAM_BLOCKED)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().endswith("ok")


def test_drivers_import_no_app_or_web_at_import_time():
    r = _imports_cleanly("drivers", DRIVERS_BLOCKED)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().endswith("ok")
