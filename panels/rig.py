"""The "Rig" sub-panel of the DemoBlend tab: the character's bone map, detected and editable."""

import bpy

from ..demoblend_addon import bone_map, rig_profiles


class DEMOBLEND_UL_bone_roles(bpy.types.UIList):
    """Roles of the bone map, each with the bone that plays it (red when missing)"""

    bl_idname = "DEMOBLEND_UL_bone_roles"

    def draw_item(self, _context, layout, _data, item, _icon, _active_data, _active_propname, _index=0):
        armature = item.id_data
        row = layout.row(align=True)
        row.alert = not item.bone or armature.bones.get(item.bone) is None
        split = row.split(factor=0.38, align=True)
        split.label(text=item.role)
        split.prop_search(item, "bone", armature, "bones", text="", icon="BONE_DATA")

    def filter_items(self, _context, data, propname):
        items = getattr(data, propname)
        # Filter on the role, not the (unused) item name the default filter reads; the
        # role order is the panel's order, so nothing is sorted.
        flags = bpy.types.UI_UL_list.filter_items_by_name(
            self.filter_name, self.bitflag_filter_item, items, "role", reverse=self.use_filter_invert)
        return flags, []


class DEMOBLEND_PT_rig(bpy.types.Panel):
    bl_idname = "DEMOBLEND_PT_rig"
    bl_label = "Rig"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "DemoBlend"
    bl_parent_id = "DEMOBLEND_PT_main"

    def draw(self, context):
        layout = self.layout
        obj = bone_map.target_armature(context)
        if obj is None:
            layout.label(text="No character armature", icon="INFO")
            return
        stored = obj.data.demoblend_bone_map
        has_map = bone_map.has_bone_map(obj)

        col = layout.column(align=True)
        if has_map:
            col.label(text=rig_profiles.profile_label(stored.profile), icon="ARMATURE_DATA")
            row = col.row(align=True)
            row.prop(stored, "rest_pose", text="")
            sub = row.row(align=True)
            sub.enabled = False  # measured, not a setting
            sub.prop(stored, "arm_angle", text="Arms")
        else:
            col.label(text=f"'{obj.name}' has no bone map", icon="ARMATURE_DATA")
        row = layout.row(align=True)
        row.operator("demoblend.bone_map_detect", text="Re-detect" if has_map else "Detect Bone Map",
                     icon="VIEWZOOM")
        if has_map:
            row.operator("demoblend.bone_map_clear", text="", icon="X")
        if not has_map:
            return

        row = layout.row()
        row.template_list("DEMOBLEND_UL_bone_roles", "", stored, "roles", stored, "active_role_index", rows=8)
        side = row.column(align=True)
        side.operator("demoblend.bone_map_spine_edit", text="", icon="ADD").action = "ADD"
        sub = side.column(align=True)
        index = stored.active_role_index
        sub.enabled = 0 <= index < len(stored.roles) and stored.roles[index].role == bone_map.SPINE
        sub.operator("demoblend.bone_map_spine_edit", text="", icon="REMOVE").action = "REMOVE"

        missing = bone_map.missing_roles(obj)
        if missing:
            box = layout.box()
            box.alert = True
            box.label(text=f"Missing {len(missing)} of {len(rig_profiles.ROLES)} roles:", icon="ERROR")
            text = rig_profiles.describe_missing(missing, limit=10)
            for line in _wrap(text, 42):
                box.label(text=line)
        else:
            layout.label(text="All roles assigned", icon="CHECKMARK")


def _wrap(text, width):
    """Split a comma list into label-sized lines (labels do not wrap)."""
    lines, line = [], ""
    for word in text.split(", "):
        candidate = f"{line}, {word}" if line else word
        if len(candidate) > width and line:
            lines.append(line + ",")
            line = word
        else:
            line = candidate
    if line:
        lines.append(line)
    return lines


classes = (DEMOBLEND_UL_bone_roles, DEMOBLEND_PT_rig)
register, unregister = bpy.utils.register_classes_factory(classes)
