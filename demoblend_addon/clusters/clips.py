"""Cluster examples as the solver sees them: Action -> `solver.MotionClip`, sampled once, cached.

An example Action is sampled on every frame of its trim (`actions.trim`) onto the solver
Skeleton of its armature (`rig.RigBridge`): the local rotation of every bone (read in its
own rotation mode) and the root bone's location, with the `param` marker as the clip's
parameterization frame. Frames are Blender frame numbers throughout (the clip's
frame_start is the trim start). F-curves are read in bulk through the slot's channelbag
(`anim.channelbag`); linear curves without modifiers (what DemoBlend writes) are
interpolated in numpy, anything else through `FCurve.evaluate`.

The cache is keyed on (armature, Action). An entry holds while the Action's cheap
fingerprint -- channel count, keyed range, trim, param frame, frame rate, slot, skeleton --
is unchanged and no depsgraph update, undo, redo or file load has touched the Action
since (a `depsgraph_update_post` handler drops entries of updated Actions, so editing keys
in the Graph Editor or from a script followed by `view_layer.update()` gives a fresh
clip). A script that changes key values with nothing evaluated in between calls `forget()`.
An unchanged Action returns the very same clip object, which keeps the solver caches
built on it valid.
"""

import zlib

import numpy as np

import bpy

from ...solver import MotionClip, quat
from ...solver.errors import SolverError
from .. import actions, anim
from ..rig import RigBridge
from . import model

_LINEAR = anim._INTERPOLATION["LINEAR"]

# (armature object name, Action name) -> (fingerprint, MotionClip)
_clip_cache = {}
# armature object name -> RigBridge (rebuilt when `matches` says its bones changed)
_bridge_cache = {}


class ExampleError(SolverError):
    """An Action that cannot be used as a cluster example (the message names it and why)."""


def bridge_for(armature_object):
    """The cached RigBridge of an armature object (rebuilt when its bones, modes or rest change)."""
    entry = _bridge_cache.get(armature_object.name)
    rest = _rest_key(armature_object)
    if entry is None or entry[0] != rest or not entry[1].matches(armature_object):
        entry = (rest, RigBridge(armature_object))
        _bridge_cache[armature_object.name] = entry
    return entry[1]


def _rest_key(armature_object):
    """A checksum of the rest pose (bone matrices), read in one bulk call."""
    bones = armature_object.data.bones
    rest = np.empty(len(bones) * 16, dtype=np.float32)
    bones.foreach_get("matrix_local", rest)
    return zlib.crc32(rest.tobytes())


def scene_fps(scene):
    return scene.render.fps / (scene.render.fps_base or 1.0)


def _fingerprint(armature_object, action, bridge, fps):
    slot = model.object_slot(action, armature_object)
    bag = anim.channelbag(action, slot) if slot is not None else None
    return (
        slot.identifier if slot is not None else None, len(bag.fcurves) if bag is not None else 0,
        tuple(action.curve_frame_range), actions.trim(action), actions.param_frame(action), float(fps),
        _bridge_cache[armature_object.name][0], bridge.skeleton.names,
        tuple(pb.rotation_mode for pb in armature_object.pose.bones),
    )


def action_clip(armature_object, action, fps=None):
    """The MotionClip of `action` on `armature_object` (cached; see the module docstring).

    fps: frames per second of the Action's frame numbers (default: the current scene's).
    Raises ExampleError naming the Action when it has no param marker, no channels for the
    armature, or a param frame outside its trim.
    """
    if fps is None:
        fps = scene_fps(bpy.context.scene)
    bridge = bridge_for(armature_object)
    fingerprint = _fingerprint(armature_object, action, bridge, fps)
    key = (armature_object.name, action.name)
    cached = _clip_cache.get(key)
    if cached is not None and cached[0] == fingerprint:
        return cached[1]
    clip = _ActionReader(armature_object, action, bridge).clip(fps)
    _clip_cache[key] = (fingerprint, clip)
    return clip


def forget(armature_name=None, action_names=None):
    """Drop cached clips (of one armature and/or some Actions; default all) and bridges."""
    for key in list(_clip_cache):
        if (armature_name is None or key[0] == armature_name) and (action_names is None or key[1] in action_names):
            del _clip_cache[key]
    if action_names is None:
        for key in [k for k in _bridge_cache if armature_name is None or k == armature_name]:
            del _bridge_cache[key]


@bpy.app.handlers.persistent
def _on_depsgraph_update(_scene, depsgraph):
    if not _clip_cache:
        return
    updated = {u.id.name for u in depsgraph.updates if isinstance(u.id, bpy.types.Action)}
    if updated:
        forget(action_names=updated)


