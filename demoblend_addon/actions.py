"""The one place DemoBlend writes and reads Actions: channels, the `param` marker, the trim.

Recorded takes, cluster examples and baked gestures are all plain Actions, so one set of
rules applies to each of them:

- the parameterization frame (the stroke, the end of a pointing) is the pose marker named
  `PARAM_MARKER`; it travels with the Action, and the Action Editor shows and drags it;
- the trim is the Action's manual frame range (`use_frame_range`, `frame_start`,
  `frame_end`), which the NLA and Blender's exporters respect; the parameterization frame
  always lies inside it;
- provenance and solutions are custom properties prefixed `PROP_PREFIX`.

Frames here are Blender's frame numbers (the scene's numbering, 1-based in a default scene).
Runs on the main thread only.
"""

from __future__ import annotations

import json
import math

import numpy as np

from ..solver import quat
from ..solver.errors import SolverError

#: name of the pose marker that holds an example's parameterization frame
PARAM_MARKER = "param"
#: prefix of the custom properties DemoBlend writes on an Action
PROP_PREFIX = "demoblend_"


class ActionError(SolverError):
    """An Action edit or write that would break the rules above (the message says why; a
    domain error, so operators and the live session report it as written)."""


# ---------------------------------------------------------------------------------------
# The parameterization frame
# ---------------------------------------------------------------------------------------


def param_marker(action):
    """The `param` pose marker of `action`, or None."""
    return action.pose_markers.get(PARAM_MARKER)


def param_frame(action):
    """The parameterization frame of `action` (an int frame number), or None when unmarked."""
    marker = param_marker(action)
    return None if marker is None else int(marker.frame)


def set_param_frame(action, frame, *, clamp_to_trim=False):
    """Put the parameterization frame of `action` at `frame` (created if missing); returns it.

    A frame outside the trim is refused (`ActionError`), or moved to the nearest end of it
    with `clamp_to_trim`.
    """
    frame = _checked_frame(frame, "parameterization frame")
    start, end = trim(action)
    if not start <= frame <= end:
        if not clamp_to_trim:
            raise ActionError(f"frame {frame} is outside the trim {start}-{end} of '{action.name}'")
        frame = min(max(frame, start), end)
    marker = param_marker(action) or action.pose_markers.new(PARAM_MARKER)
    marker.frame = frame
    return frame


def clear_param_frame(action):
    """Remove the parameterization frame of `action`; True if there was one."""
    marker = param_marker(action)
    if marker is None:
        return False
    action.pose_markers.remove(marker)
    return True


# ---------------------------------------------------------------------------------------
# The trim (the manual frame range)
# ---------------------------------------------------------------------------------------


def trim(action):
    """(start, end) frame numbers of `action`: its manual frame range, else its keys' range."""
    if action.use_frame_range:
        start, end = action.frame_start, action.frame_end
    else:
        start, end = action.frame_range
    return int(math.floor(start + 1e-6)), int(math.ceil(end - 1e-6))


def set_trim(action, start=None, end=None):
    """Set the manual frame range of `action` (None keeps that end); returns (start, end).

    A trim that would leave the parameterization frame outside, or end before it starts,
    is refused with `ActionError` and changes nothing.
    """
    old_start, old_end = trim(action)
    start = old_start if start is None else _checked_frame(start, "trim start")
    end = old_end if end is None else _checked_frame(end, "trim end")
    if end <= start:
        raise ActionError(f"the trim of '{action.name}' would end (frame {end}) before it starts (frame {start})")
    marked = param_frame(action)
    if marked is not None and not start <= marked <= end:
        raise ActionError(f"the trim {start}-{end} would exclude the parameterization frame {marked} "
                          f"of '{action.name}'; move the mark first")
    action.use_frame_range = True
    # Blender keeps frame_end >= frame_start on every assignment: set them in a safe order.
    if start > action.frame_end:
        action.frame_end, action.frame_start = float(end), float(start)
    else:
        action.frame_start, action.frame_end = float(start), float(end)
    return start, end


def _checked_frame(frame, what):
    try:
        value = float(frame)
    except (TypeError, ValueError):
        raise ActionError(f"the {what} must be a frame number, not {frame!r}") from None
    if not math.isfinite(value) or abs(value) > 1_048_574:  # Blender's MAXFRAME
        raise ActionError(f"the {what} {frame!r} is not a usable frame number")
    return int(round(value))


# ---------------------------------------------------------------------------------------
# Metadata
# ---------------------------------------------------------------------------------------


def set_metadata(action, values):
    """Store {key: value} as `PROP_PREFIX + key` custom properties (nested values as JSON)."""
    for key, value in values.items():
        action[PROP_PREFIX + key] = _idprop(value)


