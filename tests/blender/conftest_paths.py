"""Names the Blender tests share (importable from test modules, unlike conftest.py)."""

REPO_MODULE = "demoblend_test"
PACKAGE = f"bl_ext.{REPO_MODULE}.demoblend"
