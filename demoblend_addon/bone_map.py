"""The bone map saved on each armature: which bone plays which role (DESIGN.md §4).

Stored on the Armature data-block as ``Armature.demoblend_bone_map`` (a PointerProperty of
its own rather than a field of a shared ``Armature.demoblend`` group, so the map keeps one
owner): the map describes the bones, so it follows the armature into every object that
uses it and into linked or appended files. It holds the detected profile, the rest-pose
kind of the arms and one (role, bone name) item per role; ``spine`` has one item per
chain bone, root side first. A role whose bone is empty, or names no bone of the armature
(renamed, deleted), is missing.

The live mapping reads the map through `read()`, `missing_roles()` and `segments()`;
detection (`detect_and_store`) goes through the bpy-free `rig_profiles`. Nothing here
changes a bone: rolls, rest pose and settings stay the rig's own.
"""

import math

import bpy

from . import rig_profiles
from .rig import RigError

SPINE = "spine"

REST_POSE_ITEMS = (
    (rig_profiles.UNKNOWN_POSE, "Unknown", "Not measured (no upper arm or forearm roles)", 0),
    (rig_profiles.T_POSE, "T-Pose", "The arms are horizontal in the rest pose", 1),
    (rig_profiles.A_POSE, "A-Pose", "The arms are lowered at an angle in the rest pose", 2),
    (rig_profiles.OTHER_POSE, "Other", "The arms hang down or are raised in the rest pose", 3),
)


class DemoBlendBoneRole(bpy.types.PropertyGroup):
    role: bpy.props.StringProperty(
        name="Role",
        description="The DemoBlend role this bone plays (root, spine, neck, head, arms, fingers)",
    )
    bone: bpy.props.StringProperty(
        name="Bone",
        description="The bone of this armature that plays the role (empty: the role is missing)",
    )


class DemoBlendBoneMap(bpy.types.PropertyGroup):
    profile: bpy.props.StringProperty(
        name="Profile",
        description="The rig naming the map was detected from ('custom': assigned by hand)",
    )
    rest_pose: bpy.props.EnumProperty(
        name="Rest Pose",
        description="How the arms stand in the rest pose, measured when the map was detected",
        items=REST_POSE_ITEMS,
        default=rig_profiles.UNKNOWN_POSE,
    )
    arm_angle: bpy.props.FloatProperty(
        name="Arm Angle",
        description="Mean angle of the upper arms below the horizontal in the rest pose",
        subtype="ANGLE",
    )
    roles: bpy.props.CollectionProperty(type=DemoBlendBoneRole)
    active_role_index: bpy.props.IntProperty(name="Active Role", default=0, min=0)


# -- which armature -------------------------------------------------------------------------


def target_armature(context):
    """The armature object the bone-map tools act on: the scene's character, else the active armature."""
    character = context.scene.demoblend.armature if context.scene else None
    if character is not None and character.type == "ARMATURE":
        return character
    active = context.active_object
    if active is not None and active.type == "ARMATURE":
        return active
    return None


def _armature_data(target):
    if isinstance(target, bpy.types.Armature):
        return target
    if isinstance(target, bpy.types.Object) and target.type == "ARMATURE":
        return target.data
    raise RigError(f"'{getattr(target, 'name', target)}' is not an armature")


def _map(target):
    return _armature_data(target).demoblend_bone_map


# -- detection ------------------------------------------------------------------------------


def hierarchy(target):
    """(bone names, {bone: parent name or None}) of an armature, in `bones` order."""
    bones = _armature_data(target).bones
    return [b.name for b in bones], {b.name: (b.parent.name if b.parent else None) for b in bones}


