"""The layer rule: drivers -> slam -> app -> web, never backwards."""

import subprocess
import sys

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
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)


def test_slam_imports_no_outer_layer():
    r = _imports_cleanly("slam", {"app", "web", "drivers", "fastapi", "viser", "serial"})
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().endswith("ok")


def test_drivers_import_no_app_or_web():
    r = _imports_cleanly("drivers", {"app", "web", "fastapi", "viser"})
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().endswith("ok")
