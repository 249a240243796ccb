"""Operators of the modeling phase: clusters, their example Actions, marks, trims, replay, libraries.

Thin: each checks its input, calls `demoblend_addon.clusters` (model, display, library,
bvh_import) and reports. They act on the active cluster and its active example unless a
property names another; the same calls serve the controller's command table.
"""

import os

import bpy
from bpy_extras.io_utils import ExportHelper, ImportHelper

from ..demoblend_addon import actions, bone_map
from ..demoblend_addon.clusters import bvh_import, display, library, model
from ..demoblend_addon.clusters.properties import GESTURE_ITEMS
from ..demoblend_addon.errors import report_exception
from ..demoblend_addon.properties import PHASE_ITEMS


def _run(operator, function, *args, **kwargs):
    """(result, None) or (None, {'CANCELLED'}) with the error reported."""
    try:
        return function(*args, **kwargs), None
    except Exception as exc:  # noqa: BLE001 - report_exception tells domain errors from bugs
        return None, report_exception(operator, exc)


def _named_cluster(operator, scene, name):
    """The cluster `name` (default: the active one), or None with an error reported."""
    cluster = model.find_cluster(scene, name) if name else model.active_cluster(scene)
    if cluster is None:
        operator.report({"ERROR"}, f"There is no cluster named '{name}'" if name else "There is no cluster")
    return cluster


class _HasScene:
    """Poll: there is a scene to hold clusters."""

    @classmethod
    def poll(cls, context):
        if context.scene is None:
            cls.poll_message_set("No scene")
            return False
        return True


class _ObjectMode:
    """Poll: Object Mode, where importers add objects."""

    @classmethod
    def poll(cls, context):
        if context.scene is None or context.mode != "OBJECT":
            cls.poll_message_set("Switch to Object Mode to import")
            return False
        return True


class _ActiveCluster:
    """Poll: the scene has an active cluster (and, with `needs_example`, an active example that exists)."""

    needs_example = False

    @classmethod
    def poll(cls, context):
        scene = context.scene
        cluster = model.active_cluster(scene) if scene is not None else None
        if cluster is None:
            cls.poll_message_set("No cluster: add one in the DemoBlend tab's Clusters panel")
            return False
        if cls.needs_example:
            example = model.active_example(cluster)
            if example is None:
                cls.poll_message_set(f"Cluster '{cluster.name}' has no examples")
                return False
            if model.example_action(example) is None:
                cls.poll_message_set("The active example is missing (its Action was deleted): remove it")
                return False
        return True


# ---------------------------------------------------------------------------------------
# Clusters
# ---------------------------------------------------------------------------------------


class DEMOBLEND_OT_cluster_add(_HasScene, bpy.types.Operator):
    """Add a cluster of example motions for one gesture on the character"""

    bl_idname = "demoblend.cluster_add"
    bl_label = "Add Cluster"
    bl_options = {"REGISTER", "UNDO"}

    name: bpy.props.StringProperty(name="Name", description="Name of the new cluster (empty: after the gesture)")
    gesture: bpy.props.EnumProperty(name="Gesture", items=GESTURE_ITEMS, default="POINTING")

    def execute(self, context):
        scene = context.scene
        armature = bone_map.target_armature(context)
        name = self.name or model.unique_name(scene, self.gesture.title())
        cluster, failed = _run(self, model.add_cluster, scene, name, self.gesture, armature)
        if failed:
            return failed
        where = f" on '{armature.name}'" if armature else " (no armature yet)"
        self.report({"INFO"}, f"Added cluster '{cluster.name}'{where}")
        return {"FINISHED"}


