"""Import a module of the core the way Blender lays the extension out, in a process without bpy.

Installed, the repository root is one package (`bl_ext.<repo>.demoblend`) and the core's
modules reach the solver as ``..solver`` (`demoblend_addon/rig_profiles.py` imports the
body vocabulary from `solver.body` so). A plain process has no such package: `import_core`
makes one, `demoblend_layout`, whose path is the repository root, without running the
root `__init__.py` (that one registers with Blender). Only the modules imported and their
own imports load, so a pure module imported here proves it needs no bpy.
"""

import importlib
import importlib.machinery
import importlib.util
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]
PACKAGE = "demoblend_layout"


def layout_package():
    """The stand-in for the installed extension's package (created once per process)."""
    package = sys.modules.get(PACKAGE)
    if package is None:
        spec = importlib.machinery.ModuleSpec(PACKAGE, None, is_package=True)
        spec.submodule_search_locations = [str(ROOT)]
        package = importlib.util.module_from_spec(spec)
        sys.modules[PACKAGE] = package
    return package


def import_core(name):
    """The module `name` (e.g. ``"demoblend_addon.rig_profiles"``) inside the layout package."""
    layout_package()
    return importlib.import_module(f"{PACKAGE}.{name}")
