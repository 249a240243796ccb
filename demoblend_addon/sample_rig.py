"""Builds the sample humanoid armature (the bone table of `humanoid.py`) in a Blender scene."""

import bpy

from . import humanoid

SAMPLE_RIG_NAME = "DemoBlend Humanoid"


def build_sample_rig(context, name=SAMPLE_RIG_NAME, location=(0.0, 0.0, 0.0)):
    """Add the sample rig to the active collection and return its object (in Object mode).

    Reproducible: the same table gives the same bones, rolls and hierarchy every time.
    """
    armature = bpy.data.armatures.new(name)
    armature.display_type = "OCTAHEDRAL"
    obj = bpy.data.objects.new(name, armature)
    obj.location = location
    obj.show_in_front = True
    context.collection.objects.link(obj)
    view_layer = context.view_layer
    previous_active = view_layer.objects.active
    previous_mode = previous_active.mode if previous_active else "OBJECT"
    if previous_mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    view_layer.objects.active = obj
    bpy.ops.object.mode_set(mode="EDIT")
    edit_bones = armature.edit_bones
    for bone_name, parent, head, tail, roll in humanoid.bones():
        bone = edit_bones.new(bone_name)
        bone.head = head
        bone.tail = tail
        bone.roll = roll
        if parent is not None:
            bone.parent = edit_bones[parent]
            bone.use_connect = bone_name in humanoid.CONNECTED
        bone.use_deform = True
    bpy.ops.object.mode_set(mode="OBJECT")
    for pose_bone in obj.pose.bones:
        pose_bone.rotation_mode = "QUATERNION"
    return obj
