"""Puts the repository root on sys.path so the bpy-free packages import as `solver` and
`demoblend_addon.devices` (the Blender tests import the installed extension instead)."""

import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))
