"""Build the extension zip with Blender's own tool and install it as "Install from Disk" does.

Runs in a fresh Blender process (its own user resources), so the symlinked extension of
the other Blender tests is not in the way. The wheels are left out of this build (they are
~200 MB and `make build` checks them); everything else is the real package.
"""

import json
import pathlib
import re
import shutil
import subprocess
import sys
import tomllib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]

_INSTALL = r'''
import json, os, sys, tempfile
os.environ["BLENDER_USER_RESOURCES"] = tempfile.mkdtemp()
import bpy, addon_utils
bpy.ops.wm.read_factory_settings(use_empty=True)
repo_dir = tempfile.mkdtemp()
bpy.context.preferences.extensions.repos.new(name="Disk", module="disk", custom_directory=repo_dir, source="USER")
result = bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="disk", enable_on_install=True)
bpy.ops.wm.read_homefile(use_empty=True)
added = bpy.ops.demoblend.sample_rig_add()
print("RESULT" + json.dumps({
    "install": sorted(result),
    "enabled": addon_utils.check("bl_ext.disk.demoblend"),
    "files": sorted(os.listdir(os.path.join(repo_dir, "demoblend"))),
    "added": sorted(added),
    "bones": len(bpy.context.view_layer.objects.active.data.bones),
}))
sys.stdout.flush()
os._exit(0)
'''


def _blender_ext():
    try:
        import bpy
    except ImportError:
        pytest.skip("needs the bpy wheel, which carries blender_ext.py")
    return pathlib.Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"


def test_build_and_install_from_disk(tmp_path):
    tool = _blender_ext()
    source = tmp_path / "src"
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(
        ".git", ".venv", "out", "dist", "wheels", "__pycache__", ".hypothesis"))
    manifest_path = source / "blender_manifest.toml"
    text = re.sub(r"(?ms)^wheels = \[.*?\]\n", "", manifest_path.read_text())
    manifest_path.write_text(text)
    manifest = tomllib.loads(text)
    dist = tmp_path / "dist"
    dist.mkdir()
    build = subprocess.run([sys.executable, str(tool), "build", "--source-dir", str(source),
                            "--output-dir", str(dist)], capture_output=True, text=True, timeout=300)
    assert build.returncode == 0, build.stdout + build.stderr
    zip_path = dist / f"demoblend-{manifest['version']}.zip"
    assert zip_path.exists(), build.stdout

    run = subprocess.run([sys.executable, "-c", _INSTALL, str(zip_path)], capture_output=True, text=True, timeout=300)
    line = next((l for l in run.stdout.splitlines() if l.startswith("RESULT")), None)
    assert line, run.stdout + run.stderr
    result = json.loads(line[len("RESULT"):])
    assert result["install"] == ["FINISHED"]
    assert result["enabled"] == [True, True]
    assert "blender_manifest.toml" in result["files"] and "solver" in result["files"]
    assert "tests" not in result["files"] and ".venv" not in result["files"]
    assert result["added"] == ["FINISHED"] and result["bones"] == 52