def rest_pose(armature_object, bone_map):
    """T-pose / A-pose of the rest arms, in world orientation (the object's rotation counts).

    Each arm is measured from the upper arm's head to the elbow (the forearm's head, else
    the upper arm's tail); `bone_map` is a dict as `read()` returns.
    """
    bones = armature_object.data.bones
    rotation = armature_object.matrix_world.to_3x3()
    arms = []
    for side in rig_profiles.SIDES:
        upper = bones.get(bone_map.get(f"upper_arm.{side}") or "")
        if upper is None:
            continue
        forearm = bones.get(bone_map.get(f"forearm.{side}") or "")
        elbow = forearm.head_local if forearm is not None else upper.tail_local
        # Directions only: rotating both points by the object's rotation is enough.
        arms.append((tuple(rotation @ upper.head_local), tuple(rotation @ elbow)))
    return rig_profiles.classify_rest_pose(arms)


def detect(armature_object, profile=None):
    """Detect (Detection, RestPose) of an armature object without storing anything."""
    if armature_object is None or armature_object.type != "ARMATURE":
        raise RigError(f"'{getattr(armature_object, 'name', None)}' is not an armature object")
    names, parents = hierarchy(armature_object)
    detection = rig_profiles.detect(names, parents, profile=profile)
    return detection, rest_pose(armature_object, detection.bone_map)


def store(target, detection, pose=None):
    """Write a Detection (and optionally a RestPose) onto the armature, replacing its map.

    Every role gets an item, missing ones with an empty bone, so each can be assigned in
    the panel.
    """
    bone_map = _map(target)
    bone_map.roles.clear()
    for role in rig_profiles.ROLES:
        value = detection.bone_map.get(role)
        if role in rig_profiles.CHAIN_ROLES:
            for bone in (value or [""]):
                _add(bone_map, role, bone)
        else:
            _add(bone_map, role, value or "")
    bone_map.profile = detection.profile
    bone_map.active_role_index = 0
    if pose is not None:
        bone_map.rest_pose = pose.kind
        bone_map.arm_angle = 0.0 if math.isnan(pose.arm_angle_deg) else math.radians(pose.arm_angle_deg)


def _add(bone_map, role, bone):
    item = bone_map.roles.add()
    item.role = role
    item.bone = bone
    return item


def detect_and_store(armature_object, profile=None):
    """Detect the map of an armature object, store it on its armature data, return the Detection."""
    detection, pose = detect(armature_object, profile)
    store(armature_object, detection, pose)
    return detection


def clear(target):
    """Remove the stored map (roles, profile, rest pose)."""
    bone_map = _map(target)
    bone_map.roles.clear()
    bone_map.profile = ""
    bone_map.rest_pose = rig_profiles.UNKNOWN_POSE
    bone_map.arm_angle = 0.0
    bone_map.active_role_index = 0


# -- reading --------------------------------------------------------------------------------


def has_bone_map(target):
    """True once a map was detected or stored on the armature."""
    return len(_map(target).roles) > 0


def read(target):
    """The stored map as {role: bone name}, ``"spine"`` as a list root side first.

    Only roles whose bone exists in the armature are included (see `missing_roles`).
    """
    data = _armature_data(target)
    bones = data.bones
    result = {}
    for item in data.demoblend_bone_map.roles:
        if not item.bone or bones.get(item.bone) is None:
            continue
        if item.role in rig_profiles.CHAIN_ROLES:
            result.setdefault(item.role, []).append(item.bone)
        else:
            result.setdefault(item.role, item.bone)
    return result


def missing_roles(target):
    """Roles with no bone of the armature (unassigned, renamed or deleted), in role order."""
    return rig_profiles.missing_roles(read(target))


def segments(target):
    """Role -> extra bones that continue it (twist segments, upper neck), from the hierarchy."""
    _names, parents = hierarchy(target)
    return rig_profiles.role_segments(read(target), parents)


def profile(target):
    """The stored profile name ('' before detection, `rig_profiles.CUSTOM` for a hand-made map)."""
    return _map(target).profile


