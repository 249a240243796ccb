"""Bounded accessors and edits over the Scene's clusters (CLUSTERS_SCHEMA.md).

Operators, controller commands and the training phase go through these functions, never
through raw collection indices: each edit checks its input first and raises
`ClusterError` (a message for the user) before anything is changed. An example whose
Action was deleted, or whose linked library is gone, is *missing*: it is listed, never
used, and can be removed. Per-Action data (the `param` marker, the trim) goes through
`actions.py`; the active example is shown by `display.show_active_example`.
"""

import re

import bpy

from ...solver.errors import SolverError
from .. import actions, bone_map
from .properties import GESTURE_ITEMS

GESTURES = tuple(item[0] for item in GESTURE_ITEMS)
#: the constraint set `add_cluster` gives each gesture: (kind, {property: value})
DEFAULT_CONSTRAINTS = {
    "POINTING": (("POINTING", {}),),
    "POURING": (("PLANAR", {}), ("HEIGHT_RANGE", {"height_low": 0.05, "height_high": 0.25})),
    "REACHING": (("POSITION", {}),),
    "CUSTOM": (("POSITION", {}),),
}
DEFAULT_EFFECTOR = "hand.R"
POINTING_EFFECTOR = "index_03.R"
#: the settings a duplicate copies and a library carries (besides examples and constraints)
CLUSTER_SETTINGS = ("gesture", "effector_role", "k", "sigma", "optimizer", "common_start")
CONSTRAINT_SETTINGS = ("kind", "role", "priority", "height_low", "height_high", "axis")
MIN_EXAMPLES = 2
_POSE_BONE_PATH = re.compile(r'^pose\.bones\["((?:[^"\\]|\\.)*)"\]')


class ClusterError(SolverError):
    """A cluster edit that cannot be done as asked (the message says why; nothing changed)."""


# ---------------------------------------------------------------------------------------
# Reading
# ---------------------------------------------------------------------------------------


def clusters(scene):
    """The Scene's cluster collection."""
    return scene.demoblend.clusters


def active_cluster(scene):
    """The active cluster of `scene`, or None when there is none."""
    settings = scene.demoblend
    index = settings.active_cluster_index
    return settings.clusters[index] if 0 <= index < len(settings.clusters) else None


def find_cluster(scene, name):
    """The cluster called `name` in `scene`, or None."""
    return scene.demoblend.clusters.get(name)


def cluster_index(scene, cluster):
    """Position of `cluster` in the Scene's collection (ClusterError if it is not there)."""
    for index, candidate in enumerate(scene.demoblend.clusters):
        if candidate == cluster:
            return index
    raise ClusterError(f"'{cluster.name}' is not a cluster of scene '{scene.name}'")


def active_example(cluster):
    """The active example of `cluster` (an example item), or None when it has none."""
    index = cluster.active_example_index
    return cluster.examples[index] if 0 <= index < len(cluster.examples) else None


def active_action(scene):
    """The Action of the active example of the active cluster, or None (none, or missing)."""
    cluster = active_cluster(scene)
    example = active_example(cluster) if cluster is not None else None
    return example_action(example) if example is not None else None


def example_action(example):
    """The example's Action, or None when it is missing (deleted, or its library is gone)."""
    action = example.action
    if action is None or getattr(action, "is_missing", False):
        return None
    return action


def example_actions(cluster):
    """[(example, Action or None)] in the cluster's order; None marks a missing example."""
    return [(example, example_action(example)) for example in cluster.examples]


def missing_count(cluster):
    """How many examples of `cluster` are missing."""
    return sum(1 for _example, action in example_actions(cluster) if action is None)


def animated_bones(action):
    """Names of the pose bones the Action's F-curves animate (every slot), as a set."""
    from .. import anim

    names = set()
    for slot in action.slots:
        bag = anim.channelbag(action, slot)
        for fcurve in (bag.fcurves if bag is not None else ()):
            match = _POSE_BONE_PATH.match(fcurve.data_path)
            if match:
                names.add(match.group(1).replace('\\"', '"').replace("\\\\", "\\"))
    return names


