"""Upgrades DemoBlend data saved by older versions, once per file load (idempotent)."""

import bpy
from bpy.app.handlers import persistent

SCHEMA_VERSION = 1

# (version reached, function(scene)) in order; each step runs only on scenes older than it.
_STEPS = []


def upgrade_scene(scene):
    """Bring one scene's DemoBlend settings to SCHEMA_VERSION; returns the steps applied."""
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
    for scene in bpy.data.scenes:
        upgrade_scene(scene)


def register():
    bpy.app.handlers.load_post.append(_load_post)


def unregister():
    if _load_post in bpy.app.handlers.load_post:
        bpy.app.handlers.load_post.remove(_load_post)