class DEMOBLEND_OT_cluster_remove(_ActiveCluster, bpy.types.Operator):
    """Remove a cluster (its example Actions stay in the file)"""

    bl_idname = "demoblend.cluster_remove"
    bl_label = "Remove Cluster"
    bl_options = {"REGISTER", "UNDO"}

    cluster: bpy.props.StringProperty(name="Cluster", description="Cluster to remove (empty: the active one)")

    def execute(self, context):
        cluster = _named_cluster(self, context.scene, self.cluster)
        if cluster is None:
            return {"CANCELLED"}
        name = cluster.name
        _result, failed = _run(self, model.remove_cluster, context.scene, cluster)
        if failed:
            return failed
        self.report({"INFO"}, f"Removed cluster '{name}'")
        return {"FINISHED"}


class DEMOBLEND_OT_cluster_rename(_ActiveCluster, bpy.types.Operator):
    """Rename the active cluster (names are unique in a scene)"""

    bl_idname = "demoblend.cluster_rename"
    bl_label = "Rename Cluster"
    bl_options = {"REGISTER", "UNDO"}

    name: bpy.props.StringProperty(name="New Name")

    def invoke(self, context, _event):
        self.name = model.active_cluster(context.scene).name
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        cluster = model.active_cluster(context.scene)
        old = cluster.name
        new, failed = _run(self, model.rename_cluster, context.scene, cluster, self.name)
        if failed:
            return failed
        self.report({"INFO"}, f"Renamed cluster '{old}' to '{new}'")
        return {"FINISHED"}


class DEMOBLEND_OT_cluster_activate(bpy.types.Operator):
    """Make a cluster the active one: the modeling tools act on it and show its active example"""

    bl_idname = "demoblend.cluster_activate"
    bl_label = "Make Cluster Active"
    bl_options = {"REGISTER", "UNDO"}

    cluster: bpy.props.StringProperty(name="Cluster", description="Name of the cluster to make active")

    @classmethod
    def poll(cls, context):
        if context.scene is None or not context.scene.demoblend.clusters:
            cls.poll_message_set("No cluster to make active")
            return False
        return True

    def execute(self, context):
        cluster = model.find_cluster(context.scene, self.cluster)
        if cluster is None:
            self.report({"ERROR"}, f"There is no cluster named '{self.cluster}'")
            return {"CANCELLED"}
        model.set_active_cluster(context.scene, cluster)
        self.report({"INFO"}, f"Cluster '{cluster.name}' is active")
        return {"FINISHED"}


class DEMOBLEND_OT_cluster_duplicate(_ActiveCluster, bpy.types.Operator):
    """Duplicate the active cluster: same settings and example Actions, a new name"""

    bl_idname = "demoblend.cluster_duplicate"
    bl_label = "Duplicate Cluster"
    bl_options = {"REGISTER", "UNDO"}

    name: bpy.props.StringProperty(name="Name", description="Name of the copy (empty: the name with a number)")

    def execute(self, context):
        source = model.active_cluster(context.scene)
        copy, failed = _run(self, model.duplicate_cluster, context.scene, source, self.name)
        if failed:
            return failed
        self.report({"INFO"}, f"Duplicated '{source.name}' as '{copy.name}' ({len(copy.examples)} examples)")
        return {"FINISHED"}


class DEMOBLEND_OT_phase_set(_HasScene, bpy.types.Operator):
    """Switch between the modeling phase (examples) and the training phase (bakes)"""

    bl_idname = "demoblend.phase_set"
    bl_label = "Switch Phase"
    bl_options = {"REGISTER", "UNDO"}

    phase: bpy.props.EnumProperty(
        name="Phase", items=PHASE_ITEMS + (("TOGGLE", "Toggle", "The other phase", 2),), default="TOGGLE")

    def execute(self, context):
        settings = context.scene.demoblend
        if self.phase == "TOGGLE":
            settings.phase = "TRAINING" if settings.phase == "MODELING" else "MODELING"
        else:
            settings.phase = self.phase
        self.report({"INFO"}, f"{settings.phase.title()} phase")
        return {"FINISHED"}


# ---------------------------------------------------------------------------------------
# Examples
# ---------------------------------------------------------------------------------------