@bpy.app.handlers.persistent
def _forget_all(*_args):
    forget()


_HANDLERS = (
    (bpy.app.handlers.depsgraph_update_post, _on_depsgraph_update),
    (bpy.app.handlers.undo_post, _forget_all),
    (bpy.app.handlers.redo_post, _forget_all),
    (bpy.app.handlers.load_post, _forget_all),
)


def register():
    for handlers, function in _HANDLERS:
        if function not in handlers:
            handlers.append(function)


def unregister():
    for handlers, function in _HANDLERS:
        if function in handlers:
            handlers.remove(function)
    forget()


class _ActionReader:
    """The channels of one Action for one armature, read once in bulk."""

    def __init__(self, armature_object, action, bridge):
        self.obj = armature_object
        self.action = action
        self.bridge = bridge
        slot = model.object_slot(action, armature_object)
        bag = anim.channelbag(action, slot) if slot is not None else None
        if bag is None or len(bag.fcurves) == 0:
            raise ExampleError(f"Action '{action.name}' has no animation channels for '{armature_object.name}'")
        self.curves = {}
        for fc in bag.fcurves:
            n = len(fc.keyframe_points)
            if n == 0:
                continue
            co = np.empty(2 * n, dtype=np.float32)
            fc.keyframe_points.foreach_get("co", co)
            interp = np.empty(n, dtype=np.int32)
            fc.keyframe_points.foreach_get("interpolation", interp)
            self.curves[(fc.data_path, fc.array_index)] = (fc, co.reshape(n, 2).astype(np.float64), interp)
        self.marked = actions.param_frame(action)
        self.trim = actions.trim(action)

    def _evaluate(self, path, index, frames, default):
        entry = self.curves.get((path, index))
        if entry is None:
            return np.full(len(frames), default)
        fc, co, interp = entry
        if len(fc.modifiers) == 0 and fc.extrapolation == "CONSTANT" and np.all(interp[:-1] == _LINEAR):
            return np.interp(frames, co[:, 0], co[:, 1])
        return np.array([fc.evaluate(f) for f in frames])

    def _channel(self, bone, prop, size, frames, defaults):
        path = actions.bone_path(bone, prop)
        return np.column_stack([self._evaluate(path, i, frames, defaults[i]) for i in range(size)])

    def clip(self, fps):
        action = self.action
        if self.marked is None:
            raise ExampleError(
                f"Action '{action.name}' has no parameterization frame: mark its stroke (pose marker "
                f"'{actions.PARAM_MARKER}') first")
        start, end = self.trim
        if not start <= self.marked <= end:
            raise ExampleError(
                f"Action '{action.name}': its parameterization frame {self.marked} lies outside its trim "
                f"{start}-{end}")
        frames = np.arange(start, end + 1, dtype=np.float64)
        skeleton = self.bridge.skeleton
        pose_bones = self.obj.pose.bones
        rotations = np.empty((len(frames), skeleton.n_joints, 4))
        for j, name in enumerate(skeleton.names):
            mode = pose_bones[name].rotation_mode
            if mode == "QUATERNION":
                rotations[:, j] = self._channel(name, "rotation_quaternion", 4, frames, (1.0, 0.0, 0.0, 0.0))
            elif mode == "AXIS_ANGLE":
                values = self._channel(name, "rotation_axis_angle", 4, frames, (0.0, 0.0, 1.0, 0.0))
                rotations[:, j] = quat.from_axis_angle(values[:, 1:], values[:, 0])
            else:
                rotations[:, j] = _euler_to_quaternions(
                    self._channel(name, "rotation_euler", 3, frames, (0.0, 0.0, 0.0)), mode)
        root = self._channel(skeleton.names[0], "location", 3, frames, (0.0, 0.0, 0.0))
        norms = np.linalg.norm(rotations, axis=-1)
        if np.any(~np.isfinite(norms)) or np.any(norms < 1e-9):
            j = int(np.argwhere(~np.isfinite(norms) | (norms < 1e-9))[0][1])
            raise ExampleError(f"Action '{action.name}': the rotation of bone '{skeleton.names[j]}' is zero or "
                               f"not finite")
        return MotionClip(skeleton, rotations, root, fps, float(self.marked), None, action.name,
                          frame_start=float(start))


def _euler_to_quaternions(values, mode):
    from mathutils import Euler

    return np.array([tuple(Euler(v, mode).to_quaternion()) for v in values])
