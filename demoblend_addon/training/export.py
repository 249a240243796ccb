"""Game export of baked gestures: Blender's own glTF 2.0 and FBX exporters, plus a JSON sidecar.

Each baked Action becomes one animation named after the Action. Both exporters are given
exactly the baked Actions -- not the recorded takes or examples that share the rig -- by
exporting a temporary twin of the armature (same Armature data, so the same bones) whose
NLA holds one track per baked Action (glTF `NLA_TRACKS` mode names each animation after its
track; FBX with NLA strips names each take after its strip). The twin carries the rig's
name during the export and is removed afterwards; the scene is left as it was.

The sidecar (`<name>.json`) lists, per animation, the target (world), the chosen
examples and their weights, the error per constraint, the frame range and the
parameterization frame -- what a game needs to pick a gesture or re-blend at run time.
"""

import json
import os

import bpy

from .. import actions
from .bake import BAKED_CLUSTER
from .problem import TrainingError

SIDECAR_VERSION = 1


def baked_actions(armature=None, cluster_name=None):
    """DemoBlend's baked Actions (of one cluster, if given), by name; only those `armature` can play."""
    out = []
    for action in bpy.data.actions:
        cluster = actions.metadata(action, BAKED_CLUSTER)
        if cluster is None or (cluster_name and cluster != cluster_name):
            continue
        if armature is not None and not any(s.identifier == "OB" + armature.name for s in action.slots):
            continue
        out.append(action)
    return sorted(out, key=lambda a: a.name)


def sidecar(armature, baked):
    """The JSON sidecar (a dict) of the exported Actions."""
    animations = []
    for action in baked:
        start, end = actions.trim(action)
        animations.append({
            "name": action.name, "cluster": actions.metadata(action, BAKED_CLUSTER),
            "target": actions.metadata(action, "target"), "target_world": actions.metadata(action, "target_world"),
            "examples": actions.metadata(action, "examples"), "weights": actions.metadata(action, "weights"),
            "constraints": actions.metadata(action, "error_kinds"), "errors": actions.metadata(action, "errors"),
            "reached": bool(actions.metadata(action, "reached", False)),
            "baked_vs_solver_mm": actions.metadata(action, "baked_vs_solver_mm"),
            "frame_start": start, "frame_end": end, "param_frame": actions.param_frame(action),
            "fps": bpy.context.scene.render.fps / (bpy.context.scene.render.fps_base or 1.0),
        })
    return {"format": "demoblend-gestures", "version": SIDECAR_VERSION, "rig": armature.name,
            "units": {"target_world": "m", "errors": "m (position, planar, height range) or chordal rad"},
            "animations": animations}


def export_gestures(context, armature, baked, directory, name, formats=("GLTF", "FBX")):
    """Export `baked` Actions of `armature` to `directory`/`name`.gltf/.fbx/.json; returns the paths."""
    if armature is None or armature.type != "ARMATURE":
        raise TrainingError("export needs the armature the gestures were baked on")
    if not baked:
        raise TrainingError(f"no baked Actions for '{armature.name}' to export: bake some first")
    if not formats:
        raise TrainingError("pick at least one format (glTF, FBX)")
    directory = bpy.path.abspath(directory)
    os.makedirs(directory, exist_ok=True)
    base = os.path.join(directory, bpy.path.clean_name(name))
    paths = {}
    with _export_twin(context, armature, baked):
        if "GLTF" in formats:
            paths["gltf"] = base + ".gltf"
            bpy.ops.export_scene.gltf(filepath=paths["gltf"], export_format="GLTF_SEPARATE", use_selection=True,
                                      export_animation_mode="NLA_TRACKS", export_force_sampling=True)
        if "FBX" in formats:
            paths["fbx"] = base + ".fbx"
            bpy.ops.export_scene.fbx(filepath=paths["fbx"], use_selection=True, object_types={"ARMATURE"},
                                     bake_anim=True, bake_anim_use_all_actions=False,
                                     bake_anim_use_nla_strips=True, bake_anim_force_startend_keying=True,
                                     add_leaf_bones=False, axis_forward="-Z", axis_up="Y")
    paths["json"] = base + ".json"
    with open(paths["json"], "w") as handle:
        json.dump(sidecar(armature, baked), handle, indent=1, sort_keys=True)
    return paths


class _export_twin:
    """Context: a twin of `armature` carrying its name, one NLA track per Action, selected alone."""

    def __init__(self, context, armature, baked):
        self.context = context
        self.armature = armature
        self.baked = baked

    def __enter__(self):
        context, armature = self.context, self.armature
        view_layer = context.view_layer
        self.selection = [o for o in view_layer.objects if o.select_get()]
        self.active = view_layer.objects.active
        self.name = armature.name
        twin = armature.copy()  # shares the Armature data: same bones, same rest
        twin.animation_data_clear()
        twin.parent = None
        twin.matrix_world = armature.matrix_world.copy()
        self.collection = bpy.data.collections.new("DemoBlend export")
        context.scene.collection.children.link(self.collection)
        self.collection.objects.link(twin)
        self.twin = twin
        armature.name = self.name + ".demoblend-export"
        twin.name = self.name  # the animations' slots ("OB" + rig name) match the twin now
        anim_data = twin.animation_data_create()
        for action in self.baked:
            track = anim_data.nla_tracks.new()
            track.name = action.name
            start, end = actions.trim(action)
            strip = track.strips.new(action.name, start, action)
            if strip.action_slot is None:
                slot = next((s for s in action.slots if s.identifier == "OB" + self.name), None)
                if slot is not None:
                    strip.action_slot = slot
                    strip.action_frame_start, strip.action_frame_end = start, end
        for obj in self.selection:
            obj.select_set(False)
        twin.select_set(True)
        view_layer.objects.active = twin
        return twin

    def __exit__(self, *_exc):
        view_layer = self.context.view_layer
        bpy.data.objects.remove(self.twin)
        bpy.data.collections.remove(self.collection)
        self.armature.name = self.name
        for obj in self.selection:
            if obj.name in view_layer.objects:
                obj.select_set(True)
        view_layer.objects.active = self.active
        return False


def read_gltf_animations(path):
    """[(name, frame count)] of a .gltf file's animations (frames = the longest sampler input)."""
    with open(path) as handle:
        document = json.load(handle)
    accessors = document.get("accessors", [])
    out = []
    for animation in document.get("animations", []):
        counts = [accessors[s["input"]]["count"] for s in animation.get("samplers", [])]
        out.append((animation.get("name", ""), max(counts) if counts else 0))
    return out
