"""Recording into clusters, and the modeling phase driven by the controller, in real Blender.

Each shipped demonstration take, processed headless through `demoblend.stream`, builds the
cluster named after it: every A ... A demonstration one example, marked where B was
pressed (the press's sample time), trimmed to its A ... A span. A live session replaying a
take in real time, pumped only now and then, marks at the press's sample time, not at the
tick that ran it. Recorded WiiMote presses in a take, and the add-on keymap's items, run
the same rows of the command table (the same operators); an edit of the preferences'
mapping takes effect at once.
"""

import pathlib
import time

import pytest

import bpy

from conftest_paths import PACKAGE

ROOT = pathlib.Path(__file__).resolve().parents[2]
TAKES = ROOT / "sample_rigs" / "takes"
SHIPPED = ("pointing", "pouring", "reaching", "pointing_vest")
NS = 1_000_000_000
FPS = 30


@pytest.fixture
def m(ext):
    class Modules:
        capture = ext("demoblend_addon.capture")
        commands = ext("demoblend_addon.commands")
        model = ext("demoblend_addon.clusters.model")
        controller = ext("demoblend_addon.clusters.controller")
        preferences = ext("demoblend_addon.preferences")
        actions = ext("demoblend_addon.actions")
        takefile = ext("demoblend_addon.devices.takefile")
        replay = ext("demoblend_addon.devices.replay")
        wiimote = ext("demoblend_addon.devices.wiimote")
    return Modules


@pytest.fixture(autouse=True)
def no_stream_left(m):
    yield
    m.capture.stop_all("test teardown", write=False)


@pytest.fixture
def rig(sample_rig):
    bpy.context.scene.render.fps = FPS
    bpy.context.scene.demoblend.armature = sample_rig
    assert bpy.ops.demoblend.bone_map_detect() == {"FINISHED"}
    return sample_rig


def new_scene_with_rig():
    """An empty file with the sample rig as the character, as the `rig` fixture makes it; the scene."""
    bpy.ops.wm.read_homefile(use_empty=True)
    bpy.context.scene.render.fps = FPS
    assert bpy.ops.demoblend.sample_rig_add() == {"FINISHED"}
    bpy.context.scene.demoblend.armature = bpy.context.view_layer.objects.active
    assert bpy.ops.demoblend.bone_map_detect() == {"FINISHED"}
    return bpy.context.scene


def take_with_presses(path, presses=(), n_demos=2, kind=None):
    """A synthetic take (T-pose, Home, n A-B-A demonstrations) and then `presses`, WiiMote
    buttons pressed one after another, 0.3 s apart; returns the demonstrations (s)."""
    import synthetic_take
    from demoblend_addon.devices.takefile import TakeWriter
    from demoblend_addon.devices.wiimote import button_bits, samples_for_button_changes

    samples, demos = synthetic_take.samples(n_demos)
    t = demos[-1][2] + synthetic_take.GAP_S + 0.3
    states = []
    for button in presses:
        t_ns = synthetic_take.T0_NS + int(round(t * NS))
        states += [(t_ns, button_bits(button)), (t_ns + 50_000_000, 0)]
        t += 0.3
    samples += samples_for_button_changes("wiimote", states)
    metadata = {"performer": "synthetic test performer"}
    if kind:
        metadata["kind"] = kind
    with TakeWriter(path, synthetic_take.SOURCES, metadata=metadata, fsync=False) as writer:
        writer.extend(sorted(samples, key=lambda s: s.t_host_ns))
    return demos


def expected_mark(start_s, stroke_s):
    """The frame of a B press at `stroke_s` in a take recorded from the A press at `start_s`."""
    return 1 + round((stroke_s - start_s) * FPS)


def cluster_state(scene):
    """What the modeling tools show: per cluster its examples (Action, mark, trim), active ones, the phase."""
    out = []
    for cluster in scene.demoblend.clusters:
        examples = []
        for example in cluster.examples:
            action = example.action
            marker = action.pose_markers.get("param")
            examples.append((action.name, marker.frame if marker else None, tuple(action.frame_range)))
        out.append((cluster.name, cluster.gesture, cluster.active_example_index, tuple(examples)))
    return out, scene.demoblend.active_cluster_index, scene.demoblend.phase


