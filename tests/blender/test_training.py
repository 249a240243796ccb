"""The training phase in real Blender: clusters from the shipped takes baked toward Empties.

The scene is built once per session as a user would: the sample humanoid, its bone map, the
three shipped takes streamed and recorded (`demoblend.stream(record=True)`), saved to a
.blend that every test re-opens. Bakes are checked in Blender itself: the evaluated pose
at the parameterization frame against the solver, and the effector against the target.
"""

import csv
import json
import math
import pathlib

import numpy as np
import pytest

import bpy
from mathutils import Euler, Matrix, Quaternion, Vector

ROOT = pathlib.Path(__file__).resolve().parents[2]
TAKES = ROOT / "sample_rigs" / "takes"
PN = ROOT / "tests" / "data" / "pn-gestures"
RIG = "DemoBlend Humanoid"
MM = 1e-3


# ---------------------------------------------------------------------------------------
# The scene: takes recorded once, re-opened per test
# ---------------------------------------------------------------------------------------


@pytest.fixture(scope="session")
def takes_blend(extension, tmp_path_factory):
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.render.fps = 30
    assert bpy.ops.demoblend.sample_rig_add() == {"FINISHED"}
    rig = bpy.context.view_layer.objects.active
    bpy.context.scene.demoblend.armature = rig
    assert bpy.ops.demoblend.bone_map_detect() == {"FINISHED"}
    for take in ("reaching", "pointing", "pouring"):
        assert bpy.ops.demoblend.stream(take=str(TAKES / f"{take}.dbtake"), record=True, calibration="TAKE",
                                        speed=0.0) == {"FINISHED"}
    # each take file fills the cluster named after it
    assert [(c.name, c.gesture, len(c.examples)) for c in bpy.context.scene.demoblend.clusters] == [
        ("reaching", "REACHING", 12), ("pointing", "POINTING", 12), ("pouring", "POURING", 12)]
    path = tmp_path_factory.mktemp("training") / "takes.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


@pytest.fixture
def m(ext):
    class Modules:
        clips = ext("demoblend_addon.clusters.clips")
        problem = ext("demoblend_addon.training.problem")
        bake = ext("demoblend_addon.training.bake")
        follow = ext("demoblend_addon.training.follow")
        coverage = ext("demoblend_addon.training.coverage")
        batch = ext("demoblend_addon.training.batch")
        export = ext("demoblend_addon.training.export")
        actions = ext("demoblend_addon.actions")
        anim = ext("demoblend_addon.anim")
        modal_runner = ext("demoblend_addon.modal_runner")
    return Modules


@pytest.fixture
def scene(takes_blend, m):
    bpy.ops.wm.open_mainfile(filepath=str(takes_blend))
    return bpy.context.scene


def takes(prefix):
    return tuple(sorted((a for a in bpy.data.actions if a.name.startswith(prefix + "_")), key=lambda a: a.name))


def rig():
    return bpy.data.objects[RIG]


def spec(m, gesture, **changes):
    """A ClusterSpec over the recorded takes of one gesture, as the Modeling tools default it."""
    P = m.problem
    constraints = {
        "reaching": (P.ConstraintSpec("POSITION"),),
        "pointing": (P.ConstraintSpec("POINTING", role="index_03.R"),),
        "pouring": (P.ConstraintSpec("PLANAR"), P.ConstraintSpec("HEIGHT_RANGE", height_low=0.05, height_high=0.25)),
    }[gesture]
    values = dict(name=gesture, armature=rig(), actions=takes(gesture), constraints=constraints)
    values.update(changes)
    return P.ClusterSpec(**values)


def empty(name, location=(0.0, 0.0, 0.0), parent=None):
    obj = bpy.data.objects.new(name, None)
    bpy.context.scene.collection.objects.link(obj)
    obj.location = location
    obj.parent = parent
    bpy.context.view_layer.update()
    return obj


def between(setup, a, b, wa=0.5):
    """Armature-space effector point of the blend of examples a and b: a target the cluster reaches."""
    pose = setup.blender.world_pose((np.array([a, b]), np.array([wa, 1.0 - wa])))
    return pose.position(setup.bones[0])


def nearest_pair(setup):
    ends = setup.blender.example_poses().position(setup.bones[0])
    d = np.linalg.norm(ends[:, None] - ends[None], axis=-1) + np.eye(len(ends)) * 1e9
    a, b = np.unravel_index(np.argmin(d), d.shape)
    return int(a), int(b)


def evaluated_bone(obj, bone):
    """World matrix of a bone in Blender's evaluated pose (after the depsgraph ran)."""
    depsgraph = bpy.context.evaluated_depsgraph_get()
    evaluated = obj.evaluated_get(depsgraph)
    return evaluated.matrix_world @ evaluated.pose.bones[bone].matrix


# ---------------------------------------------------------------------------------------
# clips: Action -> MotionClip
# ---------------------------------------------------------------------------------------


def test_an_example_action_becomes_a_clip_of_its_keys_trim_and_param_frame(scene, m):
    action = takes("reaching")[0]
    clip = m.clips.action_clip(rig(), action)
    start, end = m.actions.trim(action)
    assert clip.frame_start == start and clip.n_frames == end - start + 1
    assert clip.param_frame == m.actions.param_frame(action) and clip.name == action.name
    assert clip.skeleton.names == m.clips.bridge_for(rig()).skeleton.names
    # every bone's rotation equals Blender's own F-curve evaluation, at integer and between frames
    bag = m.anim.channelbag(action, action.slots[0])
    j = clip.skeleton.index("forearm.R")
    for frame in (start, (start + end) / 2 + 0.5, end):
        expected = [bag.fcurves.find('pose.bones["forearm.R"].rotation_quaternion', index=i).evaluate(frame)
                    for i in range(4)]
        got, _root = clip.sample(frame)
        assert abs(abs(np.dot(got[j], expected) / np.linalg.norm(expected)) - 1.0) < 1e-6
    root_curve = bag.fcurves.find(f'pose.bones["{clip.skeleton.names[0]}"].location', index=2)
    if root_curve is not None:
        assert clip.root_translation[3, 2] == pytest.approx(root_curve.evaluate(start + 3), abs=1e-6)