class DEMOBLEND_OT_example_add(_ActiveCluster, bpy.types.Operator):
    """Add the armature's current Action as an example of the active cluster"""

    bl_idname = "demoblend.example_add"
    bl_label = "Add Example"
    bl_options = {"REGISTER", "UNDO"}

    action: bpy.props.StringProperty(
        name="Action", description="Action to add (empty: the current Action of the cluster's armature, "
                                   "else of the active armature)")

    def execute(self, context):
        cluster = model.active_cluster(context.scene)
        armature = cluster.armature or bone_map.target_armature(context)
        if self.action:
            action = bpy.data.actions.get(self.action)
            if action is None:
                self.report({"ERROR"}, f"There is no Action named '{self.action}'")
                return {"CANCELLED"}
        else:
            action = armature.animation_data.action if armature and armature.animation_data else None
            if action is None:
                self.report({"ERROR"}, "The armature has no current Action to add")
                return {"CANCELLED"}
        _example, failed = _run(self, model.add_example, cluster, action, armature=armature)
        if failed:
            return failed
        self.report({"INFO"}, f"'{action.name}' is example {len(cluster.examples)} of '{cluster.name}'")
        return {"FINISHED"}


class DEMOBLEND_OT_example_remove(_ActiveCluster, bpy.types.Operator):
    """Remove the active example from its cluster (its Action is kept unless asked)"""

    bl_idname = "demoblend.example_remove"
    bl_label = "Remove Example"
    bl_options = {"REGISTER", "UNDO"}

    delete_action: bpy.props.BoolProperty(
        name="Delete Action", description="Also delete the Action, unless another cluster uses it", default=False)

    @classmethod
    def poll(cls, context):
        if not super().poll(context):
            return False
        if model.active_example(model.active_cluster(context.scene)) is None:
            cls.poll_message_set("The active cluster has no examples")
            return False
        return True

    def execute(self, context):
        cluster = model.active_cluster(context.scene)
        example = model.active_example(cluster)
        example_had_action = model.example_action(example) is not None
        label = f"'{example.action.name}'" if example_had_action else "a missing example"
        deleted, failed = _run(self, model.remove_example, cluster, cluster.active_example_index,
                               delete_action=self.delete_action)
        if failed:
            return failed
        if deleted:
            outcome = " and deleted it"
        elif example_had_action:
            outcome = " (Action kept: another cluster uses it)" if self.delete_action else " (Action kept)"
        else:
            outcome = ""
        self.report({"INFO"}, f"Removed {label} from '{cluster.name}'{outcome}")
        return {"FINISHED"}


class DEMOBLEND_OT_examples_remove_missing(_ActiveCluster, bpy.types.Operator):
    """Drop the examples of the active cluster whose Action was deleted or is missing"""

    bl_idname = "demoblend.examples_remove_missing"
    bl_label = "Remove Missing Examples"
    bl_options = {"REGISTER", "UNDO"}

    def execute(self, context):
        cluster = model.active_cluster(context.scene)
        count = model.remove_missing_examples(cluster)
        self.report({"INFO"}, f"Removed {count} missing examples from '{cluster.name}'")
        return {"FINISHED"}


class DEMOBLEND_OT_example_step(_ActiveCluster, bpy.types.Operator):
    """Make the next or previous example of the active cluster active (wraps around)"""

    bl_idname = "demoblend.example_step"
    bl_label = "Next / Previous Example"
    bl_options = {"REGISTER", "UNDO"}

    direction: bpy.props.EnumProperty(
        name="Direction", items=(("NEXT", "Next", "The following example"),
                                 ("PREVIOUS", "Previous", "The preceding example")), default="NEXT")

    def execute(self, context):
        cluster = model.active_cluster(context.scene)
        example, failed = _run(self, model.step_example, cluster, 1 if self.direction == "NEXT" else -1)
        if failed:
            return failed
        name = example.action.name if example.action is not None else "missing"
        self.report({"INFO"}, f"Example {cluster.active_example_index + 1}/{len(cluster.examples)}: {name}")
        return {"FINISHED"}


