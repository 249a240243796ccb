"""A cluster set up for solving: its examples' clips, the solver's InverseBlender, targets.

The cluster is read once into a `ClusterSpec` (from the Scene's `DEMOBLEND_PG_cluster`,
see notes/CLUSTERS_SCHEMA.md, or built directly by a script); `check_spec` refuses what
cannot be trained with a message naming the cluster and the example. `training_setup`
turns a spec into a `TrainingSetup` -- the clips (clusters/clips.py), the solver Cluster
and InverseBlender -- cached on everything they depend on, so baking many targets or
following one re-uses the same blender.

Spaces: targets are Empties in world space (parents and constraints included, from their
evaluated `matrix_world`); the solver works in the armature's space (`Bone.matrix_local`),
so targets are brought in through the armature object's inverse world matrix and results
go back through its world matrix. Errors are reported in world units (metres, the
armature's mean scale applied) for points and as chordal angles (about radians) for
directions and rotations.
"""

from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np

import bpy

from ...solver import (
    HeightRangeConstraint, InverseBlender, PlanarConstraint, PointingConstraint, PositionConstraint,
    RotationConstraint,
)
from ...solver import blend as solver_blend
from ...solver.errors import SolverError
from .. import actions, bone_map
from ..clusters import clips
from ..clusters.properties import OPTIMIZER_METHODS

#: custom property of a target Empty holding (low, high): the pouring height range above it (m)
HEIGHT_RANGE_PROPERTY = "demoblend_height_range"

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}
# Constraints whose error is a distance (the others are chordal angles).
DISTANCE_KINDS = {"POSITION", "PLANAR", "HEIGHT_RANGE"}


class TrainingError(SolverError):
    """A cluster, target or option the training phase cannot use (the message says why)."""


@dataclass(frozen=True)
class ConstraintSpec:
    """One constraint of a cluster, as in `DEMOBLEND_PG_cluster_constraint`."""

    kind: str = "POSITION"
    role: str = ""
    priority: float = 1.0
    height_low: float = 0.05
    height_high: float = 0.25
    axis: str = "NONE"


@dataclass
class ClusterSpec:
    """What training needs of a cluster; `spec_from_cluster` reads one off the Scene."""

    name: str
    armature: object
    actions: tuple
    constraints: tuple = (ConstraintSpec(),)
    effector_role: str = "hand.R"
    k: int = 8
    sigma: float = 0.0
    optimizer: str = "LM"
    common_start: str = "NONE"
    gesture: str = "REACHING"
    missing: tuple = field(default=())  # labels of examples whose Action is gone


def spec_from_cluster(cluster):
    """A ClusterSpec of a `DEMOBLEND_PG_cluster` (every example, missing ones listed apart)."""
    found, missing = [], []
    for i, example in enumerate(cluster.examples):
        if example.action is None:
            missing.append(f"example {i + 1}")
        else:
            found.append(example.action)
    constraints = tuple(
        ConstraintSpec(c.kind, c.role, c.priority, c.height_low, c.height_high, c.axis) for c in cluster.constraints)
    return ClusterSpec(
        name=cluster.name, armature=cluster.armature, actions=tuple(found), constraints=constraints,
        effector_role=cluster.effector_role, k=cluster.k, sigma=cluster.sigma, optimizer=cluster.optimizer,
        common_start=cluster.common_start, gesture=cluster.gesture, missing=tuple(missing))


