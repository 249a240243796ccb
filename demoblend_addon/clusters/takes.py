"""Recorded takes become examples: the capture session's one hook into the clusters.

When the live session (or a take file processed headless) has written a take's Action,
`take_recorded` adds it to a cluster: the one the session's config names
(`SessionConfig.cluster`, made with `cluster_gesture` when missing: a take file fills the
cluster named after it), or with '' the active cluster (none: the take stays an Action).
The example is the Action itself, so its `param` marker (the B press, at the press's
sample time) and its trim (the A ... A span) are the example's. The controller confirms
a new example with a short rumble. `forget_examples` undoes what a session added (a take
file whose processing failed leaves the clusters as they were).
"""

import weakref

import bpy

from . import controller, model

# session -> [(cluster name, Action name, cluster made for it)], in order
_added = weakref.WeakKeyDictionary()


def take_recorded(session, action):
    """Make the take `action` just written by `session` an example; returns the cluster or None.

    A take that cannot join its cluster (another armature) is kept as an Action, with a
    warning; it never stops the recording.
    """
    target = session.config.cluster
    obj = session.object
    if target is None or obj is None:
        return None
    try:
        cluster, created = model.add_recorded_example(bpy.context.scene, action, obj, target,
                                                      session.config.cluster_gesture)
    except model.ClusterError as exc:
        session.report("WARNING", f"'{action.name}' is kept as an Action, not as an example: {exc}")
        return None
    if cluster is None:
        return None
    _added.setdefault(session, []).append((cluster.name, action.name, created))
    session.report("INFO", f"'{action.name}' is example {len(cluster.examples)} of cluster '{cluster.name}'"
                           + (" (new cluster)" if created else ""))
    controller.confirm(session)
    return cluster


def examples_added(session):
    """[(cluster name, Action name)] the takes of `session` were added as, in order."""
    return [(cluster, action) for cluster, action, _created in _added.get(session, ())]


def forget_examples(session):
    """Remove the examples `session` added (and the clusters it made for them), newest first."""
    scene = bpy.context.scene
    for cluster_name, action_name, created in reversed(_added.pop(session, [])):
        cluster = model.find_cluster(scene, cluster_name)
        if cluster is None:
            continue
        for index in reversed(range(len(cluster.examples))):
            action = cluster.examples[index].action
            if action is not None and action.name == action_name:
                model.remove_example(cluster, index)
                break
        if created and not cluster.examples:
            model.remove_cluster(scene, cluster)
