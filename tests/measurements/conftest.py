"""The Blender harness of the measurement tests: DemoBlend enabled the way Blender loads it.

When the Blender tests run in the same session, their harness (tests/blender/conftest.py)
has already isolated the user resources and enabled the extension from a throwaway user
repository: that session is reused, since one process holds one Blender. Run alone, the
same is set up here (user resources in a temporary folder, factory settings, the source
tree linked as a user extension). Every test starts from an empty file.
"""

import shutil
import sys

import pytest

from sample_rigs import headless  # tests/conftest.py put the repository root on sys.path

if "bpy" not in sys.modules:  # Blender reads this when bpy is first imported
    _USER_RESOURCES = headless.isolate_user_resources()
else:
    _USER_RESOURCES = None

import bpy  # noqa: E402
import addon_utils  # noqa: E402  (importable once bpy is)

BLENDER_TESTS_PACKAGE = "bl_ext.demoblend_test.demoblend"   # tests/blender/conftest_paths.py
OWN_REPO_MODULE = "demoblend_measurements"


@pytest.fixture(scope="session")
def extension():
    """The enabled extension's package module."""
    if BLENDER_TESTS_PACKAGE in bpy.context.preferences.addons and BLENDER_TESTS_PACKAGE in sys.modules:
        yield sys.modules[BLENDER_TESTS_PACKAGE]
        return
    package, repo_dir = headless.enable_from_source(OWN_REPO_MODULE)
    yield sys.modules[package]
    addon_utils.disable(package, default_set=True)
    shutil.rmtree(repo_dir, ignore_errors=True)
    if _USER_RESOURCES:
        shutil.rmtree(_USER_RESOURCES, ignore_errors=True)


@pytest.fixture(autouse=True)
def empty_scene(extension):
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.render.fps = 30
    yield bpy.context
