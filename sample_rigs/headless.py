"""Run DemoBlend in a headless `bpy` process the way Blender loads it: a pipeline's set-up.

`enable_from_source()` makes a throwaway user extension repository holding this source
tree as `demoblend` and enables it as `bl_ext.<repo>.demoblend`, after pointing Blender's
user resources at a temporary folder so no real configuration is read or written. The
test harness and the demo both start this way. Call it before anything imports bpy.
"""

import os
import pathlib
import tempfile

ROOT = pathlib.Path(__file__).resolve().parents[1]


def isolate_user_resources():
    """Point BLENDER_USER_RESOURCES at a fresh temporary folder (before bpy is imported)."""
    path = tempfile.mkdtemp(prefix="demoblend-user-")
    os.environ["BLENDER_USER_RESOURCES"] = path
    return path


def enable_from_source(repo_module="demoblend_local", source=ROOT):
    """Factory settings, a user repository with `source` linked as `demoblend`, enabled.

    Returns (package name, repository folder).
    """
    import addon_utils
    import bpy

    def _raise(exc):
        raise exc

    bpy.ops.wm.read_factory_settings(use_empty=True)
    repo_dir = pathlib.Path(tempfile.mkdtemp(prefix="demoblend-repo-"))
    (repo_dir / "demoblend").symlink_to(pathlib.Path(source).resolve(), target_is_directory=True)
    bpy.context.preferences.extensions.repos.new(
        name="DemoBlend", module=repo_module, custom_directory=str(repo_dir), source="USER")
    package = f"bl_ext.{repo_module}.demoblend"
    addon_utils.enable(package, default_set=True, handle_error=_raise)
    return package, repo_dir