# ---------------------------------------------------------------------------------------
# Shipped takes -> clusters
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_take_builds_the_cluster_named_after_it(name, rig, m, tmp_path):
    path = TAKES / f"{name}.dbtake"
    header = m.takefile.read_take(path).header["metadata"]
    demos = header["demonstrations"]
    assert bpy.ops.demoblend.stream(take=str(path), record=True, calibration="TAKE", speed=0.0) == {"FINISHED"}
    scene = bpy.context.scene
    cluster = m.model.find_cluster(scene, name)
    assert cluster is not None and m.model.active_cluster(scene) == cluster
    assert cluster.gesture == header["kind"].upper() and cluster.armature == rig
    assert cluster.effector_role == ("index_03.R" if header["kind"] == "pointing" else "hand.R")
    taken = sorted((a for a in bpy.data.actions if a.name.startswith(name + "_")), key=lambda a: a.name)
    assert [e.action for e in cluster.examples] == taken and len(taken) == len(demos)
    for example, demo in zip(cluster.examples, demos):
        action = example.action
        assert action.use_fake_user
        # the mark: where B was pressed (its sample time), inside the A ... A trim
        start_s, stroke_s = demo["t_record_start_ns"] / NS, demo["t_stroke_button_ns"] / NS
        assert abs(m.actions.param_frame(action) - expected_mark(start_s, stroke_s)) <= 1
        length = (demo["t_record_stop_ns"] - demo["t_record_start_ns"]) * FPS / NS
        trim = m.actions.trim(action)
        assert trim[0] == 1 and abs(trim[1] - (1 + length)) <= 1.5
        assert trim[0] <= m.actions.param_frame(action) <= trim[1]
    cluster.k = min(cluster.k, len(cluster.examples))  # the vest take has 4 demonstrations, k defaults to 8
    assert m.model.cluster_problem(cluster) is None
    # the last take is the active example: on the rig, its mark mirrored on the Timeline
    last = cluster.examples[-1].action
    assert cluster.active_example_index == len(cluster.examples) - 1
    assert rig.animation_data.action == last
    assert scene.timeline_markers["param"].frame == m.actions.param_frame(last)
    before = cluster_state(scene)
    saved = tmp_path / f"{name}.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(saved))
    bpy.ops.wm.open_mainfile(filepath=str(saved))
    assert cluster_state(bpy.context.scene) == before


def test_a_take_fills_the_cluster_given_or_none_and_never_one_of_another_armature(rig, m, tmp_path):
    path = tmp_path / "reach.dbtake"
    take_with_presses(path, kind="reaching")
    scene = bpy.context.scene
    assert bpy.ops.demoblend.cluster_add(name="Mine", gesture="POURING") == {"FINISHED"}
    assert bpy.ops.demoblend.stream(take=str(path), cluster="Mine") == {"FINISHED"}
    mine = m.model.find_cluster(scene, "Mine")
    assert [e.action.name for e in mine.examples] == ["reach_01", "reach_02"]
    assert mine.gesture == "POURING" and m.model.find_cluster(scene, "reach") is None
    # without examples: Actions only
    assert bpy.ops.demoblend.stream(take=str(path), examples=False) == {"FINISHED"}
    assert len(scene.demoblend.clusters) == 1 and len(mine.examples) == 2
    assert bpy.data.actions.get("reach_03") and bpy.data.actions.get("reach_04")
    # a cluster of another armature keeps its examples; the takes stay Actions
    other_rig = rig.copy()
    other_rig.data = rig.data.copy()
    scene.collection.objects.link(other_rig)
    m.model.add_cluster(scene, "Elsewhere", "REACHING", other_rig)
    actions_before = set(bpy.data.actions.keys())
    assert bpy.ops.demoblend.stream(take=str(path), cluster="Elsewhere") == {"FINISHED"}
    assert len(m.model.find_cluster(scene, "Elsewhere").examples) == 0
    assert len(set(bpy.data.actions.keys()) - actions_before) == 2
    # a take named after no cluster: a new one after it, of the gesture its header names
    assert bpy.ops.demoblend.stream(take=str(path)) == {"FINISHED"}
    made = m.model.find_cluster(scene, "reach")
    assert made.gesture == "REACHING" and len(made.examples) == 2


