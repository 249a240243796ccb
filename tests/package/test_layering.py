"""solver/ and demoblend_addon/devices/ never import bpy: proven in a fresh process."""

import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]

_PROBE = r'''
import importlib, importlib.abc, pkgutil, sys
sys.path.insert(0, sys.argv[1])

class _NoBlender(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("bpy", "mathutils", "bpy_extras", "bmesh", "gpu"):
            raise ImportError(f"{name} imported from a bpy-free package")
        return None

sys.meta_path.insert(0, _NoBlender())
imported = []
for package in ("solver", "demoblend_addon.devices"):
    pkg = importlib.import_module(package)
    imported.append(package)
    for info in pkgutil.walk_packages(pkg.__path__, package + "."):
        importlib.import_module(info.name)
        imported.append(info.name)
assert not [m for m in sys.modules if m.split(".")[0] in ("bpy", "mathutils")]
print("\n".join(imported))
'''


def test_pure_packages_import_without_blender():
    result = subprocess.run(
        [sys.executable, "-c", _PROBE, str(ROOT)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    modules = set(result.stdout.split())
    assert {"solver", "solver.quat", "solver.skeleton", "demoblend_addon.devices",
            "demoblend_addon.devices.sample"} <= modules


def test_pure_packages_use_relative_imports_only():
    """So they import both as top-level packages and inside bl_ext.<repo>.demoblend."""
    offenders = []
    for package in ("solver", "demoblend_addon/devices"):
        for path in (ROOT / package).rglob("*.py"):
            for number, line in enumerate(path.read_text().splitlines(), 1):
                stripped = line.strip()
                if stripped.startswith(("from solver", "import solver", "from demoblend_addon", "import demoblend_addon")):
                    offenders.append(f"{path.relative_to(ROOT)}:{number}: {stripped}")
    assert offenders == []
