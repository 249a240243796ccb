"""Operators for the character's bone map: detect it from a known rig naming, clear it, edit the spine chain."""

import bpy

from ..demoblend_addon import bone_map, rig_profiles
from ..demoblend_addon.errors import report_exception
from .poll import character


# Static items (not a callback): Blender keeps the strings alive and the default can be named.
_PROFILE_ITEMS = [("AUTO", "Automatic", "Use the profile whose naming matches the bones best")] + [
    (p.name, p.label, f"Map the bones as a {p.label} rig") for p in rig_profiles.PROFILES.values()
]


class DEMOBLEND_OT_bone_map_detect(bpy.types.Operator):
    """Detect which bones play the roles (spine, head, arms, fingers) of the character or active armature"""

    bl_idname = "demoblend.bone_map_detect"
    bl_label = "Detect Bone Map"
    bl_options = {"REGISTER", "UNDO"}

    profile: bpy.props.EnumProperty(
        name="Profile",
        description="The rig naming to map by",
        items=_PROFILE_ITEMS,
        default="AUTO",
    )

    @classmethod
    def poll(cls, context):
        return character(cls, context) is not None

    def execute(self, context):
        obj = bone_map.target_armature(context)
        try:
            detection = bone_map.detect_and_store(obj, None if self.profile == "AUTO" else self.profile)
        except Exception as exc:  # noqa: BLE001 - report_exception tells domain errors from bugs
            return report_exception(self, exc)
        stored = obj.data.demoblend_bone_map
        pose = stored.bl_rna.properties["rest_pose"].enum_items[stored.rest_pose].name
        drive, drive_text = bone_map.how_it_streams(obj)
        if detection.profile == rig_profiles.CUSTOM:
            self.report({"WARNING"}, f"'{obj.name}': no known rig naming matches its bones; "
                                     f"assign the {len(rig_profiles.ROLES)} roles by hand in the Rig panel")
        elif detection.missing_roles:
            self.report({"WARNING"}, f"'{obj.name}' ({detection.label}, {pose}): missing roles: "
                                     f"{rig_profiles.describe_missing(detection.missing_roles)}")
        elif drive == "CONSTRAINED":  # the names match, but streaming onto these bones would not show
            self.report({"WARNING"}, f"'{obj.name}' ({detection.label}, {pose}): every role's bone found, "
                                     "but not drivable as they are")
        else:
            self.report({"INFO"}, f"'{obj.name}' ({detection.label}, {pose}): all "
                                  f"{len(rig_profiles.ROLES)} roles found")
        if drive_text:
            self.report({"WARNING"} if drive == "CONSTRAINED" else {"INFO"}, drive_text)
        elif detection.note:
            self.report({"INFO"}, detection.note)
        return {"FINISHED"}


class DEMOBLEND_OT_bone_map_clear(bpy.types.Operator):
    """Remove the bone map from the character (or the active armature)"""

    bl_idname = "demoblend.bone_map_clear"
    bl_label = "Clear Bone Map"
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return character(cls, context, need_map=True) is not None

    def execute(self, context):
        obj = bone_map.target_armature(context)
        bone_map.clear(obj)
        self.report({"INFO"}, f"Cleared the bone map of '{obj.name}'")
        return {"FINISHED"}


class DEMOBLEND_OT_bone_map_spine_edit(bpy.types.Operator):
    """Add a spine bone to the chain after the selected spine entry, or remove the selected one"""

    bl_idname = "demoblend.bone_map_spine_edit"
    bl_label = "Edit Spine Chain"
    bl_options = {"REGISTER", "UNDO"}

    action: bpy.props.EnumProperty(
        name="Action",
        items=(("ADD", "Add", "Add an empty spine entry after the selected one (or after the last)"),
               ("REMOVE", "Remove", "Remove the selected spine entry (the last one is emptied instead)")),
        default="ADD",
    )

    @classmethod
    def description(cls, _context, properties):
        return ("Add a spine bone to the chain, after the selected spine entry" if properties.action == "ADD"
                else "Remove the selected spine bone from the chain")

    @classmethod
    def poll(cls, context):
        return character(cls, context, need_map=True) is not None

    def execute(self, context):
        obj = bone_map.target_armature(context)
        stored = obj.data.demoblend_bone_map
        edit = bone_map.add_spine_bone if self.action == "ADD" else bone_map.remove_spine_bone
        try:
            stored.active_role_index = edit(obj, stored.active_role_index)
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        return {"FINISHED"}


classes = (
    DEMOBLEND_OT_bone_map_detect,
    DEMOBLEND_OT_bone_map_clear,
    DEMOBLEND_OT_bone_map_spine_edit,
)
register, unregister = bpy.utils.register_classes_factory(classes)