class DEMOBLEND_OT_param_mark(_ActiveCluster, bpy.types.Operator):
    """Mark the parameterization frame of the active example at the current frame"""

    bl_idname = "demoblend.param_mark"
    bl_label = "Mark Parameterization Frame"
    bl_options = {"REGISTER", "UNDO"}
    needs_example = True

    frame: bpy.props.IntProperty(name="Frame", description="Frame to mark (unset: the current frame)")

    def execute(self, context):
        scene = context.scene
        cluster = model.active_cluster(scene)
        frame = self.frame if self.properties.is_property_set("frame") else scene.frame_current
        marked, failed = _run(self, model.mark_param, cluster, frame)
        if failed:
            return failed
        self.report({"INFO"}, f"'{model.active_action(scene).name}' is marked at frame {marked}")
        return {"FINISHED"}


class DEMOBLEND_OT_param_nudge(_ActiveCluster, bpy.types.Operator):
    """Move the active example's parameterization frame one frame back or forward"""

    bl_idname = "demoblend.param_nudge"
    bl_label = "Nudge Parameterization Frame"
    bl_options = {"REGISTER", "UNDO"}
    needs_example = True

    frames: bpy.props.IntProperty(name="Frames", description="Frames to move the mark by (negative: back)",
                                  default=1)

    def execute(self, context):
        scene = context.scene
        marked, failed = _run(self, model.nudge_param, model.active_cluster(scene), self.frames)
        if failed:
            return failed
        self.report({"INFO"}, f"'{model.active_action(scene).name}' is marked at frame {marked}")
        return {"FINISHED"}


class DEMOBLEND_OT_trim_set(_ActiveCluster, bpy.types.Operator):
    """Set the start or end of the active example's trim at the current frame"""

    bl_idname = "demoblend.trim_set"
    bl_label = "Set Trim"
    bl_options = {"REGISTER", "UNDO"}
    needs_example = True

    side: bpy.props.EnumProperty(name="Side", items=(("START", "Start", "The first frame of the example"),
                                                     ("END", "End", "The last frame of the example")),
                                 default="START")
    frame: bpy.props.IntProperty(name="Frame", description="Frame of the trim's side (unset: the current frame)")

    def execute(self, context):
        scene = context.scene
        frame = self.frame if self.properties.is_property_set("frame") else scene.frame_current
        bounds = {"start": frame} if self.side == "START" else {"end": frame}
        trimmed, failed = _run(self, model.set_trim, model.active_cluster(scene), **bounds)
        if failed:
            return failed
        self.report({"INFO"}, f"'{model.active_action(scene).name}' is trimmed to {trimmed[0]}-{trimmed[1]}")
        return {"FINISHED"}