def object_slot(action, obj):
    """The slot of `action` that `obj` would play: its own, else the only Object slot; or None."""
    candidates = [slot for slot in action.slots if slot.target_id_type == "OBJECT"]
    for slot in candidates:
        if slot.identifier == "OB" + obj.name:
            return slot
    anim_data = obj.animation_data
    last = anim_data.last_slot_identifier if anim_data is not None else ""
    for slot in candidates:
        if last and slot.identifier == last:
            return slot
    return candidates[0] if len(candidates) == 1 else None


def action_problem(action, armature):
    """None if `action` can be an example on `armature`, else a user message why not."""
    if action is None:
        return "the example's Action is missing"
    if armature is None or armature.type != "ARMATURE":
        return "the cluster has no armature"
    if object_slot(action, armature) is None:
        return f"Action '{action.name}' has no slot an object can play"
    bones = animated_bones(action)
    if not bones:
        return f"Action '{action.name}' animates no bones"
    unknown = bones.difference(armature.data.bones.keys())
    if unknown:
        sample = ", ".join(sorted(unknown)[:3])
        return (f"Action '{action.name}' animates {len(unknown)} bones armature '{armature.name}' "
                f"does not have ({sample}{', ...' if len(unknown) > 3 else ''}): it is from another armature")
    return None


def valid_examples(cluster):
    """Actions of `cluster` that exist, are marked and fit its armature, in order."""
    return [action for _example, action in example_actions(cluster)
            if action is not None and actions.param_frame(action) is not None
            and action_problem(action, cluster.armature) is None]


def cluster_problem(cluster):
    """None when `cluster` can be trained, else a user message why not."""
    if cluster.armature is None:
        return f"cluster '{cluster.name}' has no armature"
    present = [action for _example, action in example_actions(cluster) if action is not None]
    for action in present:
        problem = action_problem(action, cluster.armature)
        if problem:
            return f"cluster '{cluster.name}': {problem}"
    unmarked = [action.name for action in present if actions.param_frame(action) is None]
    if unmarked:
        return (f"cluster '{cluster.name}': {len(unmarked)} examples have no parameterization frame "
                f"({', '.join(unmarked[:3])}{', ...' if len(unmarked) > 3 else ''}): mark them")
    if len(present) < MIN_EXAMPLES:
        missing = missing_count(cluster)
        extra = f" ({missing} missing)" if missing else ""
        return f"cluster '{cluster.name}' has {len(present)} usable examples{extra}; it needs at least {MIN_EXAMPLES}"
    if cluster.k > len(present):
        return f"cluster '{cluster.name}': k = {cluster.k} is more than its {len(present)} examples"
    return None


# ---------------------------------------------------------------------------------------
# Clusters
# ---------------------------------------------------------------------------------------


def checked_name(scene, name, *, exclude=None):
    """`name` stripped, refused when empty or already used by another cluster of `scene`."""
    name = (name or "").strip()
    if not name:
        raise ClusterError("a cluster needs a name")
    other = find_cluster(scene, name)
    if other is not None and other != exclude:
        raise ClusterError(f"there is already a cluster named '{name}'")
    return name


def unique_name(scene, base):
    """`base`, or `base.001`, `base.002` ... : the first name no cluster of `scene` uses."""
    base = (base or "Cluster").strip() or "Cluster"
    if find_cluster(scene, base) is None:
        return base
    for n in range(1, 10000):
        candidate = f"{base}.{n:03d}"
        if find_cluster(scene, candidate) is None:
            return candidate
    raise ClusterError(f"too many clusters named '{base}'")


def default_effector(gesture, armature):
    """The effector role a new cluster gets: the index fingertip for pointing when mapped."""
    if gesture == "POINTING" and armature is not None and bone_map.has_bone_map(armature):
        if bone_map.read(armature).get(POINTING_EFFECTOR):
            return POINTING_EFFECTOR
    return DEFAULT_EFFECTOR


def set_default_constraints(cluster):
    """Replace the cluster's constraints by its gesture's default set."""
    cluster.constraints.clear()
    for kind, values in DEFAULT_CONSTRAINTS[cluster.gesture]:
        constraint = cluster.constraints.add()
        constraint.kind = kind
        for key, value in values.items():
            setattr(constraint, key, value)