def check_spec(spec):
    """TrainingError (naming the cluster and the examples) unless `spec` can be trained."""
    label = f"cluster '{spec.name}'"
    arm = spec.armature
    if arm is None or getattr(arm, "type", None) != "ARMATURE":
        raise TrainingError(f"{label} has no armature: set the armature its examples were recorded on")
    if spec.missing:
        raise TrainingError(f"{label}: {', '.join(spec.missing)} lost its Action; remove it or record it again")
    if len(spec.actions) < 2:
        raise TrainingError(f"{label} has {len(spec.actions)} example{'s' if len(spec.actions) != 1 else ''}; "
                            f"inverse blending needs at least 2")
    unmarked = [a.name for a in spec.actions if actions.param_frame(a) is None]
    if unmarked:
        raise TrainingError(f"{label}: examples without a parameterization frame (pose marker "
                            f"'{actions.PARAM_MARKER}'): {', '.join(unmarked)}; mark their stroke first")
    if spec.k > len(spec.actions):
        raise TrainingError(f"{label}: k = {spec.k} is larger than its {len(spec.actions)} examples; lower k "
                            f"or add examples")
    if not spec.constraints:
        raise TrainingError(f"{label} has no constraints to solve for")
    if spec.optimizer not in OPTIMIZER_METHODS:
        raise TrainingError(f"{label}: unknown optimizer '{spec.optimizer}'")


def bone_for_role(armature, role):
    """The bone playing `role` in the armature's bone map (a bone name is accepted as is)."""
    mapped = bone_map.read(armature).get(role) if bone_map.has_bone_map(armature) else None
    if isinstance(mapped, list):
        mapped = mapped[-1]
    if mapped:
        return mapped
    if armature.data.bones.get(role) is not None:
        return role
    raise TrainingError(f"armature '{armature.name}' has no bone for the role '{role}': detect or edit its "
                        f"bone map (Rig panel)")


def height_range(target, constraint):
    """(low, high) metres above the target for a HEIGHT_RANGE constraint.

    The target's custom property `HEIGHT_RANGE_PROPERTY` (two numbers) wins; else an Empty
    whose world Z scale is not 1 carries the range from its origin up to its drawn height
    (display size x Z scale); else the constraint's own range.
    """
    custom = target.get(HEIGHT_RANGE_PROPERTY) if target is not None else None
    if custom is not None:
        try:
            low, high = (float(v) for v in custom)
        except (TypeError, ValueError):
            raise TrainingError(f"'{target.name}': {HEIGHT_RANGE_PROPERTY} must be two numbers (low, high), "
                                f"got {custom!r}") from None
        if not (np.isfinite(low) and np.isfinite(high) and low <= high):
            raise TrainingError(f"'{target.name}': {HEIGHT_RANGE_PROPERTY} needs finite low <= high, got "
                                f"{low:g}, {high:g}")
        return low, high
    if target is not None and target.type == "EMPTY":
        z_scale = target.matrix_world.to_scale().z
        if abs(z_scale - 1.0) > 1e-6:
            return 0.0, float(target.empty_display_size * z_scale)
    return float(constraint.height_low), float(constraint.height_high)


def _height_ranges(spec, target):
    return tuple(height_range(target, c) if c.kind == "HEIGHT_RANGE" else None for c in spec.constraints)


def _solver_constraint(spec, constraint, bone, heights):
    axis = _AXES.get(constraint.axis)
    priority = float(constraint.priority)
    if constraint.kind == "POSITION":
        return PositionConstraint(bone, priority=priority)
    if constraint.kind == "POINTING":
        # A Blender bone points along its local +Y: the default pointing axis.
        return PointingConstraint(bone, axis=axis or (0.0, 1.0, 0.0), priority=priority)
    if constraint.kind == "PLANAR":
        return PlanarConstraint(bone, priority=priority)
    if constraint.kind == "HEIGHT_RANGE":
        # metres above the target in the world; the solver measures in armature units
        scale = float(np.mean(np.abs(spec.armature.matrix_world.to_scale())))
        return HeightRangeConstraint(bone, heights[0] / scale, heights[1] / scale, priority=priority)
    if constraint.kind == "ROTATION":
        return RotationConstraint(bone, axis=axis, priority=priority)
    raise TrainingError(f"cluster '{spec.name}': unknown constraint kind '{constraint.kind}'")


