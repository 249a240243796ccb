"""Fetch the wheels blender_manifest.toml lists, and check the built platform zips carry them.

    python .ci/wheels.py fetch            # download every listed wheel into ./wheels
    python .ci/wheels.py check dist/      # every platform zip holds every wheel it needs

The manifest is the one list: each wheel's file name says its distribution, version,
Python and platform tags, and the download asks pip for exactly that file.
"""

import pathlib
import subprocess
import sys
import tomllib
import zipfile

ROOT = pathlib.Path(__file__).resolve().parents[1]

# Blender platform -> predicate on a wheel's platform tag
PLATFORMS = {
    "linux-x64": lambda tag: "linux" in tag and tag.endswith("x86_64"),
    "windows-x64": lambda tag: tag == "win_amd64",
    "macos-arm64": lambda tag: tag.startswith("macosx") and tag.endswith(("arm64", "universal2")),
    "macos-x64": lambda tag: tag.startswith("macosx") and tag.endswith(("x86_64", "universal2")),
}
# Which CPython each platform's supported Blender lines run (Intel Macs stop at 4.5 LTS).
PYTHONS = {
    "linux-x64": ("cp311", "cp313"),
    "windows-x64": ("cp311", "cp313"),
    "macos-arm64": ("cp311", "cp313"),
    "macos-x64": ("cp311",),
}
BINARY_DISTRIBUTIONS = ("scipy", "hidapi")


def manifest():
    return tomllib.loads((ROOT / "blender_manifest.toml").read_text())


def parse_wheel(filename):
    name = filename[: -len(".whl")]
    dist, version, python, abi, platform = name.split("-")
    return dist, version, python, abi, platform


def wheel_fits(filename, platform):
    _dist, _version, _python, _abi, tags = parse_wheel(filename)
    return tags == "any" or any(PLATFORMS[platform](tag) for tag in tags.split("."))


def fetch(pip=(sys.executable, "-m", "pip")):
    out = ROOT / "wheels"
    out.mkdir(exist_ok=True)
    missing = []
    for rel in manifest()["wheels"]:
        target = ROOT / rel
        if target.exists():
            continue
        dist, version, python, abi, tags = parse_wheel(target.name)
        cmd = [*pip, "download", "--quiet", "--no-deps", "--only-binary=:all:", "-d", str(out)]
        if tags != "any":
            cmd += ["--implementation", "cp", "--python-version", python[2] + "." + python[3:], "--abi", abi]
            for tag in tags.split("."):
                cmd += ["--platform", tag]
        cmd.append(f"{dist}=={version}")
        print("fetching", target.name, flush=True)
        subprocess.run(cmd, check=True)
        if not target.exists():
            missing.append(target.name)
    if missing:
        sys.exit("pip did not provide these wheels listed in blender_manifest.toml:\n  " + "\n  ".join(missing))


def check(dist_dir):
    m = manifest()
    wheels = [pathlib.PurePosixPath(w).name for w in m["wheels"]]
    problems = []
    for platform in m["platforms"]:
        zip_path = pathlib.Path(dist_dir) / f"{m['id']}-{m['version']}-{platform.replace('-', '_')}.zip"
        if not zip_path.exists():
            problems.append(f"{zip_path}: missing (no zip for {platform})")
            continue
        with zipfile.ZipFile(zip_path) as z:
            inside = {pathlib.PurePosixPath(n).name for n in z.namelist() if n.endswith(".whl")}
        needed = {w for w in wheels if wheel_fits(w, platform)}
        for w in sorted(needed - inside):
            problems.append(f"{zip_path.name}: lacks {w}")
        for dist in BINARY_DISTRIBUTIONS:
            for python in PYTHONS[platform]:
                if not any(parse_wheel(w)[0] == dist and parse_wheel(w)[2] == python for w in inside):
                    problems.append(f"{zip_path.name}: no {dist} wheel for {python}")
        print(f"{zip_path.name}: {len(inside)} wheels, {zip_path.stat().st_size / 1e6:.1f} MB")
    if problems:
        sys.exit("platform zips are incomplete:\n  " + "\n  ".join(problems))


if __name__ == "__main__":
    if sys.argv[1:2] == ["fetch"]:
        fetch()
    elif sys.argv[1:2] == ["check"] and len(sys.argv) == 3:
        check(sys.argv[2])
    else:
        sys.exit(__doc__)
