"""The modeling sub-panels of the DemoBlend tab: Clusters (list + settings) and Examples.

Drawing reads only what is stored: per example its Action's name, `param` marker, trim
and the scene's frame rate (O(1) each); the heavier checks (`model.cluster_problem`,
bones of an Action) run in operators, never per redraw.
"""

import bpy

from ..demoblend_addon import actions
from ..demoblend_addon.clusters import model


class _ModelingPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "DemoBlend"
    bl_parent_id = "DEMOBLEND_PT_main"


class DEMOBLEND_UL_clusters(bpy.types.UIList):
    """The Scene's clusters: name, gesture, example count (renamed by `cluster_rename`, which keeps names unique)."""

    def draw_item(self, _context, layout, _data, cluster, _icon, _active_data, _active_prop, _index=0, _flt=0):
        row = layout.row(align=True)
        row.label(text=cluster.name, icon="OUTLINER_COLLECTION")
        missing = model.missing_count(cluster)
        row.alert = missing > 0
        row.label(text=f"{cluster.gesture.title()} · {len(cluster.examples)}" + (f" ({missing} missing)" if missing
                                                                                 else ""))


class DEMOBLEND_UL_cluster_examples(bpy.types.UIList):
    """A cluster's examples: Action, parameterization frame, trim and duration; missing ones in red."""

    def draw_item(self, context, layout, _data, example, _icon, _active_data, _active_prop, _index=0, _flt=0):
        action = model.example_action(example)
        row = layout.row(align=True)
        if action is None:
            row.alert = True
            row.label(text="Missing Action (deleted or not found): remove it", icon="ERROR")
            return
        row.label(text=action.name, icon="ACTION")
        marked = actions.param_frame(action)
        start, end = actions.trim(action)
        fps = context.scene.render.fps / context.scene.render.fps_base
        sub = row.row(align=True)
        sub.alert = marked is None
        sub.label(text=f"param {marked}" if marked is not None else "unmarked")
        row.label(text=f"{start}-{end}  {(end - start) / fps:.2f} s")


class DEMOBLEND_PT_clusters(_ModelingPanel, bpy.types.Panel):
    bl_idname = "DEMOBLEND_PT_clusters"
    bl_label = "Clusters"
    bl_order = 20

    def draw(self, context):
        layout = self.layout
        settings = context.scene.demoblend
        layout.row().prop(settings, "phase", expand=True)
        row = layout.row()
        row.template_list("DEMOBLEND_UL_clusters", "", settings, "clusters", settings, "active_cluster_index", rows=3)
        col = row.column(align=True)
        col.operator("demoblend.cluster_add", text="", icon="ADD")
        col.operator("demoblend.cluster_remove", text="", icon="REMOVE")
        col.separator()
        col.operator("demoblend.cluster_duplicate", text="", icon="DUPLICATE")
        col.operator("demoblend.cluster_rename", text="", icon="GREASEPENCIL")
        row = layout.row(align=True)
        row.operator("demoblend.cluster_import_library", text="Import Library", icon="ASSET_MANAGER")
        row.operator("demoblend.cluster_export_library", text="Export Library", icon="EXPORT")
        cluster = model.active_cluster(context.scene)
        if cluster is None:
            return
        col = layout.column()
        col.use_property_split = True
        col.use_property_decorate = False
        col.prop(cluster, "armature")
        col.prop(cluster, "gesture")
        col.prop(cluster, "effector_role")
        col.prop(cluster, "k")
        col.prop(cluster, "sigma")
        col.prop(cluster, "optimizer")
        col.prop(cluster, "common_start")
        box = layout.box()
        box.label(text="Constraints", icon="CONSTRAINT")
        for constraint in cluster.constraints:
            sub = box.column(align=True)
            sub.use_property_split = True
            sub.use_property_decorate = False
            sub.prop(constraint, "kind")
            sub.prop(constraint, "role")
            sub.prop(constraint, "priority")
            if constraint.kind == "HEIGHT_RANGE":
                sub.prop(constraint, "height_low")
                sub.prop(constraint, "height_high")
            if constraint.kind in ("ROTATION", "POINTING"):
                sub.prop(constraint, "axis")


class DEMOBLEND_PT_cluster_examples(_ModelingPanel, bpy.types.Panel):
    bl_idname = "DEMOBLEND_PT_cluster_examples"
    bl_label = "Examples"
    bl_order = 21

    @classmethod
    def poll(cls, context):
        return context.scene is not None and model.active_cluster(context.scene) is not None

    def draw(self, context):
        layout = self.layout
        cluster = model.active_cluster(context.scene)
        row = layout.row()
        row.template_list("DEMOBLEND_UL_cluster_examples", "", cluster, "examples", cluster, "active_example_index",
                          rows=4)
        col = row.column(align=True)
        col.operator("demoblend.example_add", text="", icon="ADD")
        col.operator("demoblend.example_remove", text="", icon="REMOVE")
        col.separator()
        col.operator("demoblend.example_step", text="", icon="TRIA_UP").direction = "PREVIOUS"
        col.operator("demoblend.example_step", text="", icon="TRIA_DOWN").direction = "NEXT"
        if model.missing_count(cluster):
            layout.operator("demoblend.examples_remove_missing", icon="TRASH")
        layout.operator("demoblend.examples_import_bvh", text="Import BVH Examples", icon="IMPORT")
        if model.active_example(cluster) is None:
            return
        row = layout.row(align=True)
        row.scale_y = 1.3
        row.operator("demoblend.example_play", text="Replay", icon="PLAY")
        row.operator("demoblend.param_mark", text="Mark", icon="MARKER_HLT")
        row = layout.row(align=True)
        row.operator("demoblend.param_nudge", text="-1", icon="TRIA_LEFT").frames = -1
        row.operator("demoblend.param_nudge", text="+1", icon="TRIA_RIGHT").frames = 1
        row = layout.row(align=True)
        row.operator("demoblend.trim_set", text="Trim Start", icon="TRIA_LEFT_BAR").side = "START"
        row.operator("demoblend.trim_set", text="Trim End", icon="TRIA_RIGHT_BAR").side = "END"


classes = (DEMOBLEND_UL_clusters, DEMOBLEND_UL_cluster_examples, DEMOBLEND_PT_clusters,
           DEMOBLEND_PT_cluster_examples)
register, unregister = bpy.utils.register_classes_factory(classes)
