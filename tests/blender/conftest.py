"""The Blender test harness: DemoBlend installed the way Blender loads it.

Once per session: user resources in a temporary folder (no real configuration is touched),
factory settings, a throwaway user extension repository holding this source tree as
`demoblend`, and the extension enabled as `bl_ext.<repo>.demoblend`. Before every test:
`read_homefile(use_empty=True)`, which keeps the extension enabled.
"""

import pathlib
import shutil
import sys
import tempfile

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from conftest_paths import PACKAGE, REPO_MODULE  # noqa: E402

from sample_rigs import headless  # noqa: E402  (tests/conftest.py put the repo root on sys.path)

# Blender reads this when bpy is first imported, so it must be set before that import.
_USER_RESOURCES = headless.isolate_user_resources()

import bpy  # noqa: E402
import addon_utils  # noqa: E402


def _raise(exc):
    raise exc


@pytest.fixture(scope="session")
def extension():
    """The enabled extension's package module (`bl_ext.demoblend_test.demoblend`)."""
    package, repo_dir = headless.enable_from_source(REPO_MODULE)
    assert package == PACKAGE
    yield sys.modules[PACKAGE]
    addon_utils.disable(PACKAGE, default_set=True)
    shutil.rmtree(repo_dir, ignore_errors=True)
    shutil.rmtree(_USER_RESOURCES, ignore_errors=True)


@pytest.fixture(autouse=True)
def empty_scene(extension):
    """Every test starts from an empty file with the extension enabled."""
    bpy.ops.wm.read_homefile(use_empty=True)
    yield bpy.context


@pytest.fixture
def sample_rig(extension, empty_scene):
    """The sample humanoid, added by its operator as a user would."""
    result = bpy.ops.demoblend.sample_rig_add()
    assert result == {"FINISHED"}
    return bpy.context.view_layer.objects.active


@pytest.fixture
def rigify_metarig(extension, empty_scene):
    """Rigify's 159-bone human metarig (Rigify ships with Blender)."""
    addon_utils.enable("rigify", default_set=True, handle_error=_raise)
    bpy.ops.object.armature_human_metarig_add()
    return bpy.context.view_layer.objects.active


@pytest.fixture(scope="session")
def rigify_generated_file(extension, tmp_path_factory):
    """A .blend holding the rig Rigify generates from its human metarig (generated once per
    session, ~6 s; tests open it with `open_mainfile`)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    addon_utils.enable("rigify", default_set=True, handle_error=_raise)
    bpy.ops.object.armature_human_metarig_add()
    assert bpy.ops.pose.rigify_generate() == {"FINISHED"}
    path = tmp_path_factory.mktemp("rigify") / "generated.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    return path


@pytest.fixture
def ext(extension):
    """Import an extension submodule by dotted name: ext("demoblend_addon.rig")."""
    import importlib

    return lambda name: importlib.import_module(f"{extension.__name__}.{name}")