def set_role(target, role, bone):
    """Assign one role: a bone name (or "" to clear), a list of names for ``spine``.

    Raises RigError for an unknown role or a bone the armature lacks.
    """
    if role not in rig_profiles.ROLES:
        raise RigError(f"'{role}' is not a DemoBlend role (roles: {', '.join(rig_profiles.BODY_ROLES)}, fingers)")
    data = _armature_data(target)
    wanted = list(bone) if role in rig_profiles.CHAIN_ROLES and not isinstance(bone, str) else [bone]
    unknown = [b for b in wanted if b and data.bones.get(b) is None]
    if unknown:
        raise RigError(f"armature '{data.name}' has no bone {', '.join(repr(b) for b in unknown)}")
    bone_map = data.demoblend_bone_map
    if not bone_map.roles:
        store(data, rig_profiles.Detection(rig_profiles.CUSTOM, {}, rig_profiles.ROLES, 0.0))
    positions = [i for i, item in enumerate(bone_map.roles) if item.role == role]
    anchor = positions[0] if positions else len(bone_map.roles)
    # Replace the role's items in place, keeping them where the panel lists them.
    for extra in reversed(positions[len(wanted):]):
        bone_map.roles.remove(extra)
    for k, name in enumerate(wanted):
        if k < len(positions):
            bone_map.roles[positions[k]].bone = name
        else:
            _add(bone_map, role, name)
            bone_map.roles.move(len(bone_map.roles) - 1, anchor + k)


def how_it_streams(armature_object):
    """(kind, text) saying what a stream will pose on the armature with its stored map.

    'CONTROLS': a generated Rigify rig, posed and keyed through its controls
    (`rigify_controls`); 'CONSTRAINED': mapped bones follow constraints and no known
    control set drives them, so poses written to them would be overridden (the text names
    them); 'BONES': the mapped bones themselves.
    """
    from . import rigify_controls

    mapping = read(armature_object)
    if rigify_controls.control_set(armature_object, mapping) is not None:
        return "CONTROLS", (f"'{armature_object.name}' is a rig Rigify generated: streams pose and key its "
                            "controls (torso, spine tweaks, neck, head, FK arms and legs switched to FK, fingers)")
    driven = rigify_controls.constraint_driven(armature_object, mapping)
    if driven:
        names = ", ".join(driven[:4]) + (f" and {len(driven) - 4} more" if len(driven) > 4 else "")
        return "CONSTRAINED", (f"{len(driven)} mapped bones of '{armature_object.name}' follow constraints ({names}) "
                               "and no known control set drives them: a stream's poses on them would be "
                               "overridden. Map the bones that deform without constraints, or mute the constraints")
    return "BONES", ""


def spine_indices(target):
    """Indices of the map's spine items, root side first (RigError when it has none)."""
    spine = [i for i, item in enumerate(_map(target).roles) if item.role == SPINE]
    if not spine:
        raise RigError("the bone map has no spine: detect it first")
    return spine


def add_spine_bone(target, after_index=None):
    """Insert an empty spine item after `after_index` (a spine item) or after the last one; returns its index."""
    spine = spine_indices(target)
    position = (after_index if after_index in spine else spine[-1]) + 1
    bone_map = _map(target)
    _add(bone_map, SPINE, "")
    bone_map.roles.move(len(bone_map.roles) - 1, position)
    return position


def remove_spine_bone(target, index):
    """Remove spine item `index`; the last spine item is emptied instead (the role stays listed).
    Returns the index to select next."""
    spine = spine_indices(target)
    if index not in spine:
        raise RigError("Select a spine entry of the bone map to remove it")
    bone_map = _map(target)
    if len(spine) == 1:
        bone_map.roles[index].bone = ""
        return index
    bone_map.roles.remove(index)
    return min(index, spine[-2])  # the entry now in its place, else the new last spine entry


classes = (DemoBlendBoneRole, DemoBlendBoneMap)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.Armature.demoblend_bone_map = bpy.props.PointerProperty(type=DemoBlendBoneMap)


def unregister():
    del bpy.types.Armature.demoblend_bone_map
    _unregister_classes()
