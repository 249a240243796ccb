"""Bake: one target Empty -> inverse blending -> a new, verified Action on the cluster's armature.

`bake_target` solves the cluster toward the Empty (world location; its orientation for a
ROTATION constraint; its height range for HEIGHT_RANGE), blends the chosen examples' whole
time-aligned motion, and writes it through `actions.write_pose_action`: every bone's
rotation (quaternion channels grouped per bone) and the root's location, the `param`
marker, the trimmed range, and the solution as `demoblend_*` custom properties. It then
checks the result in Blender itself -- the evaluated pose at the parameterization frame
against the solver's forward kinematics -- so a rig whose evaluation differs from plain FK
(constraints, drivers, odd inheritance) is caught, not shipped.
"""

import time
from dataclasses import dataclass, field

import numpy as np

import bpy

from ...solver import quat
from ...solver.pose import WorldPose
from .. import actions
from .problem import DISTANCE_KINDS, TrainingError, training_setup

#: custom property marking an Action as a DemoBlend bake (holds the cluster's name)
BAKED_CLUSTER = "baked_cluster"
#: what `verify` accepts between Blender's evaluated effector and the solver's (metres)
VERIFY_TOLERANCE_M = 1e-3


def check_target(target):
    """TrainingError unless `target` is an Empty object."""
    if target is None:
        raise TrainingError("no target: pick the Empty to bake toward")
    if getattr(target, "type", None) != "EMPTY":
        raise TrainingError(f"'{target.name}' is a {target.type.lower()}, not an Empty: targets are Empties")


def baked_action_name(cluster_name, target_name):
    return f"{cluster_name}_{target_name}"


@dataclass
class BakeOutcome:
    """What one bake made and how well it meets its target (world units)."""

    action_name: str
    target_name: str
    target_world: tuple
    result: object                 # solver SolveResult
    kinds: tuple
    errors: list                   # per constraint: m (distances) or chordal rad
    rbf_errors: list
    examples: list
    frame_range: tuple
    param_frame: int
    residual_m: float = float("nan")       # Blender's evaluated effector vs the solver's
    rotation_residual_deg: float = float("nan")
    blender_errors: list = field(default_factory=list)
    solve_ms: float = 0.0
    write_ms: float = 0.0
    verify_ms: float = 0.0

    @property
    def reached(self):
        return bool(self.result.reached)

    @property
    def verified(self):
        return bool(self.residual_m <= VERIFY_TOLERANCE_M)

    def error_text(self):
        return ", ".join(f"{k.lower().replace('_', ' ')} {_fmt(e, k)}" for k, e in zip(self.kinds, self.errors))

    @property
    def outside_cover(self):
        """Not reached because the target lies beyond what the examples cover (not a near miss)."""
        return not self.reached and bool(getattr(self.result, "outside_cover", True))

    def cover_text(self):
        """'' when reached; else why not: outside the cover, or a miss inside it (the solver's hint)."""
        if self.reached:
            return ""
        hint = getattr(self.result, "hint", "")
        if self.outside_cover:
            text = (f"'{self.target_name}' lies outside what the cluster covers: the closest blend misses it "
                    f"({self.error_text()})")
        else:
            text = f"'{self.target_name}' is not reached ({self.error_text()})"
        return f"{text}; {hint}" if hint else text

    def messages(self):
        """[(level, text)]: the operator's report lines."""
        checked = not np.isnan(self.residual_m)
        verified = f"Blender pose within {self.residual_m * 1000:.3f} mm of the solver" if checked else "not verified"
        out = [("INFO", f"Baked '{self.action_name}' (frames {self.frame_range[0]}-{self.frame_range[1]}, param "
                        f"{self.param_frame}) toward '{self.target_name}': {self.error_text()}; {verified}; "
                        f"{self.result.method} {self.solve_ms:.2f} ms")]
        if not self.reached:
            out.append(("WARNING", self.cover_text()))
        if checked and not self.verified:
            out.append(("WARNING", f"'{self.action_name}': Blender evaluates the effector "
                                   f"{self.residual_m * 1000:.2f} mm from where the solver put it (constraints, "
                                   f"drivers or bone settings on the rig); check the rig"))
        return out


def _fmt(error, kind):
    return f"{error * 1000:.2f} mm" if kind in DISTANCE_KINDS else f"{np.degrees(2 * np.arcsin(min(error / 2, 1))):.2f} deg"


