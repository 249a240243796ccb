"""Data DemoBlend saves in the .blend: per-scene settings (stored on the Scene ID)."""

import bpy


def _is_armature(_self, obj):
    return obj.type == "ARMATURE"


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


classes = (DemoBlendSceneSettings,)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.Scene.demoblend = bpy.props.PointerProperty(type=DemoBlendSceneSettings)


def unregister():
    del bpy.types.Scene.demoblend
    _unregister_classes()
