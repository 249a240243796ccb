"""Example motions from BVH files, through Blender's own BVH importer, into a cluster.

Imported mocap keeps its own skeleton: the first file's armature becomes the cluster's
armature (when it has none); every later file must animate the same bones, its Action
joins the cluster and the armature the importer made for it is deleted. Each Action gets
its keyed range as the trim and its source file as metadata; marks are the animator's
(`model.mark_param`). All or nothing: a file that fails removes everything this call made.
"""

import os

import bpy

from .. import actions
from . import model

MOCAP_COMMON_START = "FLOOR_HEADING"


def import_bvh_examples(context, cluster, filepaths, *, global_scale=1.0, rotate_mode="NATIVE"):
    """Import each BVH file as an example Action of `cluster`; returns the new Actions.

    ClusterError naming the file (and nothing kept) for a missing file, one Blender's
    importer rejects, or one whose skeleton differs from the cluster's armature.
    """
    if not filepaths:
        raise model.ClusterError("no BVH files given")
    examples_before = len(cluster.examples)
    adopted_armature = cluster.armature is None
    new_objects, new_actions, temporary = [], [], []
    try:
        for path in filepaths:
            obj = _import_one(context, path, global_scale, rotate_mode)
            new_objects.append(obj)
            action = obj.animation_data.action if obj.animation_data else None
            if action is None:
                raise model.ClusterError(f"{path}: the BVH importer made no Action (a file without motion?)")
            new_actions.append(action)
            armature = cluster.armature or obj
            problem = model.action_problem(action, armature)
            if problem:
                raise model.ClusterError(f"{os.path.basename(path)}: {problem}")
            start, end = action.frame_range
            actions.set_trim(action, start, max(end, start + 1))
            actions.set_metadata(action, {"source_file": os.path.abspath(path), "source": "bvh"})
            model.add_example(cluster, action, armature=armature, make_active=False)
            if obj != cluster.armature:
                temporary.append(obj)
    except Exception:
        _undo(cluster, new_actions, new_objects, adopted_armature, examples_before)
        raise
    for obj in temporary:
        _remove_object(obj)
    if examples_before == 0:
        cluster.common_start = MOCAP_COMMON_START
    cluster.active_example_index = len(cluster.examples) - 1
    return new_actions


def _bvh_importer_enabled():
    try:
        bpy.ops.import_anim.bvh.get_rna_type()
    except (AttributeError, KeyError):
        return False
    return True


def _import_one(context, path, global_scale, rotate_mode):
    if not os.path.isfile(path):
        raise model.ClusterError(f"there is no BVH file '{path}'")
    if not _bvh_importer_enabled():
        raise model.ClusterError("Blender's BVH importer is not enabled: enable the 'BVH format' add-on "
                                 "(Preferences > Add-ons) and import again")
    before = set(bpy.data.objects)
    try:
        bpy.ops.import_anim.bvh(filepath=path, global_scale=global_scale, rotate_mode=rotate_mode,
                                use_fps_scale=False, update_scene_fps=False, update_scene_duration=False,
                                frame_start=1)
    except (RuntimeError, ValueError, IndexError, KeyError) as exc:  # the importer's own parse errors
        for obj in set(bpy.data.objects) - before:
            _remove_object(obj)
        # bpy.ops puts the importer's whole traceback in the message: its last line says what
        reason = (str(exc).strip().splitlines() or ["no reason given"])[-1]
        raise model.ClusterError(f"{path}: Blender's BVH importer cannot read it ({reason})") from None
    made = [obj for obj in set(bpy.data.objects) - before if obj.type == "ARMATURE"]
    if len(made) != 1:
        raise model.ClusterError(f"{path}: the BVH importer made {len(made)} armatures, expected one")
    return made[0]


def _undo(cluster, new_actions, new_objects, adopted_armature, examples_before):
    while len(cluster.examples) > examples_before:
        cluster.examples.remove(len(cluster.examples) - 1)
    if adopted_armature:
        cluster.armature = None
    for action in new_actions:
        bpy.data.actions.remove(action)
    for obj in new_objects:
        _remove_object(obj)
    cluster.active_example_index = max(0, min(cluster.active_example_index, len(cluster.examples) - 1))


def _remove_object(obj):
    data = obj.data
    bpy.data.objects.remove(obj)
    if isinstance(data, bpy.types.Armature) and data.users == 0:
        bpy.data.armatures.remove(data)
