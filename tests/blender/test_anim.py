"""The slotted-action adapter writes and reads the same Actions on Blender 4.5 and 5.x."""

import numpy as np

import bpy


def _bone_channels(n_frames, rng):
    q = rng.normal(size=(n_frames, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    loc = rng.normal(size=(n_frames, 3))
    return q, loc


def test_bulk_write_read_and_evaluate(ext, sample_rig, tmp_path):
    anim = ext("demoblend_addon.anim")
    rng = np.random.default_rng(1)
    q, loc = _bone_channels(120, rng)
    frames = np.arange(1, 121, dtype=float)
    action, slot = anim.new_action("Take 1")
    bag = anim.ensure_channelbag(action, slot)
    paths = {'pose.bones["hips"].rotation_quaternion': q, 'pose.bones["hips"].location': loc}
    anim.write_channels(bag, paths, frames, group={p: "hips" for p in paths})
    anim.assign(sample_rig, action, slot)

    assert len(bag.fcurves) == 7
    assert {fc.group.name for fc in bag.fcurves} == {"hips"}
    got_frames, got_q = anim.read_channel(bag, 'pose.bones["hips"].rotation_quaternion', 4)
    assert np.array_equal(got_frames, frames)
    assert np.allclose(got_q, q, atol=1e-6)
    # Blender itself evaluates the written curves: frame 10 puts key 10 on the bone.
    bpy.context.scene.frame_set(10)
    assert np.allclose(np.array(sample_rig.pose.bones["hips"].location), loc[9], atol=1e-6)

    # Writing again replaces the curves rather than stacking duplicates.
    anim.write_channels(bag, {'pose.bones["hips"].location': loc[::-1]}, frames)
    assert len(bag.fcurves) == 7

    # Saved and reloaded, the Action, its slot and its keys are still there.
    action.use_fake_user = True
    path = str(tmp_path / "anim.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    action = bpy.data.actions["Take 1"]
    rig = next(o for o in bpy.data.objects if o.type == "ARMATURE")
    got_action, got_slot = anim.assigned_slot(rig)
    assert got_action == action and got_slot is not None
    bag = anim.channelbag(action, got_slot)
    _, got_loc = anim.read_channel(bag, 'pose.bones["hips"].location', 3)
    assert np.allclose(got_loc, loc[::-1], atol=1e-6)


def test_channelbag_missing_and_unkeyed(ext, empty_scene):
    anim = ext("demoblend_addon.anim")
    action, slot = anim.new_action("Empty Take")
    assert anim.channelbag(action, slot) is None
    bag = anim.ensure_channelbag(action, slot)
    assert anim.channelbag(action, slot) == bag
    assert anim.read_channel(bag, 'pose.bones["x"].location', 3) is None


def test_legacy_fcurves_api_differs_by_version(ext, empty_scene):
    """The reason the adapter exists: 5.0 removed Action.fcurves."""
    action, _slot = ext("demoblend_addon.anim").new_action("Check")
    assert hasattr(action, "fcurves") == (bpy.app.version < (5, 0, 0))
