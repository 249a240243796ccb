"""The "DemoBlend" sidebar tab: the character, devices and clusters at a glance."""

import bpy

from ..demoblend_addon import capture, version


class DEMOBLEND_PT_main(bpy.types.Panel):
    bl_idname = "DEMOBLEND_PT_main"
    bl_label = "DemoBlend"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "DemoBlend"

    def draw_header(self, _context):
        self.layout.label(text=version.version_string())

    def draw(self, context):
        layout = self.layout
        settings = context.scene.demoblend
        layout.prop(settings, "armature")
        if settings.armature is None:
            layout.operator("demoblend.sample_rig_add", text="Add Sample Humanoid", icon="OUTLINER_OB_ARMATURE")
        else:
            layout.label(text=f"{len(settings.armature.data.bones)} bones", icon="BONE_DATA")

        box = layout.box()
        box.label(text="Takes and clusters", icon="ACTION")
        recorded = capture.recorded_take_count()  # cached: recounted when the Actions change
        box.label(text=f"{recorded} recorded takes" if recorded else "No takes recorded yet")
        box.label(text=f"Clusters: {len(settings.clusters)}" if settings.clusters else "No clusters yet")


classes = (DEMOBLEND_PT_main,)
register, unregister = bpy.utils.register_classes_factory(classes)
