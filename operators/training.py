"""Operators of the training phase: bake, follow (modal), coverage, batch bake, gesture export."""

import math
import os

import bpy

from ..demoblend_addon import modal_runner
from ..demoblend_addon.errors import report_exception
from ..demoblend_addon.training import batch, bake, coverage, export, follow
from ..demoblend_addon.training.problem import TrainingError, cluster_spec


def _has_clusters(cls, context):
    settings = getattr(context.scene, "demoblend", None) if context.scene else None
    if settings is None or not len(getattr(settings, "clusters", ())):
        cls.poll_message_set("Make a cluster of example motions first (Modeling)")
        return False
    return True


def _target(context, name):
    """The named object, else the panel's target, else the active object (checked to be an Empty)."""
    if name:
        obj = bpy.data.objects.get(name)
        if obj is None:
            raise TrainingError(f"there is no object named '{name}' to use as the target")
    else:
        obj = context.scene.demoblend_training.target or context.active_object
    bake.check_target(obj)
    return obj


def _report(operator, messages):
    for level, text in messages:
        operator.report({level}, text)


_CLUSTER = bpy.props.StringProperty(name="Cluster", description="Cluster to train (empty: the active cluster)")
_TARGET = bpy.props.StringProperty(
    name="Target", description="Target Empty (empty: the panel's target, else the active object)")


class DEMOBLEND_OT_bake(bpy.types.Operator):
    """Bake the cluster toward the target Empty: inverse blending, a new verified Action on its armature"""

    bl_idname = "demoblend.bake"
    bl_label = "Bake"
    bl_options = {"REGISTER", "UNDO"}

    cluster: _CLUSTER
    target: _TARGET
    frame_start: bpy.props.IntProperty(name="Start Frame", description="First frame of the baked Action", default=1)
    push_nla: bpy.props.BoolProperty(name="Push to NLA", description="Put the baked Action on an NLA track",
                                     default=False)

    @classmethod
    def poll(cls, context):
        return _has_clusters(cls, context)

    def execute(self, context):
        try:
            spec = cluster_spec(context, self.cluster)
            target = _target(context, self.target)
            outcome = bake.bake_target(context, spec, target, frame_start=self.frame_start, push_nla=self.push_nla)
        except Exception as exc:  # noqa: BLE001 - report_exception tells domain errors from bugs
            return report_exception(self, exc)
        _report(self, outcome.messages())
        context.scene.demoblend_training.last_report = outcome.messages()[0][1]
        return {"FINISHED"}


