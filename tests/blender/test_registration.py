"""Enable / disable / enable and Reload Scripts leave nothing stale behind."""

import sys

import addon_utils
import bpy

from conftest_paths import PACKAGE


def _footprint():
    """Everything DemoBlend can leave in Blender: classes, properties, handlers, keymaps, menus."""
    classes = sorted(n for n in dir(bpy.types) if n.startswith("DEMOBLEND_"))
    props = sorted(
        f"{t}.{name}" for t in ("Scene", "Object", "Armature", "Action", "WindowManager")
        for name in ("demoblend", "demoblend_bone_map", "demoblend_capture", "demoblend_calibration")
        if hasattr(getattr(bpy.types, t), name))
    handlers = sorted(
        f"{kind}:{fn.__module__}.{fn.__name__}"
        for kind in dir(bpy.app.handlers) if not kind.startswith("_")
        for fn in (getattr(bpy.app.handlers, kind) if isinstance(getattr(bpy.app.handlers, kind), list) else [])
        if getattr(fn, "__module__", "").startswith(PACKAGE))
    keymap_items = sorted(
        f"{km.name}:{kmi.idname}"
        for km in bpy.context.window_manager.keyconfigs.addon.keymaps
        for kmi in km.keymap_items if kmi.idname.startswith("demoblend."))
    menus = sorted(
        f"{menu}:{fn.__module__}"
        for menu in ("VIEW3D_MT_armature_add",)
        for fn in getattr(bpy.types, menu)._dyn_ui_initialize()
        if getattr(fn, "__module__", "").startswith(PACKAGE))
    return {"classes": classes, "props": props, "handlers": handlers, "keymaps": keymap_items, "menus": menus}


def test_disable_removes_everything_and_enable_restores_it(extension):
    enabled = _footprint()
    assert "DEMOBLEND_PT_main" in enabled["classes"]
    assert "DEMOBLEND_OT_sample_rig_add" in enabled["classes"]
    assert "Scene.demoblend" in enabled["props"]
    assert "Armature.demoblend_bone_map" in enabled["props"]
    assert enabled["handlers"], "the versioning load_post handler is registered"
    assert enabled["menus"], "the Add > Armature entry is registered"
    try:
        addon_utils.disable(PACKAGE, default_set=True)
        assert _footprint() == {"classes": [], "props": [], "handlers": [], "keymaps": [], "menus": []}
    finally:
        addon_utils.enable(PACKAGE, default_set=True, handle_error=lambda e: (_ for _ in ()).throw(e))
    assert _footprint() == enabled
    # and the re-enabled extension works
    assert bpy.ops.demoblend.sample_rig_add() == {"FINISHED"}


def test_reload_scripts_reloads_the_code(extension):
    before = _footprint()
    old_module = sys.modules[f"{PACKAGE}.operators.rig"]
    # What the Reload Scripts operator runs (the operator itself defers it to the event
    # loop, which background mode does not run).
    bpy.utils.load_scripts(reload_scripts=True)
    new_module = sys.modules[f"{PACKAGE}.operators.rig"]
    assert new_module is not old_module, "Reload Scripts must load the code anew"
    assert _footprint() == before
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.demoblend.sample_rig_add() == {"FINISHED"}


def test_sidebar_tab_is_demoblend(extension):
    panel = bpy.types.DEMOBLEND_PT_main
    assert (panel.bl_space_type, panel.bl_region_type, panel.bl_category) == ("VIEW_3D", "UI", "DemoBlend")