def test_a_take_that_fails_leaves_no_cluster_behind(rig, m, tmp_path):
    path = tmp_path / "short.dbtake"
    take_with_presses(path)
    scene = bpy.context.scene
    with pytest.raises(RuntimeError, match="did not finish"):
        bpy.ops.demoblend.stream(take=str(path), speed=0.05, timeout=1.0)
    assert len(scene.demoblend.clusters) == 0 and not [a for a in bpy.data.actions if a.name.startswith("short_")]


# ---------------------------------------------------------------------------------------
# Live: the mark at the press's sample time; the device's feedback
# ---------------------------------------------------------------------------------------


def test_a_live_press_marks_the_example_at_its_sample_time_not_at_the_tick(rig, m, tmp_path):
    path = tmp_path / "live.dbtake"
    demos = take_with_presses(path)
    assert bpy.ops.demoblend.cluster_add(name="Live", gesture="REACHING") == {"FINISHED"}
    take = m.capture.load_take(path)
    types, offsets = m.capture.take_setup(take)
    source = m.replay.ReplaySource(take, speed=1.0)  # real time: the presses arrive between ticks
    pulses, leds = [], []
    source.pulse = lambda: pulses.append(time.monotonic())  # what WiiMoteSource.pulse does: a rumble
    source.set_leds = leds.append                            # ... and WiiMoteSource.set_leds
    session = m.capture.LiveSession(rig, [source], m.capture.SessionConfig(
        source_types=types, tracker_point_offsets=offsets, take_prefix="Live", push_undo=False))
    tick_s = 0.3  # a slow timer: 9 frames at 30 fps between two ticks
    leds_while_recording = set()
    session.start()
    try:
        deadline = time.monotonic() + 30.0
        while not session.finished:
            assert time.monotonic() < deadline, session.pop_messages()
            session.pump()
            if session.is_recording and leds:
                leds_while_recording.add(leds[-1])
            time.sleep(tick_s)
    finally:
        session.stop("done")
    cluster = m.model.find_cluster(bpy.context.scene, "Live")
    assert [e.action.name for e in cluster.examples] == session.takes == ["Live 001", "Live 002"]
    for example, (start, stroke, end) in zip(cluster.examples, demos):
        assert m.actions.param_frame(example.action) == expected_mark(start, stroke)
        assert abs(m.actions.trim(example.action)[1] - (1 + (end - start) * FPS)) <= 1
    # rumbles: Home, then A, B, A per demonstration, and one per new example
    assert len(pulses) == 1 + 3 * len(demos) + len(cluster.examples)
    W = m.wiimote
    assert leds[0] == W.LED1 and leds[-1] == W.LED1  # modeling
    assert leds_while_recording == {W.LED1 | W.LED4}


def test_the_leds_show_the_phase_and_the_recording(m):
    W, controller = m.wiimote, m.controller
    assert controller.led_mask("MODELING", False) == W.LED1
    assert controller.led_mask("TRAINING", False) == W.LED2
    assert controller.led_mask("TRAINING", True) == W.LED2 | W.LED4
    bpy.context.scene.demoblend.phase = "TRAINING"
    assert controller.scene_phase() == "TRAINING" and m.commands.active_phase() == "TRAINING"


# ---------------------------------------------------------------------------------------
# The WiiMote mapping and the keymap: the same rows, the same operators
# ---------------------------------------------------------------------------------------

#: recorded after the two demonstrations, and what each does with the default mapping
PRESSES = ("left", "minus", "minus", "plus", "right", "two", "one", "down", "two")


