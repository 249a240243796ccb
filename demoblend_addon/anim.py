"""Actions through the slotted-action API, one adapter for Blender 4.5 and 5.x.

Blender 4.4 introduced slots, layers and channelbags; 5.0 removed `Action.fcurves` and
`Action.groups`. Everything DemoBlend reads or writes goes through the channelbag of one
slot, so the same code runs on both lines. Keys are written in bulk (`keyframe_points.add`
+ `foreach_set`), never one `keyframe_insert` at a time.
"""

import numpy as np

import bpy
from bpy_extras import anim_utils

# Blender's interpolation enum value for LINEAR, as foreach_set('interpolation') wants ints.
_INTERPOLATION = {
    item.identifier: item.value
    for item in bpy.types.Keyframe.bl_rna.properties["interpolation"].enum_items
}


def new_action(name, id_type="OBJECT", slot_name=None):
    """A new Action with one slot for `id_type` (named `slot_name`, default the action's name)."""
    action = bpy.data.actions.new(name)
    slot = action.slots.new(id_type=id_type, name=slot_name or name)
    return action, slot


def ensure_channelbag(action, slot):
    """The channelbag holding `slot`'s F-curves, created (with its layer and strip) if needed."""
    ensure = getattr(anim_utils, "action_ensure_channelbag_for_slot", None)
    if ensure is not None:  # Blender 5.0+
        return ensure(action, slot)
    # Blender 4.5: build the one layer + keyframe strip that 5.x's helper would build.
    if not action.layers:
        action.layers.new("Layer")
    layer = action.layers[0]
    strip = layer.strips[0] if layer.strips else layer.strips.new(type="KEYFRAME")
    return strip.channelbag(slot, ensure=True)


def channelbag(action, slot):
    """The channelbag of `slot`, or None when the action has no channels for it."""
    return anim_utils.action_get_channelbag_for_slot(action, slot)


def assign(id_data, action, slot):
    """Make `action` (and its `slot`) the active animation of `id_data`."""
    anim_data = id_data.animation_data or id_data.animation_data_create()
    anim_data.action = action
    anim_data.action_slot = slot


def assigned_slot(id_data):
    """(action, slot) assigned to `id_data`, or (None, None)."""
    anim_data = id_data.animation_data
    if anim_data is None or anim_data.action is None:
        return None, None
    return anim_data.action, anim_data.action_slot


def write_channels(bag, channels, frames, group=None, interpolation="LINEAR"):
    """Write keyed arrays as F-curves in one bulk call per curve.

    bag: a channelbag (`ensure_channelbag`).
    channels: {data_path: values (n_frames, n_components)}; existing F-curves of the same
    path and index are replaced, so writing twice leaves one clean set of curves.
    frames: (n_frames,) frame numbers shared by all channels.
    group: {data_path: group name}, e.g. the bone name, as Blender's own keying does.
    """
    frames = np.asarray(frames, dtype=np.float32)
    n = len(frames)
    interp = _INTERPOLATION[interpolation]
    groups = {}
    for data_path, values in channels.items():
        values = np.asarray(values, dtype=np.float32).reshape(n, -1)
        group_name = group.get(data_path) if group else None
        grp = None
        if group_name:
            grp = groups.get(group_name)
            if grp is None:
                grp = bag.groups.get(group_name) or bag.groups.new(group_name)
                groups[group_name] = grp
        for index in range(values.shape[1]):
            old = bag.fcurves.find(data_path, index=index)
            if old is not None:
                bag.fcurves.remove(old)
            fc = bag.fcurves.new(data_path, index=index)
            if grp is not None:
                fc.group = grp
            fc.keyframe_points.add(n)
            co = np.empty((n, 2), dtype=np.float32)
            co[:, 0] = frames
            co[:, 1] = values[:, index]
            fc.keyframe_points.foreach_set("co", co.ravel())
            fc.keyframe_points.foreach_set("interpolation", np.full(n, interp, dtype=np.int32))
            fc.update()


def read_channel(bag, data_path, n_components):
    """(frames, values (n_keys, n_components)) of a keyed channel, read in bulk.

    All components must be keyed on the same frames (as `write_channels` writes them);
    returns None when the channel is not keyed.
    """
    curves = [bag.fcurves.find(data_path, index=i) for i in range(n_components)]
    if any(fc is None for fc in curves):
        return None
    n = len(curves[0].keyframe_points)
    frames = None
    values = np.empty((n, n_components), dtype=np.float64)
    for i, fc in enumerate(curves):
        if len(fc.keyframe_points) != n:
            raise ValueError(f"F-curve {data_path}[{i}] has {len(fc.keyframe_points)} keys, expected {n}")
        co = np.empty(2 * n, dtype=np.float32)
        fc.keyframe_points.foreach_get("co", co)
        co = co.reshape(n, 2)
        if frames is None:
            frames = co[:, 0].astype(np.float64)
        values[:, i] = co[:, 1]
    return frames, values


def evaluate_channel(bag, data_path, n_components, frames):
    """Values (len(frames), n_components) of a channel evaluated at arbitrary frames."""
    out = np.zeros((len(frames), n_components))
    for i in range(n_components):
        fc = bag.fcurves.find(data_path, index=i)
        if fc is None:
            raise KeyError(f"no F-curve {data_path}[{i}]")
        out[:, i] = [fc.evaluate(f) for f in frames]
    return out
