"""The active example, shown: on its armature, in the Action Editor and on the Timeline.

The parameterization frame is the `param` pose marker of the example's Action (the one
truth, `actions.py`). The Action Editor shows and drags pose markers of the Action that is
assigned to the active object, so showing an example means assigning its Action to the
cluster's armature and turning "Show Pose Markers" on in the open Action Editors. The
Timeline only shows scene markers, so the scene marker `MIRROR_MARKER` mirrors the
active example's mark there (only a marker DemoBlend made itself, flagged on the scene:
a user's own marker of that name is left alone, and then the Timeline shows no mirror). `sync` keeps the two equal: the one that moved since the last
sync wins; a Timeline drag outside the trim is refused and snaps back. A marker drag
reaches no depsgraph handler, so a light UI timer (`watch_markers`) runs it, as do
depsgraph updates and every mark edit. Everything here is O(1) per call.
"""

import bpy
from bpy.app.handlers import persistent

from .. import actions, anim
from . import model

#: the scene marker that mirrors the active example's `param` pose marker on the Timeline
MIRROR_MARKER = actions.PARAM_MARKER

#: seconds between two looks at the markers while the UI runs (`watch_markers`)
WATCH_INTERVAL = 0.25

# Blender 4.5's Action Editor has its own `action` (5.x shows the active object's).
_EDITOR_HOLDS_ACTION = "action" in bpy.types.SpaceDopeSheetEditor.bl_rna.properties

# scene name -> (Action name, frame) as last shown: tells which of the two markers moved.
# Session state only (an edit made by an undo or a file load is taken from the Action).
_shown = {}


def show_active_example(scene, cluster=None):
    """Show the active example of `cluster` (default: the active one) if it is the active cluster.

    Assigns its Action (and slot) to the cluster's armature, turns pose markers on in open
    Action Editors and puts the Timeline mirror at its mark. No example, a missing one or
    an unmarked one: the mirror goes away. Returns the Action shown, or None.
    """
    if scene.library is not None:
        return None  # a linked scene is read-only
    active = model.active_cluster(scene)
    if cluster is not None and cluster != active:
        return None
    cluster = active
    example = model.active_example(cluster) if cluster is not None else None
    action = model.example_action(example) if example is not None else None
    if action is None:
        _remove_mirror(scene)
        return None
    armature = cluster.armature
    if armature is not None and armature.library is None:
        slot = model.object_slot(action, armature)
        if slot is not None and anim.assigned_slot(armature) != (action, slot):
            anim.assign(armature, action, slot)
    _show_in_action_editors(action, armature)
    _put_mirror(scene, action, actions.param_frame(action))
    return action


def sync(scene):
    """Make the Timeline mirror and the active example's `param` pose marker agree.

    Returns the parameterization frame after the sync (None: nothing is shown).
    """
    if scene.library is not None:
        return None
    action = model.active_action(scene)
    mirror = _mirror(scene)
    if action is None:
        if mirror is not None and scene.name_full in _shown:
            _remove_mirror(scene)
        return None
    marked = actions.param_frame(action)
    last_action, last_frame = _shown.get(scene.name_full, (None, None))
    if last_action != action.name_full or mirror is None or marked is None:
        _put_mirror(scene, action, marked)  # a new example, or edited while we did not look
        return marked
    if mirror.frame != last_frame and marked == last_frame:
        # dragged on the Timeline: move the example's mark, or snap back if the trim forbids it
        try:
            marked = actions.set_param_frame(action, mirror.frame)
        except actions.ActionError:
            pass
    _put_mirror(scene, action, marked)
    return marked


def _mirror(scene):
    """The Timeline mirror, if DemoBlend made it (None: there is none, or the user owns the name)."""
    marker = scene.timeline_markers.get(MIRROR_MARKER)
    if marker is None and scene.demoblend.timeline_mirror_owned:
        scene.demoblend.timeline_mirror_owned = False  # deleted by the user
    return marker if scene.demoblend.timeline_mirror_owned else None


def _put_mirror(scene, action, frame):
    if frame is None:
        _remove_mirror(scene)
        return
    mirror = _mirror(scene)
    if mirror is None:
        if scene.timeline_markers.get(MIRROR_MARKER) is not None:
            return  # the user's own marker of that name: never moved
        mirror = scene.timeline_markers.new(MIRROR_MARKER, frame=frame)
        scene.demoblend.timeline_mirror_owned = True
    elif mirror.frame != frame:
        mirror.frame = frame
    _shown[scene.name_full] = (action.name_full, frame)


def _remove_mirror(scene):
    mirror = _mirror(scene)
    if mirror is not None:
        scene.timeline_markers.remove(mirror)
        scene.demoblend.timeline_mirror_owned = False
    _shown.pop(scene.name_full, None)


def _show_in_action_editors(action, armature):
    """Pose markers on in every open Action Editor; on 4.5, whose Action Editor holds its own
    `action`, that one too when it shows the armature (setting it assigns to the active object)."""
    window_manager = bpy.context.window_manager
    for window in (window_manager.windows if window_manager else ()):
        shows_armature = armature is not None and window.view_layer.objects.active == armature
        for area in window.screen.areas:
            if area.type != "DOPESHEET_EDITOR":
                continue
            space = area.spaces.active
            if space.mode != "ACTION":
                continue
            if not space.show_pose_markers:
                space.show_pose_markers = True
            if shows_armature and _EDITOR_HOLDS_ACTION and space.action != action:
                space.action = action


def watch_markers():
    """Sync the scene of every window; the UI runs it every WATCH_INTERVAL seconds.

    Dragging a marker tags nothing for the depsgraph, so no handler sees it: a cheap timer
    does (an O(1) `sync` per window). Returns the interval, as `bpy.app.timers` wants.
    """
    window_manager = bpy.context.window_manager
    for window in (window_manager.windows if window_manager else ()):
        scene = window.scene
        if scene is not None and scene.demoblend.clusters:
            sync(scene)
    return WATCH_INTERVAL


@persistent
def _depsgraph_update_post(scene, _depsgraph=None):
    # edits that do reach the depsgraph (undo, scripts) are synced at once
    if scene.demoblend.clusters:
        sync(scene)


def forget():
    """Drop what was last shown (a file was loaded: its Actions are the truth)."""
    _shown.clear()


def register():
    bpy.app.handlers.depsgraph_update_post.append(_depsgraph_update_post)
    if not bpy.app.background:  # no timers run there; scripts and tests call sync()
        bpy.app.timers.register(watch_markers, first_interval=WATCH_INTERVAL, persistent=True)


def unregister():
    if bpy.app.timers.is_registered(watch_markers):
        bpy.app.timers.unregister(watch_markers)
    if _depsgraph_update_post in bpy.app.handlers.depsgraph_update_post:
        bpy.app.handlers.depsgraph_update_post.remove(_depsgraph_update_post)
    _shown.clear()