def test_recorded_wiimote_presses_and_the_keymap_run_the_same_operators(rig, m, tmp_path):
    path = tmp_path / "presses.dbtake"
    demos = take_with_presses(path, PRESSES, kind="pointing")
    scene = bpy.context.scene
    assert bpy.ops.demoblend.stream(take=str(path)) == {"FINISHED"}
    by_wiimote = cluster_state(scene)
    clusters, active, phase = by_wiimote
    (name, gesture, active_example, examples), (new_name, new_gesture, _, new_examples) = clusters
    assert (name, gesture) == ("presses", "POINTING") and len(examples) == 2
    # left: example 1 active; minus, minus, plus: its mark one frame back; right: example 2 again
    marks = [mark for _action, mark, _trim in examples]
    assert marks == [expected_mark(demos[0][0], demos[0][1]) - 1, expected_mark(demos[1][0], demos[1][1])]
    assert active_example == 1
    # one: a new cluster of the active one's gesture, made active; down: training; two: modeling again
    assert (new_name, new_gesture, new_examples) == ("Pointing", "POINTING", ())
    assert active == 1 and phase == "MODELING"

    # the same presses as keys, on the same two takes: the add-on keymap's items for the rows
    scene = new_scene_with_rig()
    (tmp_path / "keys").mkdir()
    take_with_presses(tmp_path / "keys" / "presses.dbtake", kind="pointing")  # the same, without the presses
    assert bpy.ops.demoblend.stream(take=str(tmp_path / "keys" / "presses.dbtake")) == {"FINISHED"}
    keys = {}
    for keymap in bpy.context.window_manager.keyconfigs.addon.keymaps:
        for item in keymap.keymap_items:
            if item.idname == "demoblend.command_run" and keymap.name == "3D View":
                keys[item.properties.name] = item
    for button in PRESSES:
        command = m.commands.binding("wiimote", button, scene.demoblend.phase)
        item = keys[command]  # every row the WiiMote runs has its key
        assert item.shift and item.alt
        assert bpy.ops.demoblend.command_run(name=item.properties.name) == {"FINISHED"}, button
    assert cluster_state(scene) == by_wiimote


def test_keys_run_the_modeling_rows_without_a_stream_and_refuse_what_needs_one(rig, m, tmp_path):
    scene = bpy.context.scene
    with pytest.raises(RuntimeError, match="Start the stream first"):
        bpy.ops.demoblend.command_run(name="record_toggle")
    with pytest.raises(RuntimeError, match="No cluster"):
        bpy.ops.demoblend.command_run(name="param_nudge_back")
    assert bpy.ops.demoblend.command_run(name="cluster_new") == {"FINISHED"}
    cluster = m.model.active_cluster(scene)
    assert cluster.name == "Pointing" and cluster.armature == rig
    before = cluster_state(scene)
    with pytest.raises(RuntimeError, match="has no examples"):
        bpy.ops.demoblend.command_run(name="example_step_next")
    with pytest.raises(RuntimeError, match="has no examples"):
        bpy.ops.demoblend.command_run(name="param_mark")  # B without a take: the active example's mark
    assert cluster_state(scene) == before
    assert bpy.ops.demoblend.command_run(name="phase_toggle") == {"FINISHED"}
    assert scene.demoblend.phase == "TRAINING"