class DEMOBLEND_OT_follow(modal_runner.ModalJobOperator, bpy.types.Operator):
    """Follow the target Empty live: re-solve and pose the armature whenever it moves (Esc stops)"""

    bl_idname = "demoblend.follow"
    bl_label = "Follow Target"
    bl_options = {"REGISTER", "UNDO"}

    cluster: _CLUSTER
    target: _TARGET
    mode: bpy.props.EnumProperty(
        name="Show", items=(("PARAM", "Param Pose", "The blended pose at the parameterization frame"),
                            ("LOOP", "Loop Motion", "The whole blended motion in a loop")), default="PARAM")
    environment: bpy.props.StringProperty(
        name="Environment", description="Collection of closed meshes the target must not enter (empty: the "
                                        "panel's)")

    @classmethod
    def poll(cls, context):
        return _has_clusters(cls, context)

    def _session(self, context):
        spec = cluster_spec(context, self.cluster)
        target = _target(context, self.target)
        environment = (bpy.data.collections.get(self.environment) if self.environment
                       else context.scene.demoblend_training.environment)
        if self.environment and environment is None:
            raise TrainingError(f"there is no collection named '{self.environment}'")
        return follow.FollowSession(context, spec, target, self.mode, environment,
                                    warm_start=follow.last_result(spec.name, target.name))

    def execute(self, context):
        """One solve and pose (background mode, scripts)."""
        session = None
        try:
            session = self._session(context)
            session.update(context)
        except Exception as exc:  # noqa: BLE001
            if session is not None:
                session.finish(restore=True)  # refused: the rig keeps its Action
            return report_exception(self, exc)
        session.finish(restore=False)
        if session.stashed_action is not None:
            self.report({"INFO"}, f"'{session.stashed_action.name}' was unassigned from "
                                  f"'{session.spec.armature.name}' so the solved pose shows")
        if session.contact is not None:
            self.report({"WARNING"}, f"The target is inside '{session.contact}'")
        self.report({"INFO"}, session.status())
        return {"FINISHED"}

    def invoke(self, context, _event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        return modal_runner.start_modal(self, context, follow.FollowJob(self._session))


class DEMOBLEND_OT_coverage(bpy.types.Operator):
    """Map the cluster's coverage: targets on a sphere or box grid, solved by RBF alone and by inverse blending"""

    bl_idname = "demoblend.coverage"
    bl_label = "Coverage Map"
    bl_options = {"REGISTER", "UNDO"}

    cluster: _CLUSTER
    shape: bpy.props.EnumProperty(
        name="Shape", items=(("SPHERE", "Sphere", "Targets spread evenly over a sphere (or a cap of it)"),
                             ("BOX", "Box Grid", "Targets on a grid filling a box")), default="SPHERE")
    count: bpy.props.IntProperty(name="Targets", default=114, min=4, max=5000)
    radius: bpy.props.FloatProperty(name="Radius", default=0.8, min=0.01, subtype="DISTANCE")
    cap_angle: bpy.props.FloatProperty(
        name="Cap Angle", description="Half angle of the cap facing the examples (0: the cap that just holds the "
                                      "examples; 180 degrees: the whole sphere)",
        default=0.0, min=0.0, max=math.pi, subtype="ANGLE")
    per_side: bpy.props.IntProperty(name="Per Side", description="Box grid: targets along each edge", default=5,
                                    min=2, max=20)
    centre: bpy.props.EnumProperty(
        name="Centre", items=(("AUTO", "Examples", "The cap faces the examples, its apex on their middle"),
                              ("CURSOR", "3D Cursor", "The sphere (box) is centred on the 3D cursor")),
        default="AUTO")
    csv_path: bpy.props.StringProperty(
        name="CSV", description="Write every target's errors here (empty: next to the .blend)", subtype="FILE_PATH")

    @classmethod
    def poll(cls, context):
        return _has_clusters(cls, context)

    def execute(self, context):
        try:
            spec = cluster_spec(context, self.cluster)
            centre = tuple(context.scene.cursor.location) if self.centre == "CURSOR" else None
            csv_path = self.csv_path or coverage.default_csv_path(spec.name)
            result = coverage.run_coverage(context, spec, self.shape, self.count, self.radius, self.cap_angle,
                                           self.per_side, centre, csv_path)
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        for method, label in coverage.METHODS:
            s = result.stats(method)
            self.report({"INFO"}, f"{label}: mean {s['mean_mm']:.2f} mm, median {s['median_mm']:.2f} mm, max "
                                  f"{s['max_mm']:.2f} mm, {s['share_under_1cm'] * 100:.0f}% under 1 cm "
                                  f"({s['count']} targets)")
        return {"FINISHED"}


class DEMOBLEND_OT_coverage_jump_worst(bpy.types.Operator):
    """Put the 3D cursor (and the target Empty) on the coverage map's worst target"""

    bl_idname = "demoblend.coverage_jump_worst"
    bl_label = "Jump to Worst Target"
    bl_options = {"REGISTER", "UNDO"}

    method: bpy.props.StringProperty(name="Method", description="Coverage method (empty: inverse blending)")

    @classmethod
    def poll(cls, context):
        if not len(context.scene.demoblend_training.coverage_stats):
            cls.poll_message_set("Run Coverage Map first")
            return False
        return True

    def execute(self, context):
        try:
            item = coverage.jump_to_worst(context, self.method or None)
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        if context.area is not None and context.area.type == "VIEW_3D":
            bpy.ops.view3d.view_center_cursor()
        self.report({"INFO"}, f"Worst {item.method} target #{item.worst_index}: {item.max_mm:.2f} mm")
        return {"FINISHED"}


class DEMOBLEND_OT_bake_batch(modal_runner.ModalJobOperator, bpy.types.Operator):
    """Bake the cluster toward every Empty of a collection (or a generated grid), one Action each (Esc stops)"""

    bl_idname = "demoblend.bake_batch"
    bl_label = "Batch Bake"
    bl_options = {"REGISTER", "UNDO"}

    cluster: _CLUSTER
    collection: bpy.props.StringProperty(
        name="Targets", description="Collection of target Empties (empty: the panel's)")
    grid: bpy.props.BoolProperty(name="Generate Grid", description="Make a grid of target Empties around the "
                                                                   "examples and bake those", default=False)
    grid_per_side: bpy.props.IntProperty(name="Per Side", default=3, min=2, max=10)
    grid_size: bpy.props.FloatProperty(name="Grid Size", default=0.3, min=0.01, subtype="DISTANCE")
    push_nla: bpy.props.BoolProperty(name="Push to NLA", default=False)
    frame_start: bpy.props.IntProperty(name="Start Frame", default=1)

    @classmethod
    def poll(cls, context):
        return _has_clusters(cls, context)

    def _job(self, context):
        spec = cluster_spec(context, self.cluster)
        if self.grid:
            from ..demoblend_addon.training.problem import training_setup

            centre = coverage.cover_middle(training_setup(spec))
            collection = batch.make_grid_targets(context, centre, self.grid_size, self.grid_per_side,
                                                 f"{batch.GRID_COLLECTION} {spec.name}")
        elif self.collection:
            collection = bpy.data.collections.get(self.collection)
            if collection is None:
                raise TrainingError(f"there is no collection named '{self.collection}'")
        else:
            collection = context.scene.demoblend_training.targets
        return batch.BatchBake(spec, batch.collection_targets(collection), push_nla=self.push_nla,
                               frame_start=self.frame_start)

    def execute(self, context):
        try:
            job = self._job(context)
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        result = modal_runner.execute(self, context, job)
        context.scene.demoblend_training.last_report = job.summary_text()
        return result

    def invoke(self, context, _event):
        if bpy.app.background or context.window is None:
            return self.execute(context)
        try:
            job = self._job(context)
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        return modal_runner.start_modal(self, context, job)


class DEMOBLEND_OT_export_gestures(bpy.types.Operator):
    """Export the baked gestures through Blender's glTF 2.0 and FBX exporters, with a JSON sidecar"""

    bl_idname = "demoblend.export_gestures"
    bl_label = "Export Gestures"
    bl_options = {"REGISTER"}

    cluster: bpy.props.StringProperty(name="Cluster", description="Only this cluster's bakes (empty: all)")
    directory: bpy.props.StringProperty(name="Folder", description="Where to write (empty: the panel's)",
                                        subtype="DIR_PATH")
    name: bpy.props.StringProperty(name="Name", description="File name without extension (empty: "
                                                           "'<rig>_gestures')")
    formats: bpy.props.EnumProperty(
        name="Formats", options={"ENUM_FLAG"}, default={"GLTF", "FBX"},
        items=(("GLTF", "glTF 2.0", "glTF separate (.gltf + .bin)"), ("FBX", "FBX", "FBX binary")))

    @classmethod
    def poll(cls, context):
        return _has_clusters(cls, context)

    def execute(self, context):
        try:
            from ..demoblend_addon.clusters import model

            scene = context.scene
            cluster = model.find_cluster(scene, self.cluster) if self.cluster else model.active_cluster(scene)
            if self.cluster and cluster is None:
                raise TrainingError(f"there is no cluster named '{self.cluster}'")
            armature = cluster.armature if cluster is not None else scene.demoblend.armature
            baked = export.baked_actions(armature, self.cluster or None)
            directory = self.directory or scene.demoblend_training.export_directory
            name = self.name or f"{armature.name if armature else 'rig'}_gestures"
            paths = export.export_gestures(context, armature, baked, directory, name, self.formats)
        except Exception as exc:  # noqa: BLE001
            return report_exception(self, exc)
        self.report({"INFO"}, f"Exported {len(baked)} gestures: " + ", ".join(os.path.basename(p) for p in
                                                                               paths.values()))
        return {"FINISHED"}


classes = (DEMOBLEND_OT_bake, DEMOBLEND_OT_follow, DEMOBLEND_OT_coverage, DEMOBLEND_OT_coverage_jump_worst,
           DEMOBLEND_OT_bake_batch, DEMOBLEND_OT_export_gestures)
register, unregister = bpy.utils.register_classes_factory(classes)
