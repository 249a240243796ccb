"""Puts the repository root on sys.path so the bpy-free packages import as `solver` and
`demoblend_addon.devices` (the Blender tests import the installed extension instead)."""

import os
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


import pytest  # noqa: E402


def _a_pose_rig(angle):
    """The sample rig with its arms modelled `angle` radians down (an A-pose rest), and
    the local rotations that lift them back to a T-pose, built by hand."""
    import numpy as np

    from demoblend_addon import humanoid
    from solver import quat, skeleton_from_bone_table

    names, parents, heads, tails, rolls = (list(x) for x in humanoid.bone_table())
    arm = ("upper_arm", "forearm", "hand", "thumb", "index", "middle", "ring", "pinky")
    for i, name in enumerate(names):
        base, _, side = name.partition(".")
        if side and base.startswith(arm):
            sign = 1.0 if side == "L" else -1.0
            shoulder = np.array([sign * 0.17, 0.0, 1.42])
            r = quat.from_axis_angle([0.0, sign, 0.0], angle)
            heads[i] = tuple(shoulder + quat.rotate(r, np.array(heads[i]) - shoulder))
            tails[i] = tuple(shoulder + quat.rotate(r, np.array(tails[i]) - shoulder))
    rig = skeleton_from_bone_table(names, parents, heads, tails, rolls)
    t_pose = rig.rest_pose()
    _, rot = rig.fk(rig.rest_pose())
    for side, sign in (("L", 1.0), ("R", -1.0)):
        j = rig.index(f"upper_arm.{side}")
        lift = quat.from_axis_angle([0.0, -sign, 0.0], angle)
        t_pose[j] = quat.multiply(quat.multiply(quat.conjugate(rot[j]), lift), rot[j])
    return rig, t_pose


@pytest.fixture
def a_pose_rig():
    """Build an A-posed variant of the sample rig: a_pose_rig(angle) -> (skeleton, T-pose)."""
    return _a_pose_rig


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