def metadata(action, key, default=None):
    """The custom property `PROP_PREFIX + key` of `action` (JSON text decoded), or `default`."""
    value = action.get(PROP_PREFIX + key, default)
    if isinstance(value, str) and value[:1] in "[{":
        try:
            return json.loads(value)
        except ValueError:
            return value
    if hasattr(value, "to_list"):
        return value.to_list()
    if hasattr(value, "to_dict"):
        return value.to_dict()
    return value


def _idprop(value):
    """Custom properties hold numbers, strings and flat lists; anything nested goes as JSON."""
    if isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, (list, tuple)) and all(isinstance(v, (int, float)) for v in value):
        return list(value)
    return json.dumps(value, sort_keys=True)


# ---------------------------------------------------------------------------------------
# Writing sampled motion as an Action
# ---------------------------------------------------------------------------------------


def bone_path(name, prop):
    """The F-curve data path of pose bone `name`'s property `prop` (names escaped)."""
    return f'pose.bones["{_escape(name)}"].{prop}'


def _escape(name):
    return name.replace("\\", "\\\\").replace('"', '\\"')


def write_pose_action(obj, bridge, rotations, translations, frames, *, name, root_bone, driven_bones=None,
                      param_frame=None, metadata=None, assign=True):
    """Create one Action from sampled local poses, in bulk; returns it.

    rotations (N, J, 4) / translations (N, J, 3): local pose channels per frame in solver
    order (`bridge.skeleton.names`); made hemisphere-continuous here. Keyed: the rotation
    of every bone in `driven_bones` (default: every bone whose rotation moves or leaves
    the rest pose) and the root's location; bones kept in an Euler/axis-angle mode are
    keyed in their own mode (as the rig drives them). One F-curve group per bone. The
    Action gets a fake user, the frames as its trim, `param_frame` as its `param` marker
    and `metadata` as custom properties. Non-finite values are refused before anything
    is created (`ActionError` naming the bone and frame).
    """
    import bpy
    from . import anim

    rotations = np.asarray(rotations, dtype=float)
    translations = np.asarray(translations, dtype=float)
    frames = np.asarray(frames, dtype=float)
    names = bridge.skeleton.names
    _refuse_non_finite(rotations, names, frames, "rotation")
    _refuse_non_finite(translations, names, frames, "location")
    rotations = quat.make_continuous(quat.normalize(rotations), axis=0)
    if driven_bones is None:
        moved = np.any(np.abs(rotations - rotations[:1]) > 1e-7, axis=(0, 2))
        off_rest = np.any(np.abs(rotations[0] - quat.IDENTITY) > 1e-7, axis=-1)
        driven_bones = [n for n, m, o in zip(names, moved, off_rest) if m or o]
    index = {n: i for i, n in enumerate(names)}
    pose_bones = obj.pose.bones
    channels, groups = {}, {}
    for bone in driven_bones:
        j = index[bone]
        pose_bone = pose_bones.get(bone)
        if pose_bone is None:
            continue
        mode = pose_bone.rotation_mode
        if mode == "QUATERNION":
            path = bone_path(bone, "rotation_quaternion")
            channels[path] = rotations[:, j]
        elif mode == "AXIS_ANGLE":
            axis, angle = quat.to_axis_angle(rotations[:, j])
            path = bone_path(bone, "rotation_axis_angle")
            channels[path] = np.column_stack((angle, axis))
        else:
            path = bone_path(bone, "rotation_euler")
            channels[path] = _to_euler(rotations[:, j], mode)
        groups[path] = bone
    if root_bone is not None and root_bone in index:
        path = bone_path(root_bone, "location")
        channels[path] = translations[:, index[root_bone]]
        groups[path] = root_bone

    action, slot = anim.new_action(name, slot_name=obj.name)
    try:
        bag = anim.ensure_channelbag(action, slot)
        anim.write_channels(bag, channels, frames, group=groups)
        action.use_fake_user = True
        action.use_frame_range = True
        action.frame_start = float(frames[0])
        action.frame_end = float(max(frames[-1], frames[0] + 1))
        if param_frame is not None:
            marker = action.pose_markers.new(PARAM_MARKER)
            marker.frame = int(param_frame)
        set_metadata(action, metadata or {})
    except Exception:
        bpy.data.actions.remove(action)
        raise
    if assign:
        anim.assign(obj, action, slot)
    return action


def _refuse_non_finite(values, names, frames, what):
    bad = ~np.isfinite(values).all(axis=-1)
    if bad.any():
        i, j = (int(v) for v in np.argwhere(bad)[0])
        frame = frames[i] if i < len(frames) else i
        raise ActionError(f"{what} of bone '{names[j]}' at frame {frame:g} is not finite "
                          f"({int(bad.sum())} values in all): nothing was written")


def _to_euler(rotations, mode):
    from mathutils import Euler, Quaternion

    out = np.empty((len(rotations), 3))
    previous = Euler((0.0, 0.0, 0.0), mode)
    for i, q in enumerate(rotations):
        previous = Quaternion(q).to_euler(mode, previous)  # compatible with the last: no flips
        out[i] = previous
    return out
