"""What every room of the capture package shares: its error, its folders, take files, the rig.

`CaptureError` is the problem a user can fix; the user folders and unique file names are
where takes and performer files go; `load_take` checks a take file before anything uses
it, and `take_setup` / `take_kind` read what its header and samples say about the set-up;
`armature_bone_map` and `mapping_for` give the bone map a session needs and its `Mapping`;
`hide_deforming_meshes` hides the character's meshes while it streams.
"""

from __future__ import annotations

import datetime
import os
import pathlib

import bpy
from bpy.app.handlers import persistent

from ...solver.errors import SolverError
from .. import bone_map as bone_maps
from ..devices.sample import Kind
from ..devices.takefile import TakeFormatError, read_take
from ..mapping_adapter import TRACKERS, VEST, Mapping, detect_kind
from ..rig_targets import capture_rig

#: the extension's own package (`bl_ext.<repo>.demoblend`), for extension_path_user
ROOT_PACKAGE = __package__.rsplit(".", 2)[0]

NS = 1_000_000_000

#: the roles a stream cannot do without
REQUIRED_ROLES = ("root", "spine", "head", "upper_arm.L", "forearm.L", "hand.L", "upper_arm.R", "forearm.R", "hand.R")


class CaptureError(SolverError):
    """A problem the user can fix (a missing file, a rig without bone map, no calibration)."""


# ---------------------------------------------------------------------------------------
# Paths
# ---------------------------------------------------------------------------------------


def user_directory(kind):
    """A folder under the extension's user directory ('takes', 'performers'), created."""
    return pathlib.Path(bpy.utils.extension_path_user(ROOT_PACKAGE, path=kind, create=True))


def take_directory(settings=None):
    """Where raw takes go: the scene's chosen folder, else the extension's user folder."""
    folder = getattr(settings, "take_directory", "") if settings is not None else ""
    if folder:
        path = pathlib.Path(bpy.path.abspath(folder))
        path.mkdir(parents=True, exist_ok=True)
        return path
    return user_directory("takes")


def timestamp():
    return datetime.datetime.now().strftime("%Y%m%d-%H%M%S")


def utc_now():
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def unique_path(folder, stem, suffix):
    path = pathlib.Path(folder) / f"{stem}{suffix}"
    k = 2
    while path.exists():
        path = pathlib.Path(folder) / f"{stem}-{k}{suffix}"
        k += 1
    return path


# ---------------------------------------------------------------------------------------
# Take files
# ---------------------------------------------------------------------------------------


def load_take(path):
    """Read and check a take file; CaptureError with the file (and field) when unusable.

    A take cut inside a record (a crash, an unplug) or damaged in the middle (a flipped
    byte) is accepted with every sample the reader could keep -- all before the damage and
    what it resynchronised on after; `take_damage_messages(take)` says what was skipped,
    with the file and offsets. Refused: no header, no samples, not a take file, a
    directory/FIFO/device, a header field of the wrong type.
    """
    path = os.fspath(path)
    if not path:
        raise CaptureError("no take file given")
    try:
        take = read_take(path)
    except TakeFormatError as exc:
        raise CaptureError(str(exc)) from None
    except FileNotFoundError:
        raise CaptureError(f"take file {path} does not exist") from None
    except OSError as exc:
        raise CaptureError(f"cannot read take file {path}: {exc.strerror or exc}") from None
    if not take.has_header:
        where = f": {take.damage[0].describe()}" if take.damage else ""
        raise CaptureError(f"take file {path} has no readable header{where}")
    if not take.samples:
        raise CaptureError(f"take file {path} holds no samples")
    return take


def take_damage_messages(take):
    """(level, text) warnings for what a damaged take lost: file, offset, what was skipped."""
    messages = [("WARNING", f"take file {take.path} is damaged; kept {len(take.samples)} samples: {damage.describe()}")
                for damage in take.damage[:5]]
    if take.damage_count > 5:
        messages.append(("WARNING", f"take file {take.path}: {take.damage_count - 5} more damaged places skipped"))
    return messages


def take_setup(take):
    """What a take's header says about its set-up: (source types, tracker point offsets)."""
    types = {s.get("name", ""): s.get("type", "") for s in take.sources}
    offsets = (take.header.get("metadata") or {}).get("tracker_point_offsets") or None
    return types, offsets


