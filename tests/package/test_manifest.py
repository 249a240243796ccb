"""The manifest passes Blender's own validator, and says what the design promises."""

import pathlib
import subprocess
import sys
import tomllib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _blender_ext():
    try:
        import bpy
    except ImportError:
        pytest.skip("needs the bpy wheel, which carries blender_ext.py")
    return pathlib.Path(bpy.utils.system_resource("SCRIPTS")) / "addons_core" / "bl_pkg" / "cli" / "blender_ext.py"


def test_blender_ext_validate():
    result = subprocess.run(
        [sys.executable, str(_blender_ext()), "validate", str(ROOT)], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "Success" in result.stdout


def test_manifest_promises():
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text())
    assert manifest["id"] == "demoblend"
    assert manifest["blender_version_min"] == "4.5.0"
    assert manifest["license"] == ["SPDX:GPL-3.0-or-later"]
    assert set(manifest["permissions"]) == {"files", "network"}
    wheels = [pathlib.PurePosixPath(w).name for w in manifest["wheels"]]
    assert not any(w.startswith("numpy") for w in wheels), "Blender bundles numpy"
    # Every supported (Python, platform) pair has scipy and hidapi; pyserial is pure Python.
    # cp311 serves Blender 4.5/5.0, cp313 serves 5.1+; 4.5 LTS is the last for Intel Macs.
    platforms = {
        "linux-x64": lambda tag: "linux" in tag and "x86_64" in tag,
        "windows-x64": lambda tag: tag == "win_amd64",
        "macos-arm64": lambda tag: tag.startswith("macosx") and tag.endswith("arm64"),
        "macos-x64": lambda tag: tag.startswith("macosx") and tag.endswith("x86_64"),
    }
    needed = [(py, plat) for py in ("cp311", "cp313") for plat in platforms if (py, plat) != ("cp313", "macos-x64")]
    for dist in ("scipy", "hidapi"):
        tags = [(w.split("-")[2], w[:-len(".whl")].split("-")[4]) for w in wheels if w.startswith(dist + "-")]
        for python, platform in needed:
            assert any(p == python and platforms[platform](t) for p, t in tags), f"{dist} lacks {python} {platform}"
    assert any(w.startswith("pyserial-") and w.endswith("none-any.whl") for w in wheels)
    excluded = manifest["build"]["paths_exclude_pattern"]
    for path in ("/tests/", "/.venv/", "__pycache__/", "/out/"):
        assert path in excluded
