"""The house's layers, proven in fresh processes without Blender.

- `solver/`, `demoblend_addon/devices/` and the pure modules of the core never import bpy
  (nor mathutils, bpy_extras, bmesh, gpu). The core's pure modules are imported the way
  Blender lays the extension out (`tests/support/extension_layout.py`), since they reach
  the solver as ``..solver``. Every module of `demoblend_addon/` that imports without bpy
  is found and imported; `PURE_CORE_MODULES` are the ones that must stay so.
- solver and devices use relative imports inside their own package only.
- Arrows point down: nothing the extension runs (`demoblend_addon/`, `solver/`,
  `operators/`, `panels/`) imports the sample data folder or the tests.
"""

import ast
import json
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]

# The core's modules that must never need bpy: the body vocabulary's users and the pure
# rooms the bpy glue is built on (dotted, under demoblend_addon).
PURE_CORE_MODULES = (
    "demoblend_addon.humanoid",          # the sample rig's bone table
    "demoblend_addon.rig_profiles",      # bone-naming profiles, detection (the role vocabulary's user)
    "demoblend_addon.recording",         # the sample buffer, timebase and resampling
    "demoblend_addon.mapping_adapter",   # the capture session's solver adapter (sources -> mapper)
    "demoblend_addon.role_skeleton",     # the role tree the mappers solve on, and back onto the rig's bones
    "demoblend_addon.commands",          # the controller command table
    "demoblend_addon.errors",
    "demoblend_addon.version",
)

BLENDER_MODULES = ("bpy", "mathutils", "bpy_extras", "bmesh", "gpu")

_GUARD = r'''
import importlib, importlib.abc, sys

class _NoBlender(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in %r:
            raise ImportError(f"{name} imported from a bpy-free module")
        return None

sys.meta_path.insert(0, _NoBlender())
''' % (BLENDER_MODULES,)

_PACKAGES_PROBE = _GUARD + r'''
import pkgutil
sys.path.insert(0, sys.argv[1])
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

# Imports each named core module in the extension's layout; prints {module: null} for a
# pure one, {module: "why not"} for one that needs Blender (or fails otherwise).
_CORE_PROBE = _GUARD + r'''
import json, traceback
sys.path.insert(0, sys.argv[1])
from tests.support.extension_layout import PACKAGE, import_core
results = {}
for name in sys.argv[2:]:
    try:
        import_core(name)
        results[name] = None
    except Exception as exc:  # the reason is the result
        results[name] = f"{type(exc).__name__}: {exc}"
leaked = [m for m in sys.modules if m.split(".")[0] in ("bpy", "mathutils")]
print(json.dumps({"results": results, "leaked": leaked}))
'''


def _core_modules():
    """Every module under demoblend_addon/ except the devices package (tested whole above)."""
    names = []
    for path in sorted((ROOT / "demoblend_addon").rglob("*.py")):
        relative = path.relative_to(ROOT).with_suffix("")
        parts = relative.parts
        if "devices" in parts or "__pycache__" in parts:
            continue
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names.append(".".join(parts))
    return names


def _probe_core(names):
    result = subprocess.run([sys.executable, "-c", _CORE_PROBE, str(ROOT), *names],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.splitlines()[-1])


def test_pure_packages_import_without_blender():
    result = subprocess.run(
        [sys.executable, "-c", _PACKAGES_PROBE, str(ROOT)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    modules = set(result.stdout.split())
    assert {"solver", "solver.quat", "solver.skeleton", "solver.body", "demoblend_addon.devices",
            "demoblend_addon.devices.sample"} <= modules


def test_pure_core_modules_import_without_blender():
    """Each of PURE_CORE_MODULES imports, as installed, in a process that refuses bpy."""
    probe = _probe_core(list(PURE_CORE_MODULES))
    failures = {name: why for name, why in probe["results"].items() if why is not None}
    assert failures == {}
    assert probe["leaked"] == []


def test_every_core_module_that_needs_no_blender_is_proven_so():
    """The whole core: a module either imports without bpy (and then is pure, whatever list
    it is on) or fails only because it asks for Blender. (A failed import leaves nothing
    behind in sys.modules, so one process can try them all.)"""
    names = _core_modules()
    assert set(PURE_CORE_MODULES) <= set(names), "a pure core module is missing from the tree"
    probe = _probe_core(names)
    pure = {name for name, why in probe["results"].items() if why is None}
    other_failures = {name: why for name, why in probe["results"].items()
                      if why is not None and "imported from a bpy-free module" not in why}
    assert other_failures == {}
    assert set(PURE_CORE_MODULES) <= pure
    assert probe["leaked"] == []


def _imports(path):
    """(line, dotted module) of every import statement in a file; relative ones keep their dots."""
    tree = ast.parse(path.read_text(), str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            found.append((node.lineno, "." * node.level + node.module))
        elif isinstance(node, ast.ImportFrom):   # from .. import x: x is the module
            found += [(node.lineno, "." * node.level + alias.name) for alias in node.names]
    return found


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


def test_the_extension_never_imports_the_sample_data_or_the_tests():
    offenders = []
    for folder in ("demoblend_addon", "solver", "operators", "panels"):
        for path in (ROOT / folder).rglob("*.py"):
            for number, module in _imports(path):
                if module.lstrip(".").split(".")[0] in ("sample_rigs", "tests"):
                    offenders.append(f"{path.relative_to(ROOT)}:{number}: {module}")
    assert offenders == []