@dataclass
class TrainingSetup:
    """A spec ready to solve: clips, solver blender, and which bone each constraint drives."""

    spec: ClusterSpec
    bridge: object
    clips: tuple
    blender: InverseBlender
    bones: tuple          # effector bone per constraint
    kinds: tuple          # constraint kind per constraint
    heights: tuple        # (low, high) or None per constraint
    fps: float

    @property
    def skeleton(self):
        return self.bridge.skeleton

    # -- spaces ------------------------------------------------------------------------

    @property
    def armature(self):
        return self.spec.armature

    def world_scale(self):
        """The armature object's mean world scale: armature-space metres -> world metres."""
        return float(np.mean(np.abs(self.armature.matrix_world.to_scale())))

    def target_vector(self, target_matrix):
        """The flat armature-space solver target of a world-space 4x4 target matrix (mathutils)."""
        local = self.armature.matrix_world.inverted_safe() @ target_matrix
        location = tuple(local.translation)
        parts = []
        for kind in self.kinds:
            if kind == "ROTATION":
                q = local.to_3x3().normalized().to_quaternion()
                parts.extend((q.w, q.x, q.y, q.z))
            else:
                parts.extend(location)
        return np.array(parts, dtype=float)

    def world_errors(self, errors):
        """Solver errors (armature units) per constraint -> world units (distances scaled)."""
        scale = self.world_scale()
        return [float(e) * (scale if kind in DISTANCE_KINDS else 1.0) for e, kind in zip(errors, self.kinds)]

    # -- results -----------------------------------------------------------------------

    def param_pose(self, result):
        """WorldPose (armature space) of a SolveResult at its parameterization frame."""
        return self.blender.world_pose(result)

    def example_names(self, result):
        return [self.clips[int(i)].name for i in result.indices]


_setup_cache = OrderedDict()
_SETUP_CACHE_SIZE = 8


def training_setup(spec, target=None):
    """The (cached) TrainingSetup of a checked spec; `target` supplies per-target height ranges."""
    check_spec(spec)
    heights = _height_ranges(spec, target)
    fps = clips.scene_fps(bpy.context.scene)
    example_clips = tuple(clips.action_clip(spec.armature, a, fps) for a in spec.actions)
    bridge = clips.bridge_for(spec.armature)
    bones = tuple(bone_for_role(spec.armature, c.role or spec.effector_role) for c in spec.constraints)
    scale = tuple(spec.armature.matrix_world.to_scale())  # height ranges are scaled into armature units
    key = (spec.armature.name, tuple(id(c) for c in example_clips), spec.constraints, bones, heights, scale,
           spec.k, float(spec.sigma), spec.optimizer, spec.common_start)
    cached = _setup_cache.get(key)
    if cached is not None and all(a is b for a, b in zip(cached.clips, example_clips)):
        _setup_cache.move_to_end(key)
        cached.spec = spec
        return cached
    constraints = [_solver_constraint(spec, c, bone, h) for c, bone, h in zip(spec.constraints, bones, heights)]
    cluster = solver_blend.Cluster(example_clips, name=spec.name, common_start=spec.common_start.lower())
    blender = InverseBlender(cluster, constraints, k=spec.k, method=OPTIMIZER_METHODS[spec.optimizer],
                             sigma=spec.sigma or None)
    setup = TrainingSetup(spec, bridge, example_clips, blender, bones, tuple(c.kind for c in spec.constraints),
                          heights, fps)
    _setup_cache[key] = setup
    while len(_setup_cache) > _SETUP_CACHE_SIZE:
        _setup_cache.popitem(last=False)
    return setup


def forget():
    """Drop every cached setup (and the clips under them)."""
    _setup_cache.clear()
    clips.forget()


def cluster_spec(context, name=""):
    """The ClusterSpec of the Scene's cluster `name` (default: the active one), checked.

    TrainingError when there is none or it cannot be trained (the Modeling tools' own
    `cluster_problem` message first, then `check_spec`).
    """
    from ..clusters import model

    scene = context.scene
    cluster = model.find_cluster(scene, name) if name else model.active_cluster(scene)
    if cluster is None:
        raise TrainingError(f"there is no cluster named '{name}'" if name else
                            "there is no cluster to train: make one in the Modeling panel first")
    problem = model.cluster_problem(cluster)
    if problem:
        raise TrainingError(problem if cluster.name in problem else f"cluster '{cluster.name}': {problem}")
    spec = spec_from_cluster(cluster)
    check_spec(spec)
    return spec