def bake_target(context, spec, target, *, frame_start=1, push_nla=False, verify=True, warm_start=None,
                restore_frame=False, setup=None):
    """Bake `spec` (a checked ClusterSpec) toward the Empty `target`; returns a BakeOutcome.

    Nothing is left behind on failure. `restore_frame` puts the scene back on its frame
    after verifying (batches); otherwise the scene shows the bake at its param frame.
    """
    check_target(target)
    context.view_layer.update()  # targets moved by a script: their matrix_world is current
    setup = setup or training_setup(spec, target)
    armature = spec.armature
    target_matrix = target.matrix_world.copy()
    vector = setup.target_vector(target_matrix)
    result = setup.blender.solve(vector, warm_start=warm_start)
    t_write = time.perf_counter()
    motion = blended_motion(setup, result, baked_action_name(spec.name, target.name), frame_start)
    n = motion.n_frames
    frames = frame_start + np.arange(n, dtype=float)
    param = int(round(motion.param_frame))
    translations = np.zeros((n, setup.skeleton.n_joints, 3))
    translations[:, 0] = motion.root_translation
    loc = target_matrix.translation
    world_rot = target_matrix.to_3x3().normalized().to_quaternion()
    outcome = BakeOutcome(
        action_name=baked_action_name(spec.name, target.name), target_name=target.name,
        target_world=(loc.x, loc.y, loc.z), result=result, kinds=setup.kinds,
        errors=setup.world_errors(result.errors), rbf_errors=setup.world_errors(result.rbf_errors),
        examples=setup.example_names(result), frame_range=(int(frames[0]), int(max(frames[-1], frames[0] + 1))),
        param_frame=param, solve_ms=result.time_s * 1000.0)
    meta = {
        BAKED_CLUSTER: spec.name, "target": target.name, "target_world": list(outcome.target_world),
        "target_rotation_world": [world_rot.w, world_rot.x, world_rot.y, world_rot.z],
        "target_solver": [float(v) for v in vector], "weights": [float(w) for w in result.weights],
        "examples": outcome.examples, "errors": outcome.errors, "error_kinds": [k.lower() for k in setup.kinds],
        "rbf_errors": outcome.rbf_errors, "reached": bool(result.reached), "optimizer": result.method,
        "solve_ms": outcome.solve_ms, "k": int(setup.blender.k),
        "height_ranges": [list(h) for h in setup.heights if h is not None],
    }
    existing = bpy.data.actions.get(outcome.action_name)
    try:
        # Keyed: every bone that moves or leaves its rest pose (write_pose_action's choice).
        action = actions.write_pose_action(
            armature, setup.bridge, motion.rotations, translations, frames, name=outcome.action_name,
            root_bone=setup.skeleton.names[0], param_frame=param, metadata=meta, assign=True)
    except actions.ActionError as exc:
        raise TrainingError(str(exc)) from None
    # The bones left unkeyed stay at rest in the blend: put them there on the rig too, or
    # whatever pose they had would show through the bake.
    row = int(round(motion.param_index))
    setup.bridge.write_pose(armature, motion.rotations[row], translations[row])
    if existing is not None and existing.get(actions.PROP_PREFIX + BAKED_CLUSTER) is not None:
        # Re-baking a target replaces its previous bake everywhere it is used (NLA, other rigs).
        existing.user_remap(action)
        bpy.data.actions.remove(existing)
        action.name = outcome.action_name
    outcome.action_name = action.name
    outcome.write_ms = (time.perf_counter() - t_write) * 1000.0
    if verify:
        t_verify = time.perf_counter()
        previous = context.scene.frame_current
        verify_bake(context, setup, result, vector, param, outcome)
        if restore_frame:
            context.scene.frame_set(previous)
        outcome.verify_ms = (time.perf_counter() - t_verify) * 1000.0
        actions.set_metadata(action, {"baked_vs_solver_mm": outcome.residual_m * 1000.0,
                                      "blender_errors": outcome.blender_errors})
    if push_nla:
        push_to_nla(armature, action, f"DemoBlend {spec.name}")
    return outcome


def blended_motion(setup, result, name, frame_start):
    """The whole time-aligned blend of a result, from the examples it actually weights.

    Examples with zero weight add nothing to the blend nor to its timing (both are
    weighted means), so leaving them out gives the same motion for less sampling.
    """
    used = np.asarray(result.weights) > 1e-12
    return setup.blender.cluster.blend_motion(np.asarray(result.indices)[used], np.asarray(result.weights)[used],
                                              setup.fps, name, frame_start)


def verify_bake(context, setup, result, vector, param_frame, outcome):
    """Compare Blender's evaluated pose at `param_frame` with the solver's; fills `outcome`."""
    scene = context.scene
    scene.frame_set(param_frame)
    depsgraph = context.evaluated_depsgraph_get()
    evaluated = setup.armature.evaluated_get(depsgraph)
    pose = setup.param_pose(result)
    scale = setup.world_scale()
    worst_m, worst_deg = 0.0, 0.0
    for bone in set(setup.bones):
        matrix = evaluated.pose.bones[bone].matrix
        blender_position = np.array(matrix.translation)
        worst_m = max(worst_m, float(np.linalg.norm(blender_position - pose.position(bone))) * scale)
        q = matrix.to_3x3().normalized().to_quaternion()
        worst_deg = max(worst_deg, float(np.degrees(quat.angle_between(np.array(q), pose.rotation(bone)))))
    outcome.residual_m = worst_m
    outcome.rotation_residual_deg = worst_deg
    outcome.blender_errors = blender_constraint_errors(setup, evaluated, vector)


def blender_constraint_errors(setup, evaluated_armature, vector):
    """Each constraint's error measured on Blender's evaluated pose (world units)."""
    matrices = setup.bridge.pose_matrices(evaluated_armature)
    pose = WorldPose(setup.skeleton, matrices[:, :3, 3], quat.from_matrix(matrices[:, :3, :3]))
    return setup.world_errors(setup.blender.pose_errors(pose, vector))


def push_to_nla(armature, action, track_name):
    """Put `action` on the armature's NLA track `track_name` after its last strip; unassign it."""
    anim_data = armature.animation_data or armature.animation_data_create()
    track = anim_data.nla_tracks.get(track_name)
    if track is None:
        track = anim_data.nla_tracks.new()
        track.name = track_name
    start = int(action.frame_range[0])
    if len(track.strips):
        start = max(start, int(np.ceil(max(s.frame_end for s in track.strips))) + 1)
    strip = track.strips.new(action.name, start, action)
    if anim_data.action == action:
        anim_data.action = None  # as "Push Down": the NLA plays it now
    return strip