class DEMOBLEND_OT_example_play(_ActiveCluster, bpy.types.Operator):
    """Replay the active example on its armature, looping its trimmed range (Esc stops)"""

    bl_idname = "demoblend.example_play"
    bl_label = "Replay Example"
    bl_options = {"REGISTER"}
    needs_example = True

    _timer = None
    _saved = None
    _action = None

    def _start(self, context):
        """(action, start, end) of the shown active example, or None with an error reported."""
        scene = context.scene
        cluster = model.active_cluster(scene)
        action = display.show_active_example(scene)
        if cluster.armature is None or action is None:
            self.report({"ERROR"}, f"Cluster '{cluster.name}' has no armature to replay on")
            return None
        problem = model.action_problem(action, cluster.armature)
        if problem:
            self.report({"ERROR"}, problem)
            return None
        start, end = actions.trim(action)
        return action, start, end

    def execute(self, context):
        # Scripts and background mode: one bounded pass over the trim, then back to where it was.
        started = self._start(context)
        if started is None:
            return {"CANCELLED"}
        action, start, end = started
        scene = context.scene
        frame_before = scene.frame_current
        for frame in range(start, end + 1):
            scene.frame_set(frame)
        scene.frame_set(frame_before)
        self.report({"INFO"}, f"Replayed '{action.name}', frames {start}-{end}")
        return {"FINISHED"}

    def invoke(self, context, _event):
        if bpy.app.background or context.screen is None:
            return self.execute(context)
        started = self._start(context)
        if started is None:
            return {"CANCELLED"}
        self._action, start, end = started
        scene = context.scene
        self._saved = (scene.use_preview_range, scene.frame_preview_start, scene.frame_preview_end)
        scene.use_preview_range = True
        scene.frame_preview_start, scene.frame_preview_end = start, end  # Blender loops the preview range
        scene.frame_set(start)
        if not context.screen.is_animation_playing:
            bpy.ops.screen.animation_play()
        self._timer = context.window_manager.event_timer_add(0.2, window=context.window)
        context.window_manager.modal_handler_add(self)
        self.report({"INFO"}, f"Replaying '{self._action.name}' (Esc stops)")
        return {"RUNNING_MODAL"}

    def modal(self, context, event):
        if event.type == "ESC":
            self._finish(context)
            return {"CANCELLED"}
        if event.type == "TIMER" and (context.screen is None or not context.screen.is_animation_playing
                                      or model.active_action(context.scene) != self._action):
            self._finish(context)
            return {"FINISHED"}
        return {"PASS_THROUGH"}

    def cancel(self, context):
        self._finish(context)

    def _finish(self, context):
        if self._timer is not None:
            context.window_manager.event_timer_remove(self._timer)
            self._timer = None
        if context.screen is not None and context.screen.is_animation_playing:
            bpy.ops.screen.animation_cancel(restore_frame=False)
        if self._saved is not None:
            scene = context.scene
            scene.use_preview_range, scene.frame_preview_start, scene.frame_preview_end = self._saved
            self._saved = None


# ---------------------------------------------------------------------------------------
# Files: BVH examples, cluster libraries
# ---------------------------------------------------------------------------------------


class DEMOBLEND_OT_examples_import_bvh(ImportHelper, _ObjectMode, bpy.types.Operator):
    """Import BVH motions (Blender's BVH importer) as examples of a cluster on their own armature"""

    bl_idname = "demoblend.examples_import_bvh"
    bl_label = "Import BVH Examples"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".bvh"
    filter_glob: bpy.props.StringProperty(default="*.bvh", options={"HIDDEN"})
    files: bpy.props.CollectionProperty(type=bpy.types.OperatorFileListElement, options={"HIDDEN", "SKIP_SAVE"})
    directory: bpy.props.StringProperty(subtype="DIR_PATH", options={"HIDDEN", "SKIP_SAVE"})
    cluster: bpy.props.StringProperty(
        name="Cluster", description="Cluster to fill; made if it does not exist (empty: the active one, "
                                    "else a new one named after the first file)")
    gesture: bpy.props.EnumProperty(name="Gesture", description="Gesture of a new cluster",
                                    items=GESTURE_ITEMS, default="POINTING")
    global_scale: bpy.props.FloatProperty(
        name="Scale", description="Scale of the BVH units to metres (0.01 for centimetres)", default=1.0,
        min=1e-4, max=1e4)

    def _paths(self):
        if self.files and self.directory:
            return [os.path.join(self.directory, f.name) for f in self.files if f.name]
        return [self.filepath] if self.filepath else []

    def execute(self, context):
        scene = context.scene
        paths = self._paths()
        if not paths:
            self.report({"ERROR"}, "No BVH files chosen")
            return {"CANCELLED"}
        cluster = model.find_cluster(scene, self.cluster) if self.cluster else model.active_cluster(scene)
        created, active_before = None, scene.demoblend.active_cluster_index
        if cluster is None:
            name = self.cluster or model.unique_name(scene, os.path.splitext(os.path.basename(paths[0]))[0])
            created, failed = _run(self, model.add_cluster, scene, name, self.gesture)
            if failed:
                return failed
            cluster = created
        imported, failed = _run(self, bvh_import.import_bvh_examples, context, cluster, paths,
                                global_scale=self.global_scale)
        if failed:
            if created is not None:
                model.remove_cluster(scene, created)
                scene.demoblend.active_cluster_index = active_before
            return failed
        display.show_active_example(scene, cluster)
        self.report({"INFO"}, f"Imported {len(imported)} examples into '{cluster.name}' on '{cluster.armature.name}'")
        return {"FINISHED"}