def test_the_preferences_edit_a_binding_and_the_new_binding_takes_effect(rig, m, tmp_path):
    commands, P = m.commands, m.preferences
    prefs = bpy.context.preferences.addons[PACKAGE].preferences
    # the defaults: the modeling mapping; training leaves the D-pad to the followed target
    for button, (modeling, training) in P.DEFAULT_MAPPING.items():
        assert commands.binding("wiimote", button, "MODELING") == modeling
        if training:
            assert commands.binding("wiimote", button, "TRAINING") == training
    assert prefs.wiimote_training_right == ""
    assert commands.binding("wiimote", "right", "TRAINING") == commands.BINDINGS[("wiimote", "right")]
    (tmp_path / "edited").mkdir()
    (tmp_path / "default").mkdir()
    demos = take_with_presses(tmp_path / "edited" / "plus.dbtake", ("left", "plus"))
    take_with_presses(tmp_path / "default" / "plus.dbtake", ("left", "plus"))
    marked = [expected_mark(start, stroke) for start, stroke, _end in demos]
    try:
        prefs.wiimote_modeling_plus = "example_step_next"  # as the field in Preferences > Add-ons sets it
        assert commands.binding("wiimote", "plus", "MODELING") == "example_step_next"
        assert bpy.ops.demoblend.stream(take=str(tmp_path / "edited" / "plus.dbtake")) == {"FINISHED"}
        cluster = m.model.find_cluster(bpy.context.scene, "plus")
        # left made example 1 active, + (now: the next example) example 2; no mark moved
        assert cluster.active_example_index == 1
        assert [m.actions.param_frame(e.action) for e in cluster.examples] == marked
        prefs.wiimote_modeling_plus = ""  # empty: the every-phase binding (the follow's tilt toggle)
        assert commands.binding("wiimote", "plus", "MODELING") == commands.BINDINGS[("wiimote", "plus")] \
            == "target_tilt_toggle"
    finally:
        prefs.wiimote_modeling_plus = P.DEFAULT_MAPPING["plus"][0]
    # the default again: + nudges the mark of example 1 (made active by left) one frame forward
    assert commands.binding("wiimote", "plus", "MODELING") == "param_nudge_forward"
    new_scene_with_rig()
    assert bpy.ops.demoblend.stream(take=str(tmp_path / "default" / "plus.dbtake")) == {"FINISHED"}
    cluster = m.model.find_cluster(bpy.context.scene, "plus")
    assert cluster.active_example_index == 0
    assert [m.actions.param_frame(e.action) for e in cluster.examples] == [marked[0] + 1, marked[1]]


def test_the_view_row_cycles_the_viewport_perspective_orthographic_camera(m):
    screen = bpy.data.screens["Layout"]
    area = next(a for a in screen.areas if a.type == "VIEW_3D")
    region = area.spaces.active.region_3d
    region.view_perspective = "PERSP"
    with bpy.context.temp_override(screen=screen, area=area, space_data=area.spaces.active):
        seen = []
        for _ in range(3):
            assert bpy.ops.demoblend.command_run(name="view_cycle") == {"FINISHED"}
            seen.append(region.view_perspective)
        assert seen == ["ORTHO", "PERSP", "ORTHO"]  # no camera: it is left out
        camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
        bpy.context.scene.collection.objects.link(camera)
        bpy.context.scene.camera = camera
        assert bpy.ops.demoblend.command_run(name="view_cycle") == {"FINISHED"}
        assert region.view_perspective == "CAMERA"
        assert bpy.ops.demoblend.command_run(name="view_cycle") == {"FINISHED"}
        assert region.view_perspective == "PERSP"


def test_while_a_target_is_followed_the_d_pad_moves_it_in_either_phase(rig, m, ext, tmp_path):
    follow, problem = ext("demoblend_addon.training.follow"), ext("demoblend_addon.training.problem")
    take_with_presses(tmp_path / "reach.dbtake", kind="reaching")
    take_with_presses(tmp_path / "dpad.dbtake", ("right", "right"), kind="reaching")
    assert bpy.ops.demoblend.stream(take=str(tmp_path / "reach.dbtake")) == {"FINISHED"}
    scene = bpy.context.scene
    cluster = m.model.find_cluster(scene, "reach")
    cluster.k = 2
    target = bpy.data.objects.new("Goal", None)
    scene.collection.objects.link(target)
    target.location = rig.matrix_world @ rig.pose.bones["hand.R"].head
    bpy.context.view_layer.update()
    assert scene.demoblend.phase == "MODELING"
    job = follow.FollowJob(lambda context: follow.FollowSession(context, problem.spec_from_cluster(cluster), target))
    job.start(bpy.context)
    try:
        assert m.commands.active_phase() == "TRAINING"  # the followed target has the D-pad
        before = target.location.copy()
        assert bpy.ops.demoblend.stream(take=str(tmp_path / "dpad.dbtake")) == {"FINISHED"}
        assert (target.location - before).length == pytest.approx(2 * follow.NUDGE_M, abs=1e-6)
        dpad = m.model.find_cluster(scene, "dpad")
        assert dpad.active_example_index == 1  # the last take, no example step
    finally:
        job.request_stop("test")
        job.step(bpy.context)
    assert m.commands.active_phase() == "MODELING"
