"""Builds the sample humanoid armature (the bone table of `humanoid.py`) in a Blender scene,
with a simple body to look at: one low-poly capsule per bone, skinned to it."""

import math

import bmesh
import bpy
from mathutils import Matrix

from . import humanoid

SAMPLE_RIG_NAME = "DemoBlend Humanoid"
#: capsule radius (m) of each bone, by the bone's name without its side; fingers are thinner
_BODY_RADII = {
    "hips": 0.13, "spine_01": 0.12, "spine_02": 0.125, "spine_03": 0.13, "neck": 0.045, "head": 0.095,
    "clavicle": 0.04, "upper_arm": 0.045, "forearm": 0.038, "hand": 0.03,
    "thigh": 0.075, "shin": 0.05, "foot": 0.04, "toe": 0.03,
}
_FINGER_RADIUS = 0.008
_SEGMENTS = 10


def build_sample_rig(context, name=SAMPLE_RIG_NAME, location=(0.0, 0.0, 0.0), body=True):
    """Add the sample rig to the active collection and return its object (in Object mode).

    Reproducible: the same table gives the same bones, rolls and hierarchy every time. With
    `body`, a mesh '<name> Body' is parented to it with an Armature modifier, each capsule
    weighted fully to its bone, so renders and the viewport show a character.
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
    if body:
        build_body(context, obj)
    return obj


def _radius(bone_name):
    base = bone_name.rsplit(".", 1)[0] if bone_name.endswith((".L", ".R")) else bone_name
    return _BODY_RADII.get(base, _FINGER_RADIUS)


def build_body(context, armature_object):
    """A low-poly body for an armature: a closed capsule around each bone, its vertices in
    the bone's vertex group (weight 1), parented with an Armature modifier; returns it."""
    mesh = bpy.data.meshes.new(f"{armature_object.name} Body")
    bm = bmesh.new()
    groups = []
    for index, bone in enumerate(armature_object.data.bones):
        radius = _radius(bone.name)
        # a cylinder along the bone (Blender's cone is along Z; the bone is along its Y)
        placement = (bone.matrix_local @ Matrix.Translation((0.0, bone.length / 2.0, 0.0))
                     @ Matrix.Rotation(math.radians(-90.0), 4, "X"))
        before = len(bm.verts)
        bmesh.ops.create_cone(bm, cap_ends=True, cap_tris=False, segments=_SEGMENTS, radius1=radius,
                              radius2=radius * 0.85, depth=max(bone.length, 2.0 * radius), matrix=placement)
        groups.append((bone.name, range(before, len(bm.verts))))
    bm.to_mesh(mesh)
    bm.free()
    for polygon in mesh.polygons:
        polygon.use_smooth = True
    body = bpy.data.objects.new(mesh.name, mesh)
    context.collection.objects.link(body)
    body.parent = armature_object
    for bone_name, vertices in groups:
        group = body.vertex_groups.new(name=bone_name)
        group.add(list(vertices), 1.0, "REPLACE")
    modifier = body.modifiers.new("Armature", "ARMATURE")
    modifier.object = armature_object
    return body
