"""Puts the repository root on sys.path so the bpy-free packages import as `solver` and
`demoblend_addon.devices` (the Blender tests import the installed extension instead)."""

import os
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


_exit_status = 0


def pytest_sessionfinish(session, exitstatus):
    global _exit_status
    _exit_status = int(exitstatus)


def pytest_unconfigure(config):
    # The bpy module's C++ static destructors can deadlock at interpreter exit (bpy 4.5's
    # delayed-close thread waits on a condition being destroyed). Once pytest has written
    # its report, leave without running them, keeping pytest's exit status.
    if "bpy" in sys.modules:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(_exit_status)