class DEMOBLEND_OT_cluster_export_library(ExportHelper, _ActiveCluster, bpy.types.Operator):
    """Export the active cluster to a library .blend: its Actions as assets in a catalog named after it"""

    bl_idname = "demoblend.cluster_export_library"
    bl_label = "Export Cluster Library"
    bl_options = {"REGISTER"}

    filename_ext = ".blend"
    filter_glob: bpy.props.StringProperty(default="*.blend", options={"HIDDEN"})
    cluster: bpy.props.StringProperty(name="Cluster", description="Cluster to export (empty: the active one)")

    def invoke(self, context, _event):
        name = self.cluster or model.active_cluster(context.scene).name
        folder = os.path.dirname(bpy.data.filepath) if bpy.data.filepath else os.path.expanduser("~")
        self.filepath = os.path.join(folder, bpy.path.clean_name(library.catalog_path(name)) + self.filename_ext)
        context.window_manager.fileselect_add(self)
        return {"RUNNING_MODAL"}

    def execute(self, context):
        cluster = _named_cluster(self, context.scene, self.cluster)
        if cluster is None:
            return {"CANCELLED"}
        result, failed = _run(self, library.export_cluster, cluster, self.filepath)
        if failed:
            return failed
        _catalog, written = result
        self.report({"INFO"}, f"Exported {len(written)} examples of '{cluster.name}' to {self.filepath} "
                              f"(catalog '{library.catalog_path(cluster.name)}')")
        return {"FINISHED"}


class DEMOBLEND_OT_cluster_import_library(ImportHelper, _ObjectMode, bpy.types.Operator):
    """Import clusters (examples, armature, settings) from a DemoBlend cluster library .blend"""

    bl_idname = "demoblend.cluster_import_library"
    bl_label = "Import Cluster Library"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".blend"
    filter_glob: bpy.props.StringProperty(default="*.blend", options={"HIDDEN"})
    cluster: bpy.props.StringProperty(name="Cluster", description="Cluster to import (empty: every one)")

    def execute(self, context):
        imported, failed = _run(self, library.import_clusters, context.scene, self.filepath, self.cluster)
        if failed:
            return failed
        self.report({"INFO"}, "Imported " + ", ".join(f"'{c.name}' ({len(c.examples)} examples)" for c in imported))
        return {"FINISHED"}


classes = (
    DEMOBLEND_OT_cluster_add, DEMOBLEND_OT_cluster_remove, DEMOBLEND_OT_cluster_rename,
    DEMOBLEND_OT_cluster_activate, DEMOBLEND_OT_cluster_duplicate, DEMOBLEND_OT_phase_set,
    DEMOBLEND_OT_example_add, DEMOBLEND_OT_example_remove, DEMOBLEND_OT_examples_remove_missing,
    DEMOBLEND_OT_example_step, DEMOBLEND_OT_param_mark, DEMOBLEND_OT_param_nudge, DEMOBLEND_OT_trim_set,
    DEMOBLEND_OT_example_play, DEMOBLEND_OT_examples_import_bvh, DEMOBLEND_OT_cluster_export_library,
    DEMOBLEND_OT_cluster_import_library,
)
register, unregister = bpy.utils.register_classes_factory(classes)