def add_cluster(scene, name, gesture="REACHING", armature=None, *, make_active=True):
    """A new empty cluster with its gesture's defaults; returns it.

    ClusterError for an empty or taken name, an unknown gesture or a non-armature.
    """
    name = checked_name(scene, name)
    if gesture not in GESTURES:
        raise ClusterError(f"'{gesture}' is not a gesture ({', '.join(GESTURES)})")
    if armature is not None and armature.type != "ARMATURE":
        raise ClusterError(f"'{armature.name}' is not an armature")
    settings = scene.demoblend
    cluster = settings.clusters.add()
    cluster.name = name
    cluster.gesture = gesture
    cluster.armature = armature
    cluster.effector_role = default_effector(gesture, armature)
    set_default_constraints(cluster)
    if make_active:
        settings.active_cluster_index = len(settings.clusters) - 1
    return cluster


def ensure_cluster(scene, name, gesture="REACHING", armature=None):
    """The cluster `name` of `scene`, made (and made active) if it does not exist yet."""
    return find_cluster(scene, name) or add_cluster(scene, name, gesture, armature)


def rename_cluster(scene, cluster, name):
    """Rename `cluster` (ClusterError when the name is empty or another cluster has it)."""
    cluster.name = checked_name(scene, name, exclude=cluster)
    return cluster.name


def remove_cluster(scene, cluster):
    """Remove `cluster` (its Actions stay in the file); the next one becomes active."""
    settings = scene.demoblend
    index = cluster_index(scene, cluster)
    settings.clusters.remove(index)
    settings.active_cluster_index = index_after_removal(settings.active_cluster_index, index, len(settings.clusters))


def index_after_removal(active, removed, remaining):
    """The active index once item `removed` is gone: the same item stays active (one lower when
    an item before it went), the next one when the active item itself went."""
    if removed < active:
        active -= 1
    return max(0, min(active, remaining - 1))


def set_active_cluster(scene, cluster):
    """Make `cluster` the active one (shows its active example)."""
    scene.demoblend.active_cluster_index = cluster_index(scene, cluster)
    return cluster


def copy_settings(source, target):
    """Copy a cluster's settings and constraints (not name, armature or examples) onto `target`."""
    for key in CLUSTER_SETTINGS:
        setattr(target, key, getattr(source, key))
    target.constraints.clear()
    for constraint in source.constraints:
        copy = target.constraints.add()
        for key in CONSTRAINT_SETTINGS:
            setattr(copy, key, getattr(constraint, key))


def duplicate_cluster(scene, cluster, name=""):
    """A new active cluster with the settings and the same example Actions as `cluster`."""
    name = checked_name(scene, name) if name else unique_name(scene, cluster.name)
    copy = add_cluster(scene, name, cluster.gesture, cluster.armature, make_active=False)
    copy_settings(cluster, copy)
    for example in cluster.examples:
        copy.examples.add().action = example.action
    copy.active_example_index = cluster.active_example_index
    set_active_cluster(scene, copy)
    return copy


# ---------------------------------------------------------------------------------------
# Examples
# ---------------------------------------------------------------------------------------


def add_example(cluster, action, *, armature=None, make_active=True):
    """Add `action` as an example of `cluster` (it keeps a fake user); returns the example.

    A cluster without an armature adopts `armature` (checked first). Refused with
    ClusterError: no armature, a missing Action, one already in the cluster, one that
    animates bones the armature lacks (from another armature).
    """
    if action is None:
        raise ClusterError("there is no Action to add")
    target = cluster.armature or armature
    if target is None:
        raise ClusterError(f"cluster '{cluster.name}' has no armature: set one first")
    if any(example.action == action for example in cluster.examples):
        raise ClusterError(f"'{action.name}' is already an example of cluster '{cluster.name}'")
    problem = action_problem(action, target)
    if problem:
        raise ClusterError(problem)
    if cluster.armature is None:
        cluster.armature = target
    action.use_fake_user = True
    example = cluster.examples.add()
    example.action = action
    if make_active:
        cluster.active_example_index = len(cluster.examples) - 1
    return example


