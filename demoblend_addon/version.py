"""The extension's version, read from blender_manifest.toml (the one place it is written)."""

import functools
import pathlib
import tomllib

_MANIFEST = pathlib.Path(__file__).resolve().parents[1] / "blender_manifest.toml"


@functools.cache
def manifest():
    with open(_MANIFEST, "rb") as f:
        return tomllib.load(f)


def version_string():
    return f"v{manifest()['version']}"
