"""Capture fidelity in Blender (issue 14): real human motion (the independent performer's
Perception Neuron take) through the public operators: a sloppy T-pose is reported with what
is wrong, swapped hand trackers are refused, the recorded rig keeps its feet on the floor."""

import dataclasses
import json

import bpy
import pytest

from demoblend_addon.devices import takefile
from tests.support import independent_performer as ip


@pytest.fixture(scope="module")
def takes(tmp_path_factory):
    """One PN gesture performed after a T-pose held level, and after one held 10 degrees low."""
    folder = tmp_path_factory.mktemp("fidelity")
    excerpt = ip.pn_excerpts()[:1]
    return {"level": ip.write_take(folder / "level.dbtake", excerpt, seed=3),
            "droop": ip.write_take(folder / "droop.dbtake", excerpt, seed=3, tpose_droop_deg=10.0),
            "folder": folder}


@pytest.fixture
def rig(sample_rig):
    """The sample humanoid with its bone map detected, as a user sets it up."""
    bpy.context.scene.demoblend.armature = sample_rig
    assert bpy.ops.demoblend.bone_map_detect() == {"FINISHED"}
    return sample_rig


def _stored_checks(obj):
    return {c["field"]: c for c in json.loads(obj.data.demoblend_calibration.data).get("tpose_checks", [])}


def test_a_level_tpose_calibrates_silently(rig, takes, capfd):
    assert bpy.ops.demoblend.calibrate(take=str(takes["level"].path)) == {"FINISHED"}
    checks = _stored_checks(rig)
    assert set(checks) == {"arm.L", "arm.R", "hands_level", "head_upright", "hands_swapped"}
    assert all(c["ok"] for c in checks.values())
    assert "T-pose check" not in capfd.readouterr().out


def test_a_drooped_tpose_is_reported_with_what_is_wrong(rig, takes, capfd):
    assert bpy.ops.demoblend.calibrate(take=str(takes["droop"].path)) == {"FINISHED"}
    checks = _stored_checks(rig)
    for side, word in (("L", "left"), ("R", "right")):
        check = checks[f"arm.{side}"]
        assert not check["ok"] and check["severity"] == "warning" and 7.0 < check["measured"] < 14.0
        assert check["message"].startswith(f"{word} arm") and "low" in check["message"]
    out = capfd.readouterr().out
    assert "T-pose check: left arm" in out and "T-pose check: right arm" in out
    # streamed with that calibration, the stream reports it too, and the feet stay on the floor
    before = set(bpy.data.actions.keys())
    assert bpy.ops.demoblend.stream(take=str(takes["droop"].path), record=True, calibration="TAKE") == {"FINISHED"}
    assert "T-pose check: left arm" in capfd.readouterr().out
    actions = sorted((bpy.data.actions[n] for n in set(bpy.data.actions.keys()) - before), key=lambda a: a.name)
    frames = ip.rig_frames(rig, actions, takes["droop"])
    geometry = ip.rig_geometry(rig)
    assert len(frames.t) > 30
    assert frames.lowest_z.min() > geometry.floor_z - 0.01


def test_swapped_hand_trackers_are_refused_and_nothing_is_stored(rig, takes):
    take = takefile.read_take(takes["level"].path)
    swap = {"hand.L": "hand.R", "hand.R": "hand.L"}
    path = takes["folder"] / "swapped.dbtake"
    meta = dict(take.header["metadata"])
    offsets = meta.get("tracker_point_offsets", {})
    meta["tracker_point_offsets"] = {swap.get(k, k): v for k, v in offsets.items()}
    writer = takefile.TakeWriter(path, take.sources, meta, overwrite=True, fsync=False)
    try:
        for sample in take.samples:
            writer.append(dataclasses.replace(sample, channel=swap.get(sample.channel, sample.channel)))
    finally:
        writer.close()
    before = rig.data.demoblend_calibration.data
    with pytest.raises(RuntimeError, match="swapped"):
        bpy.ops.demoblend.calibrate(take=str(path))
    assert rig.data.demoblend_calibration.data == before