def remove_example(cluster, index, *, delete_action=False):
    """Remove example `index` of `cluster`; returns the name of a deleted Action, else None.

    With `delete_action` the Action is deleted too, unless an example of another cluster
    (of any scene) still uses it.
    """
    if not 0 <= index < len(cluster.examples):
        raise ClusterError(f"cluster '{cluster.name}' has no example {index + 1}")
    action = example_action(cluster.examples[index])
    cluster.examples.remove(index)
    cluster.active_example_index = index_after_removal(cluster.active_example_index, index, len(cluster.examples))
    if not delete_action or action is None or action.library is not None:
        return None
    if any(example.action == action for scene in bpy.data.scenes if scene.library is None
           for other in scene.demoblend.clusters for example in other.examples):
        return None
    name = action.name
    bpy.data.actions.remove(action)
    return name


def remove_missing_examples(cluster):
    """Drop every missing example of `cluster`; returns how many were dropped."""
    missing = [i for i, (_example, action) in enumerate(example_actions(cluster)) if action is None]
    for index in reversed(missing):
        remove_example(cluster, index)
    return len(missing)


def step_example(cluster, step):
    """Make the example `step` places after (negative: before) the active one active, wrapping.

    Returns the new active example (ClusterError on an empty cluster).
    """
    count = len(cluster.examples)
    if count == 0:
        raise ClusterError(f"cluster '{cluster.name}' has no examples")
    cluster.active_example_index = (cluster.active_example_index + int(step)) % count
    return cluster.examples[cluster.active_example_index]


def require_active_action(cluster):
    """The Action of the cluster's active example (ClusterError: no examples / missing)."""
    example = active_example(cluster)
    if example is None:
        raise ClusterError(f"cluster '{cluster.name}' has no examples")
    action = example_action(example)
    if action is None:
        raise ClusterError(f"the active example of cluster '{cluster.name}' is missing: remove it")
    return action


def mark_param(cluster, frame):
    """Put the active example's parameterization frame at `frame`; returns the frame."""
    action = require_active_action(cluster)
    return _edit_shown(cluster, actions.set_param_frame, action, frame)


def nudge_param(cluster, frames):
    """Move the active example's parameterization frame by `frames`; returns the new frame."""
    action = require_active_action(cluster)
    marked = actions.param_frame(action)
    if marked is None:
        raise ClusterError(f"'{action.name}' has no parameterization frame to nudge: mark it first")
    return _edit_shown(cluster, actions.set_param_frame, action, marked + int(frames))


def set_trim(cluster, start=None, end=None):
    """Set the active example's trim (None keeps that end); returns (start, end)."""
    action = require_active_action(cluster)
    return _edit_shown(cluster, actions.set_trim, action, start, end)


def _edit_shown(cluster, function, *args):
    """Run an `actions` edit of the active example, then update what the Timeline shows."""
    from . import display  # display builds on this module

    try:
        result = function(*args)
    except actions.ActionError as exc:
        raise ClusterError(str(exc)) from None
    display.sync(cluster.id_data)
    return result


# ---------------------------------------------------------------------------------------
# Recorded takes
# ---------------------------------------------------------------------------------------


def gesture_of(kind):
    """The gesture a take's header `kind` names ('pointing' -> 'POINTING'); 'CUSTOM' otherwise."""
    gesture = str(kind or "").strip().upper()
    return gesture if gesture in GESTURES else "CUSTOM"


def add_recorded_example(scene, action, armature, cluster_name="", gesture="CUSTOM"):
    """Make a just-recorded take's `action` (on `armature`) an example; -> (cluster, created).

    Into the cluster `cluster_name` (made, with `gesture`, and made active when missing),
    or with '' into the active cluster; (None, False) when '' and there is none.
    ClusterError, with nothing changed, when the cluster is on another armature or the
    Action does not fit it.
    """
    created, active_before = False, scene.demoblend.active_cluster_index
    if cluster_name:
        cluster = find_cluster(scene, cluster_name)
        if cluster is None:
            cluster = add_cluster(scene, cluster_name, gesture_of(gesture), armature)
            created = True
    else:
        cluster = active_cluster(scene)
        if cluster is None:
            return None, False
    if cluster.armature is not None and cluster.armature != armature:
        raise ClusterError(f"cluster '{cluster.name}' is on armature '{cluster.armature.name}', "
                           f"the take was recorded on '{armature.name}'")
    try:
        add_example(cluster, action, armature=armature)
    except ClusterError:
        if created:
            remove_cluster(scene, cluster)
            scene.demoblend.active_cluster_index = active_before
        raise
    return cluster, created
