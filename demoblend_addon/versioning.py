"""Upgrades DemoBlend data saved by older versions, once per file load (idempotent).

After the upgrade each scene's active cluster example is shown again on the Timeline
(`clusters.display`). Linked scenes (a scene linked from another file) are read-only and
left as their own file saved them.
"""

import bpy
from bpy.app.handlers import persistent

from .clusters import display, model

SCHEMA_VERSION = 2


def _repair_clusters(scene):
    """Version 2 (clusters): every cluster has a constraint set, example Actions keep a fake
    user, the active indices point inside their collections. Safe to run on any scene."""
    settings = scene.demoblend
    for cluster in settings.clusters:
        if not cluster.constraints:
            model.set_default_constraints(cluster)
        for _example, action in model.example_actions(cluster):
            if action is not None and action.library is None and not action.use_fake_user:
                action.use_fake_user = True
        last = max(len(cluster.examples) - 1, 0)
        if cluster.active_example_index > last:
            cluster.active_example_index = last
    last = max(len(settings.clusters) - 1, 0)
    if settings.active_cluster_index > last:
        settings.active_cluster_index = last


# (version reached, function(scene)) in order; each step runs only on scenes older than it.
_STEPS = [(2, _repair_clusters)]


def upgrade_scene(scene):
    """Bring one scene's DemoBlend settings to SCHEMA_VERSION; returns the steps applied."""
    if scene.library is not None:
        return 0
    settings = scene.demoblend
    applied = 0
    for version, step in _STEPS:
        if settings.schema_version < version:
            step(scene)
            settings.schema_version = version
            applied += 1
    if settings.schema_version < SCHEMA_VERSION:
        settings.schema_version = SCHEMA_VERSION
    return applied


@persistent
def _load_post(_filepath=""):
    display.forget()
    for scene in bpy.data.scenes:
        upgrade_scene(scene)
        if scene.library is None and scene.demoblend.clusters:
            display.sync(scene)


def register():
    bpy.app.handlers.load_post.append(_load_post)
    display.register()


def unregister():
    display.unregister()
    if _load_post in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_load_post)
