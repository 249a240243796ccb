"""Operators about the character rig."""

import bpy

from ..demoblend_addon.errors import report_exception
from ..demoblend_addon.sample_rig import SAMPLE_RIG_NAME, build_sample_rig


class DEMOBLEND_OT_sample_rig_add(bpy.types.Operator):
    """Add DemoBlend's sample humanoid armature (1.75 m, T-pose, facing -Y) at the 3D cursor"""

    bl_idname = "demoblend.sample_rig_add"
    bl_label = "DemoBlend Sample Humanoid"
    bl_options = {"REGISTER", "UNDO"}

    name: bpy.props.StringProperty(name="Name", default=SAMPLE_RIG_NAME)
    body: bpy.props.BoolProperty(
        name="With Body",
        description="Add a simple body mesh skinned to the bones, so the viewport and renders show a character",
        default=True,
    )
    set_character: bpy.props.BoolProperty(
        name="Use as Character",
        description="Make the new rig the scene's DemoBlend character",
        default=True,
    )

    @classmethod
    def poll(cls, context):
        if context.mode != "OBJECT":
            cls.poll_message_set("Switch to Object Mode to add a rig")
            return False
        if context.collection is None:
            cls.poll_message_set("No active collection to add the rig to")
            return False
        return True

    def execute(self, context):
        try:
            obj = build_sample_rig(context, name=self.name, location=tuple(context.scene.cursor.location),
                                   body=self.body)
        except Exception as exc:  # noqa: BLE001 - report_exception tells domain errors from bugs
            return report_exception(self, exc)
        for other in context.selected_objects:
            other.select_set(False)
        obj.select_set(True)
        context.view_layer.objects.active = obj
        if self.set_character:
            context.scene.demoblend.armature = obj
        self.report({"INFO"}, f"Added '{obj.name}' with {len(obj.data.bones)} bones")
        return {"FINISHED"}


classes = (DEMOBLEND_OT_sample_rig_add,)
register, unregister = bpy.utils.register_classes_factory(classes)
