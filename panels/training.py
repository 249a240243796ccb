"""The "Training & Bake" panel of the DemoBlend tab: bake, follow, coverage, batch bake, export.

Draws only: the coverage statistics come from `Scene.demoblend_training.coverage_stats`,
written once by `demoblend.coverage`.
"""

import bpy


def _active_cluster_name(scene):
    settings = getattr(scene, "demoblend", None)
    clusters = getattr(settings, "clusters", None)
    if not clusters:
        return None
    index = settings.active_cluster_index
    return clusters[index].name if 0 <= index < len(clusters) else None


class DEMOBLEND_PT_training(bpy.types.Panel):
    bl_idname = "DEMOBLEND_PT_training"
    bl_label = "Training & Bake"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "DemoBlend"
    bl_parent_id = "DEMOBLEND_PT_main"
    bl_order = 40

    def draw(self, context):
        layout = self.layout
        scene = context.scene
        settings = scene.demoblend_training
        cluster = _active_cluster_name(scene)
        if cluster is None:
            layout.label(text="No cluster yet: build one in Modeling", icon="INFO")
            return
        layout.label(text=f"Cluster: {cluster}", icon="ARMATURE_DATA")
        layout.prop(settings, "target")

        box = layout.box()
        box.label(text="Bake", icon="ACTION")
        box.prop(settings, "push_nla")
        op = box.operator("demoblend.bake", icon="REC")
        op.push_nla = settings.push_nla
        if settings.last_report:
            box.label(text=settings.last_report)

        box = layout.box()
        box.label(text="Follow", icon="TRACKER")
        box.prop(settings, "follow_mode", expand=True)
        box.prop(settings, "environment")
        op = box.operator("demoblend.follow", icon="PLAY")
        op.mode = settings.follow_mode

        box = layout.box()
        box.label(text="Coverage", icon="SPHERE")
        box.prop(settings, "coverage_shape", expand=True)
        col = box.column(align=True)
        if settings.coverage_shape == "SPHERE":
            col.prop(settings, "coverage_count")
            col.prop(settings, "coverage_radius")
            col.prop(settings, "coverage_cap_angle")
        else:
            col.prop(settings, "coverage_radius", text="Half Size")
            col.prop(settings, "coverage_box_resolution")
        op = box.operator("demoblend.coverage", icon="SHADING_RENDERED")
        op.shape = settings.coverage_shape
        op.count = settings.coverage_count
        op.radius = settings.coverage_radius
        op.cap_angle = settings.coverage_cap_angle
        op.per_side = settings.coverage_box_resolution
        if len(settings.coverage_stats):
            grid = box.grid_flow(row_major=True, columns=5, align=True)
            for text in ("Method", "Mean", "Median", "Max", "< 1 cm"):
                grid.label(text=text)
            for item in settings.coverage_stats:
                grid.label(text=item.method)
                grid.label(text=f"{item.mean_mm:.2f}")
                grid.label(text=f"{item.median_mm:.2f}")
                grid.label(text=f"{item.max_mm:.2f}")
                grid.label(text=f"{item.share_under_1cm * 100:.0f}%")
            box.label(text=f"mm, {settings.coverage_stats[0].count} targets of '{settings.coverage_cluster}'")
            box.operator("demoblend.coverage_jump_worst", icon="VIEWZOOM")

        box = layout.box()
        box.label(text="Batch Bake", icon="OUTLINER_COLLECTION")
        box.prop(settings, "targets")
        op = box.operator("demoblend.bake_batch", icon="RENDER_ANIMATION")
        op.push_nla = settings.push_nla

        box = layout.box()
        box.label(text="Export", icon="EXPORT")
        box.prop(settings, "export_directory")
        op = box.operator("demoblend.export_gestures", icon="EXPORT")
        op.directory = settings.export_directory


classes = (DEMOBLEND_PT_training,)
register, unregister = bpy.utils.register_classes_factory(classes)
