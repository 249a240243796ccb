"""The cluster PropertyGroups saved in the .blend on the Scene (CLUSTERS_SCHEMA.md).

A cluster is a named set of example Actions of one gesture on one armature, with what
the training phase needs to solve it: the end-effector role, the constraint set, k, σ and
the optimizer. The per-example data (parameterization frame, trim) is on each Action
itself (see `actions.py`), so it travels with the Action into NLA strips, exporters and
libraries. Changing the active example shows it (`display.show_active_example`).
"""

import bpy

GESTURE_ITEMS = (
    ("POINTING", "Pointing", "Point at the target with the effector (a finger or the hand)", 0),
    ("POURING", "Pouring", "Hold the effector over the target and tilt it", 1),
    ("REACHING", "Reaching", "Bring the effector to the target", 2),
    ("CUSTOM", "Custom", "A gesture with constraints set by hand", 3),
)

CONSTRAINT_KIND_ITEMS = (
    ("POSITION", "Position", "The effector reaches the target", 0),
    ("POINTING", "Pointing", "The effector's pointing axis aims at the target", 1),
    ("PLANAR", "Planar", "The effector lies above the target in the horizontal plane", 2),
    ("HEIGHT_RANGE", "Height Range", "The effector stays between two heights above the target", 3),
    ("ROTATION", "Rotation", "The effector keeps an orientation (about one axis, or full)", 4),
)

AXIS_ITEMS = (
    ("NONE", "None", "Full rotation, or the pointing axis derived from the examples", 0),
    ("X", "X", "About / along the bone's X axis", 1),
    ("Y", "Y", "About / along the bone's Y axis", 2),
    ("Z", "Z", "About / along the bone's Z axis", 3),
)

#: optimizer enum -> the solver's method name
OPTIMIZER_METHODS = {
    "LM": "lm",
    "NELDER_MEAD": "nelder_mead",
    "HILL_CLIMBING": "hill_climbing",
    "GRADIENT_DESCENT": "gradient_descent",
    "COORDINATE_SEARCH": "coordinate_search",
}

OPTIMIZER_ITEMS = (
    ("LM", "Levenberg-Marquardt", "Damped least squares on the constraint errors (default)", 0),
    ("NELDER_MEAD", "Nelder-Mead", "Downhill simplex, no derivatives", 1),
    ("HILL_CLIMBING", "Hill Climbing", "Random local steps kept when they improve", 2),
    ("GRADIENT_DESCENT", "Gradient Descent", "Steepest descent on the summed errors", 3),
    ("COORDINATE_SEARCH", "Coordinate Search", "SmartBody's search along one weight at a time", 4),
)

COMMON_START_ITEMS = (
    ("NONE", "None", "Examples are blended as recorded", 0),
    ("FLOOR", "Floor", "Examples start from the same floor position", 1),
    ("FLOOR_HEADING", "Floor and Heading", "Same floor position and facing (for imported mocap)", 2),
)


def _is_armature(_self, obj):
    return obj.type == "ARMATURE"


def _active_example_changed(cluster, context):
    from . import display

    display.show_active_example(cluster.id_data, cluster)


class DEMOBLEND_PG_cluster_constraint(bpy.types.PropertyGroup):
    kind: bpy.props.EnumProperty(name="Kind", description="What the constraint asks of the effector",
                                 items=CONSTRAINT_KIND_ITEMS, default="POSITION")
    role: bpy.props.StringProperty(
        name="Role", description="Bone-map role the constraint applies to (empty: the cluster's effector role)")
    priority: bpy.props.FloatProperty(
        name="Priority", description="Weight of this constraint's error (the paper's c_i)", default=1.0, min=0.0)
    height_low: bpy.props.FloatProperty(
        name="Height Low", description="Lowest height above the target (Height Range only)",
        default=0.05, subtype="DISTANCE")
    height_high: bpy.props.FloatProperty(
        name="Height High", description="Highest height above the target (Height Range only)",
        default=0.25, subtype="DISTANCE")
    axis: bpy.props.EnumProperty(name="Axis", description="Rotation axis, or pointing axis",
                                 items=AXIS_ITEMS, default="NONE")


class DEMOBLEND_PG_cluster_example(bpy.types.PropertyGroup):
    action: bpy.props.PointerProperty(
        name="Action", description="The example motion (empty: deleted or missing, drop it)",
        type=bpy.types.Action)


class DEMOBLEND_PG_cluster(bpy.types.PropertyGroup):
    # `name` is PropertyGroup's own; unique per scene, kept so by the operators (model.rename_cluster)
    armature: bpy.props.PointerProperty(
        name="Armature", description="The armature the examples animate", type=bpy.types.Object,
        poll=_is_armature)
    gesture: bpy.props.EnumProperty(name="Gesture", description="What kind of gesture the examples show",
                                    items=GESTURE_ITEMS, default="REACHING")
    effector_role: bpy.props.StringProperty(
        name="Effector", description="Bone-map role of the end effector (hand.R, index_03.R, ...)", default="hand.R")
    constraints: bpy.props.CollectionProperty(type=DEMOBLEND_PG_cluster_constraint)
    k: bpy.props.IntProperty(name="k", description="Number of nearest examples blended for a target",
                             default=8, min=1)
    sigma: bpy.props.FloatProperty(
        name="σ", description="Width of the radial basis functions (0: automatic, from the example spacing)",
        default=0.0, min=0.0)
    optimizer: bpy.props.EnumProperty(name="Optimizer", description="How the blend weights are refined",
                                      items=OPTIMIZER_ITEMS, default="LM")
    common_start: bpy.props.EnumProperty(
        name="Common Start", description="Bring the examples to a common start before blending",
        items=COMMON_START_ITEMS, default="NONE")
    examples: bpy.props.CollectionProperty(type=DEMOBLEND_PG_cluster_example)
    active_example_index: bpy.props.IntProperty(
        name="Active Example", description="The example shown on the armature and the timeline",
        default=0, min=0, update=_active_example_changed)


classes = (DEMOBLEND_PG_cluster_constraint, DEMOBLEND_PG_cluster_example, DEMOBLEND_PG_cluster)
register, unregister = bpy.utils.register_classes_factory(classes)