def take_kind(take):
    """(kind, position part) of a take: a vest with a head (or spine) position tracker, or trackers."""
    channels = {(s.channel, s.kind) for s in take.samples}
    kind = detect_kind(channels)
    position_part = None
    if kind == VEST:
        position_part = next((p for p in ("head", "spine") if (p, Kind.POSE) in channels), None)
    return kind, position_part


# ---------------------------------------------------------------------------------------
# The rig
# ---------------------------------------------------------------------------------------


def armature_bone_map(obj):
    """The armature's stored bone map (role -> bone), or CaptureError saying what is missing."""
    if obj is None or obj.type != "ARMATURE":
        raise CaptureError(f"'{getattr(obj, 'name', obj)}' is not an armature")
    if not bone_maps.has_bone_map(obj):
        raise CaptureError(f"armature '{obj.name}' has no bone map: detect it in the DemoBlend Rig panel "
                           "(Detect Bone Map) first")
    mapping = bone_maps.read(obj)
    missing = [role for role in REQUIRED_ROLES if not mapping.get(role)]
    if missing:
        raise CaptureError(f"the bone map of '{obj.name}' has no bone for {', '.join(missing)}: "
                           "assign them in the DemoBlend Rig panel")
    return mapping


def mapping_for(obj, kind=TRACKERS, position_part=None, tracker_point_offsets=None, *, bridge=None, bone_map=None):
    """The `Mapping` of armature `obj` (uncalibrated), of flavour `kind`, on its role tree
    (`bridge`: the session's `rig_targets.CaptureRig`, else one is built)."""
    bone_map = bone_map or armature_bone_map(obj)
    skeleton = (bridge or capture_rig(obj, bone_map)).skeleton
    return Mapping(skeleton, bone_map, kind, None, obj.data.demoblend_bone_map.rest_pose,
                   position_part, tracker_point_offsets)


def mapping_for_take(obj, take):
    """The `Mapping` of `obj` for the set-up a take was recorded with."""
    kind, position_part = take_kind(take)
    _types, offsets = take_setup(take)
    return mapping_for(obj, kind, position_part, offsets if kind == TRACKERS else None)


# Meshes hidden by a stream now: {mesh name: was hidden}. A file saved meanwhile must not
# keep them hidden, so they are shown for the save (save_pre) and hidden again after it.
_hidden_now = {}


@persistent
def _show_for_save(*_args):
    _set_hidden({name: was for name, was in _hidden_now.items()})


@persistent
def _hide_after_save(*_args):
    _set_hidden({name: True for name in _hidden_now})


def _set_hidden(states):
    for name, hidden in states.items():
        mesh = bpy.data.objects.get(name)
        if mesh is not None:
            mesh.hide_viewport = hidden


def _watch_saves(on):
    for handlers, fn in ((bpy.app.handlers.save_pre, _show_for_save), (bpy.app.handlers.save_post, _hide_after_save)):
        if on and fn not in handlers:
            handlers.append(fn)
        elif not on and fn in handlers:
            handlers.remove(fn)


def hide_deforming_meshes(obj):
    """Hide the meshes `obj` deforms (parented to it, or by an Armature modifier); returns
    {mesh name: was hidden} for `restore_meshes`. A file saved while they are hidden is
    saved with them shown."""
    hidden = {}
    for other in bpy.data.objects if obj is not None else ():
        if other.type != "MESH":
            continue
        deformed = other.parent == obj and other.parent_type == "ARMATURE"
        deformed = deformed or any(m.type == "ARMATURE" and m.object == obj for m in other.modifiers)
        if deformed:
            hidden[other.name] = other.hide_viewport
            other.hide_viewport = True  # not evaluated at all while hidden: the pose updates stay cheap
    for name, was in hidden.items():
        _hidden_now.setdefault(name, was)
    _watch_saves(bool(_hidden_now))
    return hidden


def restore_meshes(hidden):
    """Show the meshes `hide_deforming_meshes` hid as they were."""
    _set_hidden(hidden)
    for name in hidden:
        _hidden_now.pop(name, None)
    _watch_saves(bool(_hidden_now))