def test_the_clip_cache_returns_the_same_clip_until_the_action_changes(scene, m):
    obj, action = rig(), takes("reaching")[1]
    first = m.clips.action_clip(obj, action)
    assert m.clips.action_clip(obj, action) is first
    # re-marking the stroke: a new clip at the new frame
    m.actions.set_param_frame(action, m.actions.param_frame(action) - 2)
    second = m.clips.action_clip(obj, action)
    assert second is not first and second.param_frame == first.param_frame - 2
    # editing a key while the Action plays on the rig, then evaluating: a new clip with the new value
    m.anim.assign(obj, action, action.slots[0])
    bag = m.anim.channelbag(action, action.slots[0])
    curve = bag.fcurves.find('pose.bones["forearm.R"].rotation_quaternion', index=1)
    key = curve.keyframe_points[len(curve.keyframe_points) // 2]
    key.co.y += 0.25
    bpy.context.view_layer.update()
    third = m.clips.action_clip(obj, action)
    assert third is not second
    j = third.skeleton.index("forearm.R")
    row = int(round(key.co.x - third.frame_start))
    assert not np.allclose(third.rotations[row, j], second.rotations[row, j])
    # a file load forgets everything
    name = action.name
    bpy.ops.wm.open_mainfile(filepath=bpy.data.filepath)
    assert m.clips.action_clip(rig(), bpy.data.actions[name]) is not third


def test_an_unmarked_example_is_refused_with_its_name(scene, m):
    action = takes("reaching")[2]
    m.actions.clear_param_frame(action)
    with pytest.raises(m.clips.ExampleError, match=f"'{action.name}' has no parameterization frame"):
        m.clips.action_clip(rig(), action)


# ---------------------------------------------------------------------------------------
# bake (core)
# ---------------------------------------------------------------------------------------


def test_a_bake_inside_the_cover_meets_its_target_in_blenders_evaluated_pose(scene, m):
    s = spec(m, "reaching")
    setup = m.problem.training_setup(s)
    a, b = nearest_pair(setup)
    target = empty("Goal", rig().matrix_world @ Vector(between(setup, a, b, 0.4)))
    outcome = m.bake.bake_target(bpy.context, s, target)
    assert outcome.reached and outcome.errors[0] < 0.5 * MM
    action = bpy.data.actions[outcome.action_name]
    assert action.name == "reaching_Goal"
    # written through actions.py: quaternion channels grouped per bone, param marker, trimmed range
    bag = m.anim.channelbag(action, action.slots[0])
    paths = {fc.data_path for fc in bag.fcurves}
    assert {f'pose.bones["{n}"].rotation_quaternion' for n in ("upper_arm.R", "forearm.R", "hand.R")} <= paths
    assert f'pose.bones["{setup.skeleton.names[0]}"].location' in paths
    assert all(fc.group is not None and fc.group.name == fc.data_path.split('"')[1] for fc in bag.fcurves)
    assert m.actions.param_frame(action) == outcome.param_frame
    assert action.use_frame_range and m.actions.trim(action) == outcome.frame_range
    assert outcome.frame_range[0] <= outcome.param_frame <= outcome.frame_range[1]
    # the solution as custom properties
    assert m.actions.metadata(action, "baked_cluster") == "reaching"
    assert m.actions.metadata(action, "examples") == outcome.examples and len(outcome.examples) == 8
    assert sum(m.actions.metadata(action, "weights")) == pytest.approx(1.0)
    assert m.actions.metadata(action, "optimizer") == "lm" and m.actions.metadata(action, "solve_ms") > 0
    assert m.actions.metadata(action, "errors")[0] == pytest.approx(outcome.errors[0])
    assert m.actions.metadata(action, "reached") is True or m.actions.metadata(action, "reached") == 1
    # the armature plays it; at the param frame Blender's evaluated hand is on the target
    assert rig().animation_data.action == action
    bpy.context.scene.frame_set(outcome.param_frame)
    hand = evaluated_bone(rig(), "hand.R").translation
    assert (hand - target.matrix_world.translation).length < 1 * MM
    assert outcome.residual_m <= 1 * MM and outcome.verified
    # every joint of Blender's evaluated pose (keyed or left at rest) is where the solver put it
    evaluated = rig().evaluated_get(bpy.context.evaluated_depsgraph_get())
    blender_joints = setup.bridge.pose_matrices(evaluated)[:, :3, 3]
    assert np.abs(blender_joints - setup.param_pose(outcome.result).positions).max() < 1 * MM
    assert outcome.blender_errors[0] < 1 * MM
    assert m.actions.metadata(action, "baked_vs_solver_mm") <= 1.0


def test_a_target_outside_the_cover_is_baked_with_a_clear_warning(scene, m):
    outcome = m.bake.bake_target(bpy.context, spec(m, "reaching"), empty("Far", (2.0, 2.0, 2.0)))
    assert not outcome.reached
    levels = [level for level, _text in outcome.messages()]
    text = " ".join(t for _l, t in outcome.messages())
    assert "WARNING" in levels and "outside what the cluster covers" in text and "'Far'" in text
    assert "m outside what the examples cover" in text  # the solver's distance to the cover
    assert outcome.result.outside_cover and outcome.result.cover_distance > 1.0
    # still a real, verified Action: the closest the cluster gets
    assert outcome.residual_m <= 1 * MM and bpy.data.actions.get("reaching_Far") is not None


def test_a_parented_target_and_a_moved_rotated_scaled_armature(scene, m):
    obj = rig()
    obj.location = (1.5, -0.75, 0.2)
    obj.rotation_euler = Euler((0.0, 0.0, math.radians(70.0)))
    obj.scale = (1.2, 1.2, 1.2)
    bpy.context.view_layer.update()
    s = spec(m, "reaching")
    setup = m.problem.training_setup(s)
    a, b = nearest_pair(setup)
    goal_world = obj.matrix_world @ Vector(between(setup, a, b, 0.6))
    holder = empty("Holder", (0.3, 0.4, 0.5))
    holder.rotation_euler = (0.4, -0.2, 1.1)
    bpy.context.view_layer.update()
    target = empty("Child", parent=holder)
    target.matrix_world = Matrix.Translation(goal_world)
    bpy.context.view_layer.update()
    assert (target.location - goal_world).length > 0.1  # its own location is in the parent's space
    outcome = m.bake.bake_target(bpy.context, s, target)
    assert outcome.reached and outcome.residual_m <= 1 * MM
    bpy.context.scene.frame_set(outcome.param_frame)
    assert (evaluated_bone(obj, "hand.R").translation - goal_world).length < 1 * MM
    assert outcome.target_world == pytest.approx(tuple(goal_world), abs=1e-6)


@pytest.mark.parametrize("axis", ["X", "NONE"])
def test_rotation_constraint_turns_the_hand_to_the_target_orientation(scene, m, axis):
    P = m.problem
    s = spec(m, "reaching", constraints=(P.ConstraintSpec("POSITION"), P.ConstraintSpec("ROTATION", axis=axis)))
    setup = P.training_setup(s)
    a, b = nearest_pair(setup)
    pose = setup.blender.world_pose((np.array([a, b]), np.array([0.5, 0.5])))
    rotation = Quaternion(pose.rotation("hand.R"))
    target = empty("Tri-axes", rig().matrix_world @ Vector(pose.position("hand.R")))
    target.rotation_mode = "QUATERNION"
    target.rotation_quaternion = rig().matrix_world.to_quaternion() @ rotation
    bpy.context.view_layer.update()
    outcome = m.bake.bake_target(bpy.context, s, target)
    assert outcome.kinds == ("POSITION", "ROTATION") and outcome.reached
    bpy.context.scene.frame_set(outcome.param_frame)
    hand = evaluated_bone(rig(), "hand.R")
    x_hand = hand.to_3x3().normalized() @ Vector((1, 0, 0))
    x_target = target.matrix_world.to_3x3().normalized() @ Vector((1, 0, 0))
    assert x_hand.angle(x_target) < math.radians(0.5)
    if axis == "NONE":  # the whole orientation
        turn = hand.to_quaternion().rotation_difference(target.matrix_world.to_quaternion()).angle
        assert turn < math.radians(0.5)
    assert outcome.blender_errors[1] < 0.01


def test_height_range_from_a_custom_property_or_the_empty_scale(scene, m):
    s = spec(m, "pouring")
    setup = m.problem.training_setup(s)
    ends = setup.blender.example_poses().position(setup.bones[0])
    cup = rig().matrix_world @ Vector(ends[:3].mean(axis=0) - np.array([0.0, 0.0, 0.3]))
    target = empty("Cup", cup)
    target["demoblend_height_range"] = (0.25, 0.35)
    outcome = m.bake.bake_target(bpy.context, s, target)
    assert outcome.kinds == ("PLANAR", "HEIGHT_RANGE") and outcome.reached
    bpy.context.scene.frame_set(outcome.param_frame)
    hand = evaluated_bone(rig(), setup.bones[0]).translation
    assert (hand.xy - target.matrix_world.translation.xy).length < 1 * MM
    assert 0.25 - MM <= hand.z - cup.z <= 0.35 + MM
    assert m.actions.metadata(bpy.data.actions[outcome.action_name], "height_ranges") == [[0.25, 0.35]]
    # without the property, a Z-scaled Empty carries the range up to its drawn height
    del target["demoblend_height_range"]
    target.empty_display_size = 0.5
    target.scale = (1.0, 1.0, 0.2)
    bpy.context.view_layer.update()
    assert m.problem.height_range(target, s.constraints[1]) == pytest.approx((0.0, 0.1))


# ---------------------------------------------------------------------------------------
# follow (core)
# ---------------------------------------------------------------------------------------


def test_following_resolves_only_when_the_target_moves_and_warm_starts(scene, m):
    s = spec(m, "pointing")
    setup = m.problem.training_setup(s)
    target = empty("Pointer", rig().matrix_world @ Vector(setup.blender.example_targets(1.0)[:2].mean(axis=0)))
    session = m.follow.FollowSession(bpy.context, s, target)
    assert rig().animation_data.action is None  # the rig's take would override the live pose
    assert session.update(bpy.context) and session.result.reached
    assert not session.update(bpy.context) and session.solves == 1  # nothing moved: nothing solved
    cold_evaluations = session.result.evaluations
    target.location += Vector((0.01, 0.0, 0.005))
    bpy.context.view_layer.update()
    previous = session.result
    assert session.update(bpy.context) and session.solves == 2 and session.result.reached
    cold = setup.blender.solve(setup.target_vector(target.matrix_world))
    assert session.result.evaluations < cold.evaluations or session.result.evaluations <= cold_evaluations
    assert previous is not session.result
    # the pose on the rig is the blend at the parameterization frame
    bpy.context.view_layer.update()
    finger = evaluated_bone(rig(), "index_03.R")
    direction = (target.matrix_world.translation - finger.translation).normalized()
    assert direction.angle(finger.to_3x3().normalized() @ Vector((0, 1, 0))) < math.radians(0.1)
    session.finish()
    assert rig().animation_data.action == takes("pouring")[-1]
    # looping the blended motion: the rig moves with the clock, the solution stays
    loop = m.follow.FollowSession(bpy.context, s, target, mode="LOOP")
    loop.update(bpy.context, now=loop._loop_t0)
    first_pose = m.clips.bridge_for(rig()).read_pose(rig())[0]
    assert not loop.update(bpy.context, now=loop._loop_t0 + 0.5)  # no re-solve, a later frame
    later_pose = m.clips.bridge_for(rig()).read_pose(rig())[0]
    assert not np.allclose(first_pose, later_pose) and loop.solves == 1
    row = int(0.5 * loop.motion.fps) % loop.motion.n_frames
    assert np.allclose(np.abs(np.sum(later_pose * loop.motion.rotations[row], axis=1)), 1.0, atol=1e-5)
    loop.finish()


def test_a_target_inside_an_environment_mesh_is_a_contact(scene, m):
    s = spec(m, "pointing")
    bpy.ops.mesh.primitive_cube_add(size=0.4, location=(3.0, 0.0, 1.0))
    wall = bpy.context.active_object
    environment = bpy.data.collections.new("Environment")
    bpy.context.scene.collection.children.link(environment)
    environment.objects.link(wall)
    bpy.context.view_layer.update()
    target = empty("Probe", (3.05, 0.02, 1.1))
    session = m.follow.FollowSession(bpy.context, s, target, environment=environment)
    session.update(bpy.context)
    assert session.contact == wall.name and f"TARGET INSIDE '{wall.name}'" in session.status()
    target.location = (3.5, 0.0, 1.0)
    bpy.context.view_layer.update()
    session.update(bpy.context)
    assert session.contact is None
    session.finish()


def test_the_follow_modal_re_solves_on_timer_ticks_the_wiimote_moves_the_target_and_esc_ends_it(scene, m, ext):
    commands = ext("demoblend_addon.commands")
    s = spec(m, "pointing")
    setup = m.problem.training_setup(s)
    target = empty("Pointer", rig().matrix_world @ Vector(setup.blender.example_targets(1.0)[:2].mean(axis=0)))
    job = m.follow.FollowJob(lambda context: m.follow.FollowSession(context, s, target, mode="LOOP"))
    job.start(bpy.context)
    runner = m.modal_runner.ModalRunner(job)
    operator = type("Operator", (), {})()
    operator.reports = []
    operator.report = lambda level, text: operator.reports.append((level, text))
    event = lambda kind, ctrl=False: type("Event", (), {"type": kind, "value": "PRESS", "ctrl": ctrl,
                                                       "oskey": False})()
    assert runner.modal(operator, bpy.context, event("TIMER")) == {"RUNNING_MODAL"}
    assert job.session.solves == 1 and job.session.motion is not None
    assert job.header_text.startswith("Following 'Pointer' with 'pointing'")
    # the WiiMote's D-pad moves the followed target; the next tick re-solves
    press = commands.Press(None, "target_right", "wiimote", "right", "wiimote", 0, None)
    assert commands.BINDINGS[("wiimote", "right")] == "target_right"
    before = target.location.copy()
    assert commands.run_press(press)
    assert (target.location - before).length == pytest.approx(m.follow.NUDGE_M)
    bpy.context.view_layer.update()
    assert runner.modal(operator, bpy.context, event("TIMER")) == {"RUNNING_MODAL"}
    assert job.session.solves == 2 and job.session.result.reached
    # Ctrl+Z is refused while following, Esc ends it and gives the rig its Action back
    assert runner.modal(operator, bpy.context, event("Z", ctrl=True)) == {"RUNNING_MODAL"}
    assert operator.reports[-1] == ({"WARNING"}, job.undo_refused)
    assert runner.modal(operator, bpy.context, event("ESC")) == {"FINISHED"}
    assert rig().animation_data.action == takes("pouring")[-1]
    assert any("Stopped following (Esc): 2 solves" in text for _l, text in operator.reports)
    assert not commands.run_press(press)  # nothing followed: the press is declined
    assert not m.follow.rumble()  # no capture session with a controller: nothing to rumble


def tilt_take(path, segments, rate_hz=100, t0_ns=1_000_000_000):
    """A take of a WiiMote's accelerometer alone: per segment (n samples, (ax, ay, az) in g,
    flags), `rate_hz` apart. Returns the segments' first sample times (ns)."""
    from demoblend_addon.devices.sample import Kind, Sample
    from demoblend_addon.devices.takefile import TakeWriter

    samples, starts, t = [], [], t0_ns
    step = 1_000_000_000 // rate_hz
    for n, accel, flags in segments:
        starts.append(t)
        for _ in range(n):
            samples.append(Sample("wiimote", "accel", t, None, None, Kind.ACCEL, tuple(accel), flags))
            t += step
    with TakeWriter(path, [{"name": "wiimote", "type": "hid.wiimote", "settings": {}}],
                    metadata={"performer": "tilt test"}, fsync=False) as writer:
        writer.extend(samples)
    return starts


def test_tilt_rates_follow_the_documented_mapping(m):
    f = m.follow
    level = f.tilt_rates((0.0, 0.0, 1.0))
    assert level == (0.0, 0.0)
    inside = math.radians(f.TILT_DEAD_ZONE_DEG - 1.0)
    assert f.tilt_rates((math.sin(inside), 0.0, math.cos(inside))) == (0.0, 0.0)
    roll = math.radians(30.0)  # right side down: +X (the left side) up
    right, up = f.tilt_rates((math.sin(roll), 0.0, math.cos(roll)))
    share = (30.0 - f.TILT_DEAD_ZONE_DEG) / (f.TILT_FULL_DEG - f.TILT_DEAD_ZONE_DEG)
    assert right == pytest.approx(f.TILT_SPEED_M_S * share) and up == 0.0
    pitch = math.radians(-70.0)  # the IR end down, beyond full tilt: full rate, downwards
    assert f.tilt_rates((0.0, math.sin(pitch), math.cos(pitch))) == pytest.approx((0.0, -f.TILT_SPEED_M_S))
    # not a tilt: shaken (far from 1 g), not finite, not three numbers
    assert f.tilt_rates((0.0, 2.5, 1.0)) is None
    assert f.tilt_rates((float("nan"), 0.0, 1.0)) is None
    assert f.tilt_rates((0.0, 1.0)) is None and f.tilt_rates("xyz") is None


def test_tilting_the_wiimote_steers_the_followed_target_from_the_sessions_samples(scene, m, ext, tmp_path):
    import time

    commands, capture = ext("demoblend_addon.commands"), ext("demoblend_addon.capture")
    replay, sample = ext("demoblend_addon.devices.replay"), ext("demoblend_addon.devices.sample")
    f = m.follow
    s = spec(m, "pointing")
    setup = m.problem.training_setup(s)
    start = rig().matrix_world @ Vector(setup.blender.example_targets(1.0)[:2].mean(axis=0))
    target = empty("Tilted", start)
    roll, pitch, small = math.radians(30.0), math.radians(60.0), math.radians(f.TILT_DEAD_ZONE_DEG / 2)
    n = 40
    # level lead-in (the toggle lands in it), rolled right, pitched up beyond full tilt,
    # within the dead zone, a shake, an untracked stretch, level again
    path = tmp_path / "tilt.dbtake"
    tilt_take(path, [
        (30, (0.0, 0.0, 1.0), 0),
        (n, (math.sin(roll), 0.0, math.cos(roll)), 0),
        (n, (0.0, math.sin(pitch), math.cos(pitch)), 0),
        (n, (math.sin(small), 0.0, math.cos(small)), 0),
        (n, (0.0, 2.0, 1.5), 0),
        (n, (0.0, math.sin(pitch), math.cos(pitch)), sample.FLAG_UNTRACKED),
        (10, (0.0, 0.0, 1.0), 0),
    ])
    take = capture.load_take(path)
    types, offsets = capture.take_setup(take)
    source = replay.ReplaySource(take, speed=1.0)  # real time: samples arrive between ticks
    session = capture.LiveSession(rig(), [source], capture.SessionConfig(
        source_types=types, tracker_point_offsets=offsets, take_prefix="Tilt", push_undo=False))
    job = f.FollowJob(lambda context: f.FollowSession(context, s, target))
    job.start(bpy.context)
    assert commands.binding("wiimote", "plus", "TRAINING") == "target_tilt_toggle"
    toggle = commands.Press(None, "target_tilt_toggle", "wiimote", "plus", "wiimote", 0, None)
    assert not commands.run_press(toggle)  # no capture session yet: nothing to steer with
    session.start()
    try:
        assert commands.run_press(toggle) and job.session.tilt.enabled
        deadline = time.monotonic() + 30.0
        while not session.finished:
            assert time.monotonic() < deadline, session.pop_messages()
            session.pump()
            job.step(bpy.context)
            time.sleep(1.0 / 60.0)
        job.step(bpy.context)
    finally:
        session.stop("done")
    # each sample's rate over the 10 ms since the one before: the roll moved the target
    # along the view's right, the pitch along its up; the dead zone, the shake and the
    # untracked samples moved nothing
    share = (30.0 - f.TILT_DEAD_ZONE_DEG) / (f.TILT_FULL_DEG - f.TILT_DEAD_ZONE_DEG)
    right, up, _forward = f.view_axes()
    expected = right * (f.TILT_SPEED_M_S * share * n * 0.01) + up * (f.TILT_SPEED_M_S * n * 0.01)
    moved = target.location - start
    assert (moved - expected).length < 1e-6, (moved, expected)
    # the follow re-solved toward the moved target, warm-started, and posed the rig
    assert job.session.solves > 1 and job.session.matrix.translation == target.matrix_world.translation
    # off again: the sink is gone from the source
    assert commands.run_press(toggle) and not job.session.tilt.enabled
    assert job.session.tilt.sink not in source._sinks
    job.request_stop("Esc")
    assert job.step(bpy.context)


# ---------------------------------------------------------------------------------------
# coverage (core)
# ---------------------------------------------------------------------------------------


def test_coverage_meshes_carry_the_errors_and_the_stats_are_cached(scene, m, tmp_path):
    s = spec(m, "reaching")
    csv_path = tmp_path / "reaching.csv"
    result = m.coverage.run_coverage(bpy.context, s, "SPHERE", 114, 0.8, math.radians(30.0), csv_path=str(csv_path))
    assert result.targets.shape == (114, 3)
    # the paper's layout: every target 0.8 m from the sphere's centre
    centre, axis = m.coverage.default_sphere(m.problem.training_setup(s), 0.8)
    radii = np.linalg.norm(result.targets - centre, axis=1)
    assert np.allclose(radii, 0.8)
    settings = bpy.context.scene.demoblend_training
    assert [item.method for item in settings.coverage_stats] == ["RBF", "Inverse Blending"]
    for item, (method, _label) in zip(settings.coverage_stats, m.coverage.METHODS):
        errors = result.errors_mm[method]
        mesh = item.mesh.data
        assert len(mesh.vertices) == 114 and len(mesh.polygons) > 150
        values = np.empty(114, dtype=np.float32)
        mesh.attributes["error_mm"].data.foreach_get("value", values)
        assert np.allclose(values, errors, atol=1e-3)
        colors = np.empty(114 * 4, dtype=np.float32)
        mesh.color_attributes["error_color"].data.foreach_get("color", colors)
        colors = colors.reshape(-1, 4)
        worst, best = int(np.argmax(errors)), int(np.argmin(errors))
        assert colors[worst, 0] > colors[best, 0] and colors[best, 2] >= colors[worst, 2]
        # the mesh's vertices are where the hand actually got to
        positions = np.empty(114 * 3, dtype=np.float32)
        mesh.vertices.foreach_get("co", positions)
        misses = np.linalg.norm(positions.reshape(-1, 3) - result.targets, axis=1) * 1000.0
        assert np.allclose(misses, errors, atol=0.05)
        assert item.mean_mm == pytest.approx(errors.mean(), rel=1e-5)
        assert item.median_mm == pytest.approx(np.median(errors), rel=1e-5)
        assert item.max_mm == pytest.approx(errors.max(), rel=1e-5)
        assert item.share_under_1cm == pytest.approx(np.mean(errors < 10.0))
    rbf, ib = (settings.coverage_stats[i] for i in range(2))
    assert ib.median_mm < rbf.median_mm  # inverse blending beats RBF interpolation alone (Fig. 5)
    rows = list(csv.DictReader(open(csv_path)))
    assert len(rows) == 114 and float(rows[ib.worst_index]["ib_error_mm"]) == pytest.approx(ib.max_mm, abs=1e-3)
    # jump to the worst target: the cursor and the panel's target go there
    settings.target = empty("Probe")
    assert bpy.ops.demoblend.coverage_jump_worst() == {"FINISHED"}
    assert (bpy.context.scene.cursor.location - Vector(ib.worst_location)).length < 1e-6
    assert (settings.target.location - Vector(result.targets[ib.worst_index])).length < 1e-5


def test_a_box_grid_coverage_has_lattice_edges(scene, m):
    result = m.coverage.run_coverage(bpy.context, spec(m, "pouring"), "BOX", radius=0.1, per_side=3)
    mesh = bpy.context.scene.demoblend_training.coverage_stats[1].mesh.data
    assert len(mesh.vertices) == 27 and len(mesh.edges) == 3 * 3 * 3 * 2 and len(mesh.polygons) == 0
    assert np.ptp(result.targets, axis=0) == pytest.approx([0.2, 0.2, 0.2])


def test_a_pointing_coverage_measures_how_far_the_ray_passes_from_each_target(scene, m):
    result = m.coverage.run_coverage(bpy.context, spec(m, "pointing"), "SPHERE", 30, radius=0.8)
    setup = m.problem.training_setup(spec(m, "pointing"))
    targets = np.array([setup.target_vector(Matrix.Translation(Vector(t))) for t in result.targets])
    batch = setup.blender.solve_batch(targets)
    # the miss distance: target distance from the finger times the sine of the pointing angle
    angle = 2.0 * np.arcsin(np.clip(batch.errors[:, 0] / 2.0, 0.0, 1.0))
    distance = np.linalg.norm(result.targets - result.reached["ib"], axis=1)
    assert np.allclose(result.errors_mm["ib"], distance * np.sin(angle) * 1000.0, atol=1e-3)
    assert np.median(result.errors_mm["ib"]) < np.median(result.errors_mm["rbf"])


# ---------------------------------------------------------------------------------------
# batch (core, through the modal runner's own loop)
# ---------------------------------------------------------------------------------------


def _targets_collection(setup, n, name="Targets"):
    collection = bpy.data.collections.new(name)
    bpy.context.scene.collection.children.link(collection)
    a, b = nearest_pair(setup)
    for i in range(n):
        obj = bpy.data.objects.new(f"T{i:02d}", None)
        obj.location = rig().matrix_world @ Vector(between(setup, a, b, (i + 0.5) / n))
        collection.objects.link(obj)
    far = bpy.data.objects.new("TFar", None)
    far.location = (0.0, 3.0, 3.0)
    collection.objects.link(far)
    bpy.context.view_layer.update()
    return collection


def test_a_batch_bakes_every_empty_and_summarises_the_errors(scene, m, capsys):
    s = spec(m, "reaching")
    setup = m.problem.training_setup(s)
    collection = _targets_collection(setup, 5)
    job = m.batch.BatchBake(s, m.batch.collection_targets(collection))
    job.start(bpy.context)
    assert m.modal_runner.run_blocking(job, bpy.context)
    summary = job.summary()
    assert summary["targets"] == summary["baked"] == 6 and not summary["cancelled"]
    assert summary["not_reached"] == 1 and summary["failures"][0]["target"] == "TFar"
    assert summary["baked_vs_solver_mm_max"] <= 1.0
    assert sorted(summary["actions"]) == sorted(f"reaching_{o.name}" for o in collection.objects)
    assert all(bpy.data.actions[a].get("demoblend_baked_cluster") == "reaching" for a in summary["actions"])
    messages = job.pop_messages()
    assert messages[0][0] == "WARNING" and "6 of 6 targets baked" in messages[0][1]
    assert any("TFar" in text and "outside" in text for _l, text in messages)
    assert "DemoBlend batch bake 'reaching': 6/6" in capsys.readouterr().out  # the console progress line


def test_a_batch_stopped_with_esc_keeps_what_it_baked(scene, m):
    s = spec(m, "reaching")
    collection = _targets_collection(m.problem.training_setup(s), 30)
    job = m.batch.BatchBake(s, m.batch.collection_targets(collection), console=False)
    job.step_budget_s = 0.0  # one target per step, as a slow machine would
    job.start(bpy.context)
    runner = m.modal_runner.ModalRunner(job)
    operator = type("Operator", (), {})()
    operator.reports = []
    operator.report = lambda level, text: operator.reports.append((level, text))
    event = lambda kind: type("Event", (), {"type": kind, "value": "PRESS", "ctrl": False, "oskey": False})()
    for _ in range(3):
        assert runner.modal(operator, bpy.context, event("TIMER")) == {"RUNNING_MODAL"}
    assert runner.modal(operator, bpy.context, event("ESC")) == {"FINISHED"}
    summary = job.summary()
    assert summary["cancelled"] and summary["stop_reason"] == "Esc" and summary["baked"] == 3
    assert len([a for a in bpy.data.actions if a.get("demoblend_baked_cluster")]) == 3
    assert any("3 of 31 targets baked" in text and "stopped: Esc" in text for _l, text in operator.reports)


# ---------------------------------------------------------------------------------------
# export (core)
# ---------------------------------------------------------------------------------------


def _bake_three(m):
    s = spec(m, "pointing")
    setup = m.problem.training_setup(s)
    goals = setup.blender.example_targets(1.5)
    outcomes = [m.bake.bake_target(bpy.context, s, empty(f"P{i}", rig().matrix_world @ Vector(goals[i:i + 2].mean(0))))
                for i in range(3)]
    return outcomes


def test_exported_gltf_and_fbx_hold_exactly_the_baked_gestures(scene, m, tmp_path):
    outcomes = _bake_three(m)
    names = sorted(o.action_name for o in outcomes)
    baked = m.export.baked_actions(rig())
    assert [a.name for a in baked] == names
    objects_before = {o.name for o in bpy.data.objects}
    paths = m.export.export_gestures(bpy.context, rig(), baked, str(tmp_path), "gestures")
    assert {o.name for o in bpy.data.objects} == objects_before and rig().name == RIG
    # glTF: one animation per bake, names kept, one sample per frame
    animations = dict(m.export.read_gltf_animations(paths["gltf"]))
    assert sorted(animations) == names
    for o in outcomes:
        assert animations[o.action_name] == o.frame_range[1] - o.frame_range[0] + 1
    document = json.load(open(paths["gltf"]))
    assert any(node["name"] == RIG for node in document["nodes"])
    # sidecar: targets, weights and errors per animation
    sidecar = json.load(open(paths["json"]))
    assert sidecar["rig"] == RIG and [a["name"] for a in sidecar["animations"]] == names
    for entry, o in zip(sidecar["animations"], sorted(outcomes, key=lambda o: o.action_name)):
        assert entry["target_world"] == pytest.approx(list(o.target_world))
        assert entry["weights"] == pytest.approx([float(w) for w in o.result.weights])
        assert entry["errors"] == pytest.approx(o.errors) and entry["param_frame"] == o.param_frame
    # FBX: re-imported into an empty scene by Blender's own importer
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.import_scene.fbx(filepath=paths["fbx"], automatic_bone_orientation=True) == {"FINISHED"}
    imported = sorted(a.name for a in bpy.data.actions)
    assert len(imported) == 3 and all(any(n in a for a in imported) for n in names)
    for o in outcomes:
        action = next(a for a in bpy.data.actions if a.name.endswith(o.action_name))
        start, end = action.frame_range
        assert end - start == pytest.approx(o.frame_range[1] - o.frame_range[0], abs=1.0)


# ---------------------------------------------------------------------------------------
# The operators, on clusters made with the Modeling tools' own operators
# ---------------------------------------------------------------------------------------


def make_cluster(name, gesture, actions, k=None):
    """The cluster `name` of `actions` on the sample rig: the one streaming the take filled,
    else made as a script would with the Modeling operators."""
    cluster = bpy.context.scene.demoblend.clusters.get(name)
    if cluster is None:
        bpy.context.view_layer.objects.active = rig()
        assert bpy.ops.demoblend.cluster_add(name=name, gesture=gesture) == {"FINISHED"}
        for action in actions:
            assert bpy.ops.demoblend.example_add(action=action.name) == {"FINISHED"}
        cluster = bpy.context.scene.demoblend.clusters[name]
    assert cluster.gesture == gesture and [e.action for e in cluster.examples] == list(actions)
    assert bpy.ops.demoblend.cluster_activate(cluster=name) == {"FINISHED"}
    if k is not None:
        cluster.k = k
    return cluster


def remove_clusters():
    clusters = bpy.context.scene.demoblend.clusters
    while len(clusters):
        assert bpy.ops.demoblend.cluster_remove(cluster=clusters[0].name) == {"FINISHED"}


def scene_state():
    """What a refused operator must leave alone."""
    obj = rig()
    return ({a.name for a in bpy.data.actions}, {o.name for o in bpy.data.objects},
            obj.animation_data.action.name if obj.animation_data and obj.animation_data.action else None,
            len(obj.animation_data.nla_tracks) if obj.animation_data else 0)


def test_the_bake_operator_on_a_cluster_pushes_to_the_nla_and_survives_a_reload(scene, m, tmp_path):
    cluster = make_cluster("reaching", "REACHING", takes("reaching"))
    setup = m.problem.training_setup(m.problem.spec_from_cluster(cluster))
    a, b = nearest_pair(setup)
    target = empty("Goal", rig().matrix_world @ Vector(between(setup, a, b, 0.3)))
    assert bpy.ops.demoblend.bake(cluster="reaching", target=target.name) == {"FINISHED"}
    assert bpy.context.scene.demoblend_training.last_report.startswith("Baked 'reaching_Goal'")
    # the panel's target, pushed to the NLA: a strip on the cluster's track, the Action unassigned
    bpy.context.scene.demoblend_training.target = target
    target.location.x += 0.01
    assert bpy.ops.demoblend.bake(push_nla=True) == {"FINISHED"}
    anim_data = rig().animation_data
    track = anim_data.nla_tracks["DemoBlend reaching"]
    assert [s.action.name for s in track.strips] == ["reaching_Goal"] and anim_data.action is None
    assert len([a for a in bpy.data.actions if a.name.startswith("reaching_Goal")]) == 1  # re-baked, replaced
    path = tmp_path / "baked.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    action = bpy.data.actions["reaching_Goal"]
    assert m.actions.param_frame(action) is not None and m.actions.metadata(action, "baked_cluster") == "reaching"
    assert len(m.actions.metadata(action, "weights")) == 8
    assert m.actions.metadata(action, "baked_vs_solver_mm") <= 1.0


def test_bad_input_is_refused_with_a_message_and_changes_nothing(scene, m):
    remove_clusters()
    goal = empty("Goal", (0.0, -0.4, 1.3))
    bpy.context.view_layer.objects.active = goal
    # no cluster: the operator cannot run, and says why
    assert not bpy.ops.demoblend.bake.poll()
    with pytest.raises(RuntimeError, match="Make a cluster"):
        bpy.ops.demoblend.bake(target="Goal")
    cluster = make_cluster("one", "REACHING", takes("reaching")[:1], k=1)
    before = scene_state()
    with pytest.raises(RuntimeError, match="at least 2"):
        bpy.ops.demoblend.bake(cluster="one", target="Goal")
    assert scene_state() == before
    for action in takes("reaching")[1:4]:
        cluster.examples.add().action = action
    # k larger than the cluster
    cluster.k = 9
    with pytest.raises(RuntimeError, match="k = 9"):
        bpy.ops.demoblend.bake(cluster="one", target="Goal")
    cluster.k = 2
    # a target that is not an Empty, a target that does not exist, a cluster that does not exist
    bpy.ops.mesh.primitive_cube_add(size=0.1)
    cube = bpy.context.active_object
    before = scene_state()
    with pytest.raises(RuntimeError, match=f"'{cube.name}' is a mesh, not an Empty"):
        bpy.ops.demoblend.bake(cluster="one", target=cube.name)
    with pytest.raises(RuntimeError, match="no object named 'Nowhere'"):
        bpy.ops.demoblend.bake(cluster="one", target="Nowhere")
    with pytest.raises(RuntimeError, match="no cluster named 'nope'"):
        bpy.ops.demoblend.bake(cluster="nope", target="Goal")
    # an example without its parameterization frame
    m.actions.clear_param_frame(takes("reaching")[2])
    with pytest.raises(RuntimeError, match="parameterization frame"):
        bpy.ops.demoblend.bake(cluster="one", target="Goal")
    for operator in (bpy.ops.demoblend.follow, bpy.ops.demoblend.coverage, bpy.ops.demoblend.bake_batch):
        with pytest.raises(RuntimeError, match="parameterization frame"):
            operator(cluster="one")
    assert scene_state() == before


def test_follow_execute_solves_once_poses_the_rig_and_warm_starts_the_next(scene, m):
    cluster = make_cluster("pointing", "POINTING", takes("pointing"))
    assert cluster.effector_role == "index_03.R" and cluster.constraints[0].kind == "POINTING"
    spec_ = m.problem.spec_from_cluster(cluster)
    setup = m.problem.training_setup(spec_)
    goals = setup.blender.example_targets(1.2)
    target = empty("Pointer", rig().matrix_world @ Vector(goals[3:5].mean(axis=0)))
    assert m.follow.last_result("pointing", "Pointer") is None
    assert bpy.ops.demoblend.follow(target="Pointer") == {"FINISHED"}
    first = m.follow.last_result("pointing", "Pointer")
    assert first is not None and first.reached
    bpy.context.view_layer.update()
    finger = evaluated_bone(rig(), "index_03.R")
    aim = (target.matrix_world.translation - finger.translation).normalized()
    assert aim.angle(finger.to_3x3().normalized() @ Vector((0, 1, 0))) < math.radians(0.1)
    # the next execute starts from the last solution: a small move costs fewer evaluations than a cold solve
    target.location += Vector((0.0, 0.0, 0.01))
    bpy.context.view_layer.update()
    assert bpy.ops.demoblend.follow(target="Pointer") == {"FINISHED"}
    warm = m.follow.last_result("pointing", "Pointer")
    cold = setup.blender.solve(setup.target_vector(target.matrix_world))
    assert warm is not first and warm.reached and warm.evaluations <= cold.evaluations


def test_coverage_batch_and_export_operators(scene, m, tmp_path):
    import ui_layout

    cluster = make_cluster("reaching", "REACHING", takes("reaching"))
    setup = m.problem.training_setup(m.problem.spec_from_cluster(cluster))
    assert bpy.ops.demoblend.coverage(count=40, csv_path=str(tmp_path / "c.csv")) == {"FINISHED"}
    settings = bpy.context.scene.demoblend_training
    assert len(settings.coverage_stats) == 2 and settings.coverage_stats[0].count == 40
    assert len(list(csv.reader(open(tmp_path / "c.csv")))) == 41
    settings.targets = _targets_collection(setup, 4)
    assert bpy.ops.demoblend.bake_batch() == {"FINISHED"}
    assert "5 of 5 targets baked" in settings.last_report
    assert bpy.ops.demoblend.bake_batch(grid=True, grid_per_side=2, grid_size=0.05) == {"FINISHED"}
    grid = bpy.data.collections["DemoBlend Targets reaching"]
    assert len(grid.objects) == 8 and "8 of 8 targets baked" in settings.last_report
    assert bpy.ops.demoblend.export_gestures(directory=str(tmp_path), name="reach", formats={"GLTF"}) == {"FINISHED"}
    animations = dict(m.export.read_gltf_animations(str(tmp_path / "reach.gltf")))
    assert len(animations) == 13 and "reaching_TFar" in animations
    assert len(json.load(open(tmp_path / "reach.json"))["animations"]) == 13
    # the panel draws every section from cached data, with registered operators and properties
    log = ui_layout.draw(bpy.types.DEMOBLEND_PT_training)
    drawn = ui_layout.labels(log)
    assert "Cluster: reaching" in drawn and any(text.startswith("Batch bake 'reaching'") for text in drawn)
    assert ("operator", "demoblend.coverage_jump_worst") in log
    assert f"{settings.coverage_stats[1].median_mm:.2f}" in drawn


def test_the_panel_without_a_cluster_says_what_to_do(scene):
    import ui_layout

    remove_clusters()
    assert ui_layout.labels(ui_layout.draw(bpy.types.DEMOBLEND_PT_training)) == [
        "No cluster yet: build one in Modeling"]


# ---------------------------------------------------------------------------------------
# Real mocap: the Perception Neuron pointing gestures
# ---------------------------------------------------------------------------------------


def test_the_perception_neuron_pointing_cluster_points_between_its_demonstrations(m, capsys):
    paths = sorted(PN.glob("*.bvh"))
    phases = json.loads((PN / "phases.json").read_text())
    assert bpy.ops.demoblend.examples_import_bvh(files=[{"name": p.name} for p in paths], directory=str(PN),
                                                 cluster="pn", gesture="POINTING", global_scale=0.01) == {"FINISHED"}
    scene = bpy.context.scene
    scene.render.fps = 24  # the suit's rate
    cluster = scene.demoblend.clusters["pn"]
    armature = cluster.armature
    scene.demoblend.armature = armature
    bpy.context.view_layer.objects.active = armature
    assert bpy.ops.demoblend.bone_map_detect() == {"FINISHED"}
    cluster.effector_role = "index_03.R"
    finger = m.problem.bone_for_role(armature, "index_03.R")
    assert finger == "RightHandIndex3"
    for example in cluster.examples:  # the annotated emphasis frame is the stroke
        source = pathlib.Path(m.actions.metadata(example.action, "source_file")).name
        m.actions.set_param_frame(example.action, phases[source]["phases"]["emphasis"]["frame"])
    setup = m.problem.training_setup(m.problem.spec_from_cluster(cluster))
    goals = setup.blender.example_targets(2.0)  # 2 m along each demonstration's pointing ray
    origin = setup.blender.example_poses().position(finger).mean(axis=0)
    rays = (goals - origin) / np.linalg.norm(goals - origin, axis=1)[:, None]
    pairs = [(i, j) for i in range(len(goals)) for j in range(i + 1, len(goals))
             if 5.0 < np.degrees(np.arccos(np.clip(rays[i] @ rays[j], -1, 1))) < 40.0]
    assert len(pairs) >= 4
    errors_deg = []
    for n, (i, j) in enumerate(pairs):
        target = empty(f"Between_{n}", armature.matrix_world @ Vector((goals[i] + goals[j]) / 2.0))
        assert bpy.ops.demoblend.bake(cluster="pn", target=target.name) == {"FINISHED"}
        action = bpy.data.actions[f"pn_{target.name}"]
        scene.frame_set(m.actions.param_frame(action))
        bone = evaluated_bone(armature, finger)
        aim = target.matrix_world.translation - bone.translation
        errors_deg.append(math.degrees(aim.angle(bone.to_3x3().normalized() @ Vector((0.0, 1.0, 0.0)))))
    with capsys.disabled():
        print(f"\nPerception Neuron pointing cluster ({len(cluster.examples)} gestures): {len(pairs)} targets "
              f"between neighbouring demonstrations, pointing error in Blender median "
              f"{np.median(errors_deg):.4f} deg, max {max(errors_deg):.4f} deg")
    assert max(errors_deg) < 0.5


# ---------------------------------------------------------------------------------------
# The demo's training stage
# ---------------------------------------------------------------------------------------


def test_the_demo_training_stage_bakes_maps_exports_and_pictures(scene, tmp_path):
    from sample_rigs import demo_training

    summary = demo_training.run(bpy.context.scene, tmp_path)
    assert summary["failures"] == []
    assert {row["cluster"] for row in summary["bakes"]} == {"reaching", "pointing", "pouring"}
    far = [row for row in summary["bakes"] if row["target"] == "reaching_target_far"]
    assert len(far) == 1 and not far[0]["reached"]
    assert all(row["residual_mm"] <= 1.0 for row in summary["bakes"])
    assert [s["method"] for s in summary["coverage"]] == ["RBF", "Inverse Blending"]
    assert "114 of 114 targets baked" in summary["batch"]
    for name in ("poses.png", "coverage.png", "report.md", "gestures.gltf", "gestures.json", "coverage.csv"):
        assert (tmp_path / name).stat().st_size > 0, name
    poses = bpy.data.images.load(str(tmp_path / "poses.png"))
    assert tuple(poses.size) == (3 * 320, 240 * math.ceil(len(summary["bakes"]) / 3))
    report = (tmp_path / "report.md").read_text()
    assert "| reaching | reaching_target_far |" in report and "## Coverage" in report
    animations = json.loads((tmp_path / "gestures.gltf").read_text())["animations"]
    assert len(animations) == len(summary["bakes"])  # the hand-picked gestures, exported before the batch
