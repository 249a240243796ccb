"""Data DemoBlend saves in the .blend: per-scene settings (stored on the Scene ID)."""

import bpy

from .clusters import properties as cluster_properties

PHASE_ITEMS = (
    ("MODELING", "Modeling", "Record and edit example motions in clusters", 0),
    ("TRAINING", "Training", "Solve clusters toward targets and bake gestures", 1),
)


def _is_armature(_self, obj):
    return obj.type == "ARMATURE"


def _active_cluster_changed(settings, _context):
    from .clusters import display

    display.show_active_example(settings.id_data)


class DemoBlendSceneSettings(bpy.types.PropertyGroup):
    schema_version: bpy.props.IntProperty(
        name="Schema Version",
        description="Version of the DemoBlend data layout this scene was saved with",
        default=0,
        min=0,
    )
    armature: bpy.props.PointerProperty(
        name="Character",
        description="The armature that demonstrations drive and bakes are made for",
        type=bpy.types.Object,
        poll=_is_armature,
    )
    clusters: bpy.props.CollectionProperty(type=cluster_properties.DEMOBLEND_PG_cluster)
    active_cluster_index: bpy.props.IntProperty(
        name="Active Cluster", description="The cluster the modeling tools act on", default=0, min=0,
        update=_active_cluster_changed)
    phase: bpy.props.EnumProperty(name="Phase", description="Modeling (examples) or training (bakes)",
                                  items=PHASE_ITEMS, default="MODELING")
    timeline_mirror_owned: bpy.props.BoolProperty(
        name="Timeline Mirror Is DemoBlend's",
        description="The Timeline marker named 'param' was made by DemoBlend to mirror the active "
                    "example's mark (a marker of that name made by the user is never moved or removed)",
        default=False, options={"HIDDEN"})


classes = (DemoBlendSceneSettings,)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    cluster_properties.register()  # before the settings that hold them
    _register_classes()
    bpy.types.Scene.demoblend = bpy.props.PointerProperty(type=DemoBlendSceneSettings)


def unregister():
    del bpy.types.Scene.demoblend
    _unregister_classes()
    cluster_properties.unregister()
