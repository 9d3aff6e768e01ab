"""The layer rule: slam imports none of app, web, drivers, FastAPI, viser or pyserial."""

import subprocess
import sys

BLOCKED = ["app", "web", "drivers", "fastapi", "viser", "serial"]


def test_slam_imports_no_outer_layer():
    code = f"""
import importlib, pkgutil, sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in {BLOCKED!r}:
            raise ImportError('slam must not import ' + name)
sys.meta_path.insert(0, Block())
import slam
for m in pkgutil.walk_packages(slam.__path__, 'slam.'):
    importlib.import_module(m.name)
print('ok')
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().endswith("ok")


def test_drivers_import_no_app_or_web():
    code = """
import importlib, pkgutil, sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('app', 'web', 'fastapi', 'viser'):
            raise ImportError('drivers must not import ' + name)
sys.meta_path.insert(0, Block())
import drivers
for m in pkgutil.walk_packages(drivers.__path__, 'drivers.'):
    importlib.import_module(m.name)
print('ok')
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
