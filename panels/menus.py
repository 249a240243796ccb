"""Menu entries: Add > Armature > DemoBlend Sample Humanoid."""

import bpy


def _draw_armature_add(self, _context):
    self.layout.operator("demoblend.sample_rig_add", icon="OUTLINER_OB_ARMATURE")


def register():
    bpy.types.VIEW3D_MT_armature_add.append(_draw_armature_add)


def unregister():
    bpy.types.VIEW3D_MT_armature_add.remove(_draw_armature_add)
