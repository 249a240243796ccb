"""Training-phase settings saved in the .blend (`Scene.demoblend_training`) and the cached
coverage statistics the panel shows (written by `demoblend.coverage`, never computed on draw)."""

import bpy


def _is_empty(_self, obj):
    return obj.type == "EMPTY"


class DemoBlendCoverageStats(bpy.types.PropertyGroup):
    """Error statistics of one coverage method (RBF alone, inverse blending)."""

    method: bpy.props.StringProperty(name="Method")
    count: bpy.props.IntProperty(name="Targets")
    mean_mm: bpy.props.FloatProperty(name="Mean (mm)")
    median_mm: bpy.props.FloatProperty(name="Median (mm)")
    max_mm: bpy.props.FloatProperty(name="Max (mm)")
    share_under_1cm: bpy.props.FloatProperty(name="Under 1 cm", subtype="FACTOR", min=0.0, max=1.0)
    mesh: bpy.props.PointerProperty(name="Mesh", type=bpy.types.Object)
    worst_index: bpy.props.IntProperty(name="Worst Target")
    worst_location: bpy.props.FloatVectorProperty(name="Worst Target Location", subtype="TRANSLATION", size=3)


class DemoBlendTrainingSettings(bpy.types.PropertyGroup):
    target: bpy.props.PointerProperty(
        name="Target", description="The Empty to bake toward and to follow", type=bpy.types.Object, poll=_is_empty)
    push_nla: bpy.props.BoolProperty(
        name="Push to NLA", description="Put each baked Action on an NLA track of the armature", default=False)
    follow_mode: bpy.props.EnumProperty(
        name="Follow", description="How the armature shows the live solution",
        items=(("PARAM", "Param Pose", "The blended pose at the parameterization frame"),
               ("LOOP", "Loop Motion", "The whole blended motion, played in a loop")),
        default="PARAM")
    environment: bpy.props.PointerProperty(
        name="Environment", description="Closed meshes the target must not enter (WiiMote rumble, status line)",
        type=bpy.types.Collection)
    targets: bpy.props.PointerProperty(
        name="Targets", description="Batch bake: every Empty of this collection", type=bpy.types.Collection)
    coverage_shape: bpy.props.EnumProperty(
        name="Shape", items=(("SPHERE", "Sphere", "Targets spread evenly over a sphere (or a cap of it)"),
                             ("BOX", "Box Grid", "Targets on a regular grid filling a box")),
        default="SPHERE")
    coverage_count: bpy.props.IntProperty(name="Targets", description="Sphere targets", default=114, min=4,
                                          max=5000)
    coverage_radius: bpy.props.FloatProperty(name="Radius", default=0.8, min=0.01, subtype="DISTANCE")
    coverage_cap_angle: bpy.props.FloatProperty(
        name="Cap Angle", description="Half angle of the spherical cap facing the examples (0: the cap that just "
                                      "holds them; 180 degrees: the whole sphere)",
        default=0.0, min=0.0, max=3.14159, subtype="ANGLE")
    coverage_box_resolution: bpy.props.IntProperty(name="Per Side", default=5, min=2, max=20)
    coverage_stats: bpy.props.CollectionProperty(type=DemoBlendCoverageStats)
    coverage_csv: bpy.props.StringProperty(name="CSV", subtype="FILE_PATH")
    coverage_cluster: bpy.props.StringProperty(name="Coverage Cluster")
    export_directory: bpy.props.StringProperty(
        name="Export To", description="Folder of the exported gestures (glTF, FBX, JSON sidecar)",
        default="//gestures", subtype="DIR_PATH")
    last_report: bpy.props.StringProperty(name="Last Result", description="What the last bake or batch did")


classes = (DemoBlendCoverageStats, DemoBlendTrainingSettings)
_register_classes, _unregister_classes = bpy.utils.register_classes_factory(classes)


def register():
    _register_classes()
    bpy.types.Scene.demoblend_training = bpy.props.PointerProperty(type=DemoBlendTrainingSettings)


def unregister():
    del bpy.types.Scene.demoblend_training
    _unregister_classes()
