"""Modeling-phase clusters, driven through the operators as a script would.

The cluster of real human motion is the Perception Neuron pointing set (tests/data/
pn-gestures, LGPL-2.1), imported with Blender's own BVH importer; each example's
parameterization frame is marked, at its hand-annotated `emphasis` frame (phases.json),
by setting the scene frame and running `demoblend.param_mark`, as the animator would.
"""

import json
import os
import pathlib

import pytest

import bpy

import ui_layout

ROOT = pathlib.Path(__file__).resolve().parents[2]
PN_DIR = ROOT / "tests" / "data" / "pn-gestures"
PHASES = json.loads((PN_DIR / "phases.json").read_text())
FILES = sorted(PHASES)
FEW = ["pointcenter2.bvh", "pointleft2.bvh", "pointright2.bvh"]
CLUSTER = "Pointing PN"


@pytest.fixture
def mods(ext):
    class M:
        model = ext("demoblend_addon.clusters.model")
        display = ext("demoblend_addon.clusters.display")
        library = ext("demoblend_addon.clusters.library")
        versioning = ext("demoblend_addon.versioning")
        actions = ext("demoblend_addon.actions")
        anim = ext("demoblend_addon.anim")
        panels = ext("panels.clusters")
    return M


def import_pn(files, cluster=CLUSTER):
    result = bpy.ops.demoblend.examples_import_bvh(
        directory=str(PN_DIR), files=[{"name": name} for name in files], cluster=cluster, gesture="POINTING",
        global_scale=0.01)
    assert result == {"FINISHED"}
    return bpy.context.scene.demoblend.clusters[cluster]


def mark_at_emphasis(cluster, files):
    """Make each example active and mark it at its annotated emphasis frame, through the operator."""
    scene = bpy.context.scene
    for index, name in enumerate(files):
        cluster.active_example_index = index
        scene.frame_set(PHASES[name]["phases"]["emphasis"]["frame"])
        assert bpy.ops.demoblend.param_mark() == {"FINISHED"}


@pytest.fixture
def pn_cluster(mods):
    cluster = import_pn(FEW)
    mark_at_emphasis(cluster, FEW)
    return cluster


def hand_height(armature, frame):
    bpy.context.scene.frame_set(frame)
    return (armature.matrix_world @ armature.pose.bones["RightHand"].head).z


def snapshot(scene):
    """Everything a refused edit must leave alone."""
    clusters = []
    for cluster in scene.demoblend.clusters:
        examples = []
        for example in cluster.examples:
            action = example.action
            marker = action.pose_markers.get("param") if action else None
            examples.append((action.name if action else None, marker.frame if marker else None,
                             tuple(action.frame_range) if action else None))
        clusters.append((cluster.name, cluster.armature.name if cluster.armature else None,
                         cluster.active_example_index, tuple(examples)))
    return (tuple(clusters), scene.demoblend.active_cluster_index, len(bpy.data.actions), len(bpy.data.objects),
            len(bpy.data.armatures))


def save_and_reload(tmp_path, name="clusters.blend"):
    path = str(tmp_path / name)
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    return path


# ---------------------------------------------------------------------------------------
# A cluster of real human motion
# ---------------------------------------------------------------------------------------


def test_a_pointing_cluster_from_real_perception_neuron_gestures(mods):
    cluster = import_pn(FILES)
    mark_at_emphasis(cluster, FILES)
    scene = bpy.context.scene
    armatures = [obj for obj in scene.objects if obj.type == "ARMATURE"]
    # one armature of the BVH skeleton: the importer's extra rigs were deleted, the Actions kept
    assert armatures == [cluster.armature] and len(cluster.armature.data.bones) == 60
    assert len(bpy.data.armatures) == 1
    assert cluster.gesture == "POINTING" and cluster.common_start == "FLOOR_HEADING"
    assert [c.kind for c in cluster.constraints] == ["POINTING"]
    assert len(cluster.examples) == len(FILES)
    for example, name in zip(cluster.examples, FILES):
        action = example.action
        phases = PHASES[name]
        assert action.use_fake_user
        assert action.use_frame_range and mods.actions.trim(action) == (1, phases["frames"])
        assert mods.actions.param_frame(action) == phases["phases"]["emphasis"]["frame"]
        assert action.pose_markers["param"].frame == phases["phases"]["emphasis"]["frame"]
        assert mods.actions.metadata(action, "source_file") == str(PN_DIR / name)
    assert mods.model.valid_examples(cluster) == [e.action for e in cluster.examples]
    assert mods.model.cluster_problem(cluster) is None
    # the marks sit on the real stroke: the right hand is raised at every emphasis frame
    for index, name in enumerate(FILES):
        cluster.active_example_index = index
        rest = hand_height(cluster.armature, 1)
        raised = hand_height(cluster.armature, PHASES[name]["phases"]["emphasis"]["frame"])
        assert rest < 1.0 and raised > 1.15, (name, rest, raised)


def test_nudge_and_trim_edits_keep_the_mark_inside_the_trim(mods, pn_cluster):
    scene = bpy.context.scene
    pn_cluster.active_example_index = 0  # pointcenter2: 58 frames, emphasis 25
    action = pn_cluster.examples[0].action
    assert bpy.ops.demoblend.param_nudge(frames=1) == {"FINISHED"}
    assert bpy.ops.demoblend.param_nudge(frames=1) == {"FINISHED"}
    assert bpy.ops.demoblend.param_nudge(frames=-1) == {"FINISHED"}
    assert mods.actions.param_frame(action) == 26
    scene.frame_set(10)
    assert bpy.ops.demoblend.trim_set(side="START") == {"FINISHED"}
    assert bpy.ops.demoblend.trim_set(side="END", frame=50) == {"FINISHED"}
    assert mods.actions.trim(action) == (10, 50) and tuple(action.frame_range) == (10.0, 50.0)
    # NLA and exporters read the manual range: a strip made now spans the trim
    assert action.use_frame_range
    # a trim that would exclude the mark is refused and changes nothing
    before = snapshot(scene)
    with pytest.raises(RuntimeError, match="exclude the parameterization frame 26"):
        bpy.ops.demoblend.trim_set(side="START", frame=30)
    with pytest.raises(RuntimeError, match="exclude the parameterization frame 26"):
        bpy.ops.demoblend.trim_set(side="END", frame=20)
    # a mark or a nudge outside the trim too
    with pytest.raises(RuntimeError, match="outside the trim 10-50"):
        bpy.ops.demoblend.param_mark(frame=55)
    with pytest.raises(RuntimeError, match="outside the trim 10-50"):
        bpy.ops.demoblend.param_nudge(frames=-17)
    assert snapshot(scene) == before


# ---------------------------------------------------------------------------------------
# The active example on the armature, the Action Editor and the Timeline
# ---------------------------------------------------------------------------------------


def _editor(ui_mode):
    """The biggest area of the window turned into a Dope Sheet in `ui_mode`, and its override."""
    window = bpy.context.window_manager.windows[0]
    area = max(window.screen.areas, key=lambda a: a.width * a.height)
    area.type = "DOPESHEET_EDITOR"
    space = area.spaces.active
    space.ui_mode = ui_mode
    region = next(r for r in area.regions if r.type == "WINDOW")
    return space, dict(window=window, screen=window.screen, area=area, region=region)


def test_the_active_example_is_shown_and_dragging_either_marker_updates_the_other(mods, pn_cluster):
    scene = bpy.context.scene
    armature = pn_cluster.armature
    space, override = _editor("ACTION")
    bpy.context.view_layer.objects.active = armature
    pn_cluster.active_example_index = 1  # pointleft2, emphasis 41
    action = pn_cluster.examples[1].action
    assert armature.animation_data.action == action
    assert space.show_pose_markers  # the Action Editor shows the Action's own markers
    assert scene.timeline_markers["param"].frame == 41  # and the Timeline its mirror

    # drag the pose marker in the Action Editor (marker.move, what a G / drag in the marker row runs)
    for marker in action.pose_markers:
        marker.select = True
    with bpy.context.temp_override(**override):
        assert bpy.ops.marker.move(frames=3) == {"FINISHED"}
    assert mods.actions.param_frame(action) == 44
    # the UI's marker watcher (a timer; timers do not run headless, so call its tick)
    assert mods.display.watch_markers() == mods.display.WATCH_INTERVAL
    assert scene.timeline_markers["param"].frame == 44

    # drag the mirror on the Timeline: the example's mark follows
    for marker in action.pose_markers:
        marker.select = False
    space.mode = "TIMELINE"
    scene.timeline_markers["param"].select = True
    with bpy.context.temp_override(**override):
        assert bpy.ops.marker.move(frames=-5) == {"FINISHED"}
    mods.display.watch_markers()
    assert mods.actions.param_frame(action) == 39 and scene.timeline_markers["param"].frame == 39

    # a drag out of the trim snaps back; the mark stays
    assert bpy.ops.demoblend.trim_set(side="END", frame=60) == {"FINISHED"}
    with bpy.context.temp_override(**override):
        assert bpy.ops.marker.move(frames=30) == {"FINISHED"}
    mods.display.watch_markers()
    assert mods.actions.param_frame(action) == 39 and scene.timeline_markers["param"].frame == 39

    # the next example takes the armature and the mirror
    assert bpy.ops.demoblend.example_step(direction="NEXT") == {"FINISHED"}
    nxt = pn_cluster.examples[2].action
    assert armature.animation_data.action == nxt
    assert scene.timeline_markers["param"].frame == PHASES["pointright2.bvh"]["phases"]["emphasis"]["frame"]
    assert bpy.ops.demoblend.example_step(direction="NEXT") == {"FINISHED"}
    assert pn_cluster.active_example_index == 0  # wraps
    assert bpy.ops.demoblend.example_step(direction="PREVIOUS") == {"FINISHED"}
    assert pn_cluster.active_example_index == 2


def test_a_users_own_timeline_marker_named_param_is_never_moved_or_removed(mods, sample_rig):
    scene = bpy.context.scene
    own = scene.timeline_markers.new("param", frame=7)
    import_pn(FEW[:2])
    cluster = scene.demoblend.clusters[CLUSTER]
    mark_at_emphasis(cluster, FEW[:2])
    cluster.active_example_index = 0
    assert bpy.ops.demoblend.cluster_remove(cluster=CLUSTER) == {"FINISHED"}
    assert [(m.name, m.frame) for m in scene.timeline_markers] == [("param", 7)]
    assert scene.timeline_markers["param"] == own and not scene.demoblend.timeline_mirror_owned


def test_replay_in_background_plays_the_trim_once_and_puts_the_frame_back(mods, pn_cluster):
    scene = bpy.context.scene
    pn_cluster.active_example_index = 2
    armature = pn_cluster.armature
    armature.animation_data.action = None
    scene.frame_set(7)
    assert bpy.ops.demoblend.example_play("INVOKE_DEFAULT") == {"FINISHED"}
    assert scene.frame_current == 7
    assert armature.animation_data.action == pn_cluster.examples[2].action
    assert not scene.use_preview_range


# ---------------------------------------------------------------------------------------
# The .blend: save, reload, deleted Actions, linked scenes, versioning
# ---------------------------------------------------------------------------------------


def test_clusters_examples_marks_and_trims_survive_save_and_reload(mods, pn_cluster, tmp_path):
    scene = bpy.context.scene
    pn_cluster.active_example_index = 0
    bpy.ops.demoblend.trim_set(side="START", frame=5)
    assert bpy.ops.demoblend.cluster_add(name="Reach", gesture="REACHING") == {"FINISHED"}
    assert bpy.ops.demoblend.cluster_activate(cluster=CLUSTER) == {"FINISHED"}
    bpy.ops.demoblend.phase_set(phase="TRAINING")
    before = snapshot(scene)
    save_and_reload(tmp_path)
    scene = bpy.context.scene
    assert snapshot(scene) == before
    settings = scene.demoblend
    assert settings.phase == "TRAINING" and settings.schema_version == mods.versioning.SCHEMA_VERSION
    cluster = settings.clusters[CLUSTER]
    assert mods.actions.trim(cluster.examples[0].action) == (5, 58)
    assert [c.name for c in settings.clusters] == [CLUSTER, "Reach"]
    assert settings.clusters["Reach"].constraints[0].kind == "POSITION"
    # the Timeline mirror is back where the active example's mark is
    assert scene.timeline_markers["param"].frame == 25


def test_a_deleted_action_shows_as_missing_and_can_be_dropped(mods, pn_cluster, tmp_path):
    renamed = pn_cluster.examples[0].action
    renamed.name = "center, renamed"
    doomed = pn_cluster.examples[1].action
    bpy.data.actions.remove(doomed)
    save_and_reload(tmp_path)
    cluster = bpy.context.scene.demoblend.clusters[CLUSTER]
    assert cluster.examples[0].action.name == "center, renamed"  # renaming keeps the example
    assert cluster.examples[1].action is None
    assert mods.model.missing_count(cluster) == 1
    assert mods.model.cluster_problem(cluster) == "cluster 'Pointing PN': k = 8 is more than its 2 examples"
    assert len(mods.model.valid_examples(cluster)) == 2
    # the panel flags it; selecting it and the example tools say why they cannot act
    cluster.active_example_index = 1
    assert bpy.context.scene.timeline_markers.get("param") is None
    log = []
    item = mods.panels.DEMOBLEND_UL_cluster_examples
    item.draw_item(None, bpy.context, ui_layout.CheckingLayout(log), cluster, cluster.examples[1], 0, cluster,
                   "active_example_index")
    assert any("Missing" in text for text in ui_layout.labels(log))
    with pytest.raises(RuntimeError, match="missing"):
        bpy.ops.demoblend.param_mark()
    assert bpy.ops.demoblend.example_remove() == {"FINISHED"}
    assert [e.action.name for e in cluster.examples] == ["center, renamed", "pointright2"]
    # dropping missing examples before the active one keeps the same example active
    cluster.examples.add()  # another missing one, at the front
    cluster.examples.move(len(cluster.examples) - 1, 0)
    cluster.active_example_index = 2
    assert bpy.ops.demoblend.examples_remove_missing() == {"FINISHED"}
    assert cluster.examples[cluster.active_example_index].action.name == "pointright2"


def test_removing_an_example_keeps_its_action_unless_asked(mods, pn_cluster):
    first = pn_cluster.examples[0].action.name
    assert bpy.ops.demoblend.cluster_duplicate(name="Copy") == {"FINISHED"}
    assert bpy.ops.demoblend.cluster_activate(cluster=CLUSTER) == {"FINISHED"}
    pn_cluster = bpy.context.scene.demoblend.clusters[CLUSTER]
    pn_cluster.active_example_index = 0
    assert bpy.ops.demoblend.example_remove() == {"FINISHED"}
    assert first in bpy.data.actions and len(pn_cluster.examples) == 2
    # asked to delete, but the duplicate still uses it: kept
    second = pn_cluster.examples[0].action.name
    assert bpy.ops.demoblend.example_remove(delete_action=True) == {"FINISHED"}
    assert second in bpy.data.actions
    # removed from the copy too, now it goes
    assert bpy.ops.demoblend.cluster_activate(cluster="Copy") == {"FINISHED"}
    copy = bpy.context.scene.demoblend.clusters["Copy"]
    copy.active_example_index = 1
    assert copy.examples[1].action.name == second
    assert bpy.ops.demoblend.example_remove(delete_action=True) == {"FINISHED"}
    assert second not in bpy.data.actions


def test_a_scene_linked_into_another_file_loads_and_reads_without_errors(mods, pn_cluster, tmp_path):
    source = str(tmp_path / "source.blend")
    bpy.context.scene.name = "Modeling"
    bpy.ops.wm.save_as_mainfile(filepath=source)
    bpy.ops.wm.read_homefile(use_empty=True)
    with bpy.data.libraries.load(source, link=True) as (src, dst):
        dst.scenes = ["Modeling"]
    linked = next(s for s in bpy.data.scenes if s.library is not None)
    # appended beside it, the scene brings its Actions, and its clusters point at them
    with bpy.data.libraries.load(source, link=False) as (src, dst):
        dst.scenes = ["Modeling"]
    appended = next(s for s in bpy.data.scenes if s.library is None and s.name.startswith("Modeling"))
    copy = appended.demoblend.clusters[CLUSTER]
    assert [a.library for _e, a in mods.model.example_actions(copy)] == [None, None, None]
    assert mods.display.sync(appended) == 23  # its active example (the last imported), shown
    assert appended.timeline_markers["param"].frame == 23
    bpy.data.scenes.remove(appended)
    save_and_reload(tmp_path, "host.blend")  # load_post runs over the linked scene
    linked = next(s for s in bpy.data.scenes if s.library is not None)
    cluster = linked.demoblend.clusters[CLUSTER]
    assert [mods.actions.param_frame(a) for _e, a in mods.model.example_actions(cluster)] == [25, 41, 23]
    assert mods.display.sync(linked) is None and mods.versioning.upgrade_scene(linked) == 0
    # the source gone: its Actions are missing, nothing crashes
    os.remove(source)
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "host.blend"))
    for scene in bpy.data.scenes:
        for other in scene.demoblend.clusters:
            mods.model.example_actions(other)
            mods.model.cluster_problem(other)


def test_versioning_upgrades_a_file_saved_before_clusters_on_load_and_is_idempotent(mods, pn_cluster, tmp_path):
    scene = bpy.context.scene
    # what an older DemoBlend left: schema 1, a cluster without constraints, an example without a fake user
    scene.demoblend.schema_version = 1
    pn_cluster.constraints.clear()
    pn_cluster.examples[0].action.use_fake_user = False
    save_and_reload(tmp_path)  # the load_post step runs
    scene = bpy.context.scene
    cluster = scene.demoblend.clusters[CLUSTER]
    assert scene.demoblend.schema_version == mods.versioning.SCHEMA_VERSION
    assert [c.kind for c in cluster.constraints] == ["POINTING"] and cluster.examples[0].action.use_fake_user
    assert mods.versioning.upgrade_scene(scene) == 0  # a second run changes nothing
    scene.demoblend.schema_version = 1
    assert mods.versioning.upgrade_scene(scene) == 1
    assert [c.kind for c in cluster.constraints] == ["POINTING"]


# ---------------------------------------------------------------------------------------
# Libraries
# ---------------------------------------------------------------------------------------


def test_a_cluster_library_round_trips_through_an_asset_catalog(mods, pn_cluster, tmp_path):
    pn_cluster.k = 2
    pn_cluster.sigma = 0.3
    library_path = tmp_path / "lib" / "pointing.blend"
    assert bpy.ops.demoblend.cluster_export_library(filepath=str(library_path)) == {"FINISHED"}
    # the current file is as it was: no asset marks, no export metadata
    assert all(e.action.asset_data is None for e in pn_cluster.examples)
    catalogs = mods.library.read_catalogs(str(library_path.parent / "blender_assets.cats.txt"))
    assert list(catalogs) == [CLUSTER]
    text = (library_path.parent / "blender_assets.cats.txt").read_text()
    assert "VERSION 1" in text and f"{catalogs[CLUSTER]}:{CLUSTER}:{CLUSTER}" in text
    # a second cluster in the same asset library folder adds its catalog beside the first
    assert bpy.ops.demoblend.cluster_duplicate(name="Pointing copy") == {"FINISHED"}
    assert bpy.ops.demoblend.cluster_export_library(filepath=str(library_path.parent / "copy.blend")) == {"FINISHED"}
    assert bpy.ops.demoblend.cluster_export_library(filepath=str(library_path), cluster=CLUSTER) == {"FINISHED"}
    catalogs2 = mods.library.read_catalogs(str(library_path.parent / "blender_assets.cats.txt"))
    assert set(catalogs2) == {CLUSTER, "Pointing copy"} and catalogs2[CLUSTER] == catalogs[CLUSTER]

    # the library itself: the examples are assets in the cluster's catalog
    bpy.ops.wm.open_mainfile(filepath=str(library_path))
    assets = sorted(a.name for a in bpy.data.actions if a.asset_data is not None)
    assert assets == ["pointcenter2", "pointleft2", "pointright2"]
    assert {a.asset_data.catalog_id for a in bpy.data.actions} == {catalogs[CLUSTER]}
    assert all("DemoBlend example" in [t.name for t in a.asset_data.tags] for a in bpy.data.actions)

    # an empty file imports the cluster: examples, marks, trims, settings, armature
    bpy.ops.wm.read_homefile(use_empty=True)
    assert bpy.ops.demoblend.cluster_import_library(filepath=str(library_path)) == {"FINISHED"}
    scene = bpy.context.scene
    cluster = scene.demoblend.clusters[CLUSTER]
    assert cluster.k == 2 and cluster.sigma == pytest.approx(0.3) and cluster.gesture == "POINTING"
    assert cluster.common_start == "FLOOR_HEADING" and [c.kind for c in cluster.constraints] == ["POINTING"]
    assert [e.action.name for e in cluster.examples] == ["pointcenter2", "pointleft2", "pointright2"]
    assert [mods.actions.param_frame(e.action) for e in cluster.examples] == [25, 41, 23]
    assert [mods.actions.trim(e.action) for e in cluster.examples] == [(1, 58), (1, 89), (1, 63)]
    assert cluster.armature is not None and cluster.armature.name in scene.objects
    # one copy of each: the armature's own Action is the appended example, not a second one
    assert sorted(a.name for a in bpy.data.actions) == ["pointcenter2", "pointleft2", "pointright2"]
    assert cluster.armature.animation_data.action in [e.action for e in cluster.examples]
    assert len(bpy.data.objects) == 1 and "_demoblend_library_name" not in cluster.armature
    assert all(e.action.asset_data is None for e in cluster.examples)
    assert mods.model.cluster_problem(cluster) is None
    assert all(e.action.use_fake_user for e in cluster.examples)
    # importing it again would make two clusters of one name: refused, nothing added
    before = snapshot(scene)
    with pytest.raises(RuntimeError, match="already a cluster named 'Pointing PN'"):
        bpy.ops.demoblend.cluster_import_library(filepath=str(library_path))
    assert snapshot(scene) == before
    with pytest.raises(RuntimeError, match="no cluster 'Nope'"):
        bpy.ops.demoblend.cluster_import_library(filepath=str(library_path), cluster="Nope")
    assert snapshot(scene) == before


# ---------------------------------------------------------------------------------------
# Cluster editing and bad input
# ---------------------------------------------------------------------------------------


def test_cluster_add_rename_duplicate_activate_remove(mods, sample_rig):
    scene = bpy.context.scene
    assert bpy.ops.demoblend.bone_map_detect() == {"FINISHED"}
    assert bpy.ops.demoblend.cluster_add(gesture="POINTING") == {"FINISHED"}
    assert bpy.ops.demoblend.cluster_add(gesture="POURING") == {"FINISHED"}
    assert bpy.ops.demoblend.cluster_add(gesture="POINTING") == {"FINISHED"}
    settings = scene.demoblend
    assert [c.name for c in settings.clusters] == ["Pointing", "Pouring", "Pointing.001"]
    assert settings.active_cluster_index == 2
    pointing, pouring = settings.clusters[0], settings.clusters[1]
    assert pointing.armature == sample_rig and pointing.effector_role == "index_03.R"
    assert pouring.effector_role == "hand.R"
    assert [(c.kind, round(c.height_low, 2), round(c.height_high, 2)) for c in pouring.constraints] == [
        ("PLANAR", 0.05, 0.25), ("HEIGHT_RANGE", 0.05, 0.25)]
    assert bpy.ops.demoblend.cluster_rename(name="Point far") == {"FINISHED"}
    assert bpy.ops.demoblend.cluster_activate(cluster="Pouring") == {"FINISHED"}
    pouring.k = 3
    assert bpy.ops.demoblend.cluster_duplicate() == {"FINISHED"}
    copy = settings.clusters["Pouring.001"]
    assert copy.k == 3 and len(copy.constraints) == 2 and settings.active_cluster_index == 3
    assert bpy.ops.demoblend.cluster_remove(cluster="Point far") == {"FINISHED"}
    assert [c.name for c in settings.clusters] == ["Pointing", "Pouring", "Pouring.001"]
    # removing a cluster before the active one keeps the same one active
    assert settings.clusters[settings.active_cluster_index].name == "Pouring.001"
    assert bpy.ops.demoblend.cluster_remove() == {"FINISHED"}
    assert [c.name for c in settings.clusters] == ["Pointing", "Pouring"]
    assert settings.phase == "MODELING"
    assert bpy.ops.demoblend.phase_set() == {"FINISHED"} and settings.phase == "TRAINING"
    assert bpy.ops.demoblend.phase_set() == {"FINISHED"} and settings.phase == "MODELING"


def test_bad_input_gives_its_message_and_changes_nothing(mods, pn_cluster, sample_rig, tmp_path):
    scene = bpy.context.scene
    # two clusters with one name
    before = snapshot(scene)
    with pytest.raises(RuntimeError, match="already a cluster named 'Pointing PN'"):
        bpy.ops.demoblend.cluster_add(name=CLUSTER)
    assert bpy.ops.demoblend.cluster_add(name="Other", gesture="REACHING") == {"FINISHED"}
    before = snapshot(scene)
    with pytest.raises(RuntimeError, match="already a cluster named 'Pointing PN'"):
        bpy.ops.demoblend.cluster_rename(name=CLUSTER)
    with pytest.raises(RuntimeError, match="needs a name"):
        bpy.ops.demoblend.cluster_rename(name="  ")
    assert snapshot(scene) == before

    # an empty cluster: its example tools do not run, and it cannot be trained
    other = scene.demoblend.clusters["Other"]
    assert mods.model.cluster_problem(other) == "cluster 'Other' has 0 usable examples; it needs at least 2"
    for call in (bpy.ops.demoblend.param_mark, bpy.ops.demoblend.param_nudge, bpy.ops.demoblend.example_play,
                 bpy.ops.demoblend.trim_set, bpy.ops.demoblend.example_remove):
        with pytest.raises(RuntimeError, match="has no examples"):
            call()
    with pytest.raises(RuntimeError, match="has no examples"):
        bpy.ops.demoblend.example_step()
    with pytest.raises(RuntimeError, match="no example Actions to export"):
        bpy.ops.demoblend.cluster_export_library(filepath=str(tmp_path / "empty.blend"))
    assert not (tmp_path / "empty.blend").exists()
    assert snapshot(scene) == before

    # an example from another armature: the sample rig's Action on the BVH skeleton
    action = bpy.data.actions.new("Sample wave")
    slot = action.slots.new(id_type="OBJECT", name=sample_rig.name)
    bag = mods.anim.ensure_channelbag(action, slot)
    mods.anim.write_channels(bag, {'pose.bones["hand.R"].location': [[0, 0, 0], [0, 0.1, 0]]}, [1, 10])
    bpy.ops.demoblend.cluster_activate(cluster=CLUSTER)
    before = snapshot(scene)
    with pytest.raises(RuntimeError, match=r"animates 1 bones armature .* does not have \(hand.R\)"):
        bpy.ops.demoblend.example_add(action="Sample wave")
    with pytest.raises(RuntimeError, match="already an example"):
        bpy.ops.demoblend.example_add(action="pointleft2")
    with pytest.raises(RuntimeError, match="no Action named"):
        bpy.ops.demoblend.example_add(action="nothing such")
    assert snapshot(scene) == before

    # a BVH import with one bad file among good ones: nothing of it stays
    bad = tmp_path / "broken.bvh"
    bad.write_text("HIERARCHY\nROOT Hips\n{\n  OFFSET 0 0\n")
    (tmp_path / "pointhere2.bvh").write_bytes((PN_DIR / "pointhere2.bvh").read_bytes())
    with pytest.raises(RuntimeError, match="broken.bvh"):
        bpy.ops.demoblend.examples_import_bvh(directory=str(tmp_path),
                                              files=[{"name": "pointhere2.bvh"}, {"name": "broken.bvh"}],
                                              global_scale=0.01)
    assert snapshot(scene) == before
    with pytest.raises(RuntimeError, match="broken.bvh"):
        bpy.ops.demoblend.examples_import_bvh(directory=str(tmp_path), files=[{"name": "broken.bvh"}],
                                              cluster="New from broken")
    assert snapshot(scene) == before and "New from broken" not in scene.demoblend.clusters

    # Blender's BVH importer switched off: said so, nothing imported
    import addon_utils

    addon_utils.disable("io_anim_bvh", default_set=False)
    try:
        with pytest.raises(RuntimeError, match="BVH importer is not enabled"):
            bpy.ops.demoblend.examples_import_bvh(directory=str(tmp_path), files=[{"name": "pointhere2.bvh"}])
    finally:
        addon_utils.enable("io_anim_bvh", default_set=False)
    assert snapshot(scene) == before

    # a cluster without its character cannot go to a library (it could not come back)
    armature, pn_cluster.armature = pn_cluster.armature, None
    with pytest.raises(RuntimeError, match="has no armature: set its character before exporting"):
        bpy.ops.demoblend.cluster_export_library(filepath=str(tmp_path / "orphan.blend"), cluster=CLUSTER)
    assert not (tmp_path / "orphan.blend").exists()
    pn_cluster.armature = armature


def test_an_action_of_the_armature_is_added_as_an_example(mods, pn_cluster):
    scene = bpy.context.scene
    imported = import_pn(["pointhere2.bvh"], cluster="Here")
    assert bpy.ops.demoblend.cluster_activate(cluster=CLUSTER) == {"FINISHED"}
    here = imported.examples[0].action
    pn_cluster.armature.animation_data.action = here
    assert bpy.ops.demoblend.example_add() == {"FINISHED"}
    assert pn_cluster.examples[-1].action == here and pn_cluster.active_example_index == 3
    assert scene.timeline_markers.get("param") is None  # unmarked: nothing on the Timeline yet
    scene.frame_set(PHASES["pointhere2.bvh"]["phases"]["emphasis"]["frame"])
    assert bpy.ops.demoblend.param_mark() == {"FINISHED"}
    assert scene.timeline_markers["param"].frame == mods.actions.param_frame(here)


def test_the_panels_draw_the_clusters_examples_and_phase(mods, pn_cluster):
    assert mods.actions.clear_param_frame(pn_cluster.examples[1].action)
    log = ui_layout.draw(mods.panels.DEMOBLEND_PT_clusters)
    assert ("template_list", "clusters") in log and ("prop", "phase") in log and ("prop", "optimizer") in log
    log = ui_layout.draw(mods.panels.DEMOBLEND_PT_cluster_examples)
    assert ("template_list", "examples") in log and ("operator", "demoblend.param_mark") in log
    rows = []
    for example in pn_cluster.examples:
        row = []
        mods.panels.DEMOBLEND_UL_cluster_examples.draw_item(
            None, bpy.context, ui_layout.CheckingLayout(row), pn_cluster, example, 0, pn_cluster,
            "active_example_index")
        rows.append(ui_layout.labels(row))
    assert rows[0] == ["pointcenter2", "param 25", "1-58  2.38 s"]
    assert rows[1][1] == "unmarked"
    settings = bpy.context.scene.demoblend
    log = []
    mods.panels.DEMOBLEND_UL_clusters.draw_item(None, bpy.context, ui_layout.CheckingLayout(log), settings,
                                                 pn_cluster, 0, settings, "active_cluster_index")
    assert ui_layout.labels(log) == [CLUSTER, "Pointing · 3"]
    assert "Clusters: 1" in ui_layout.labels(ui_layout.draw(bpy.types.DEMOBLEND_PT_main))


def test_the_core_calls_a_controller_command_makes_edit_and_show_in_one_line(mods, pn_cluster):
    scene = bpy.context.scene
    model = mods.model
    assert model.ensure_cluster(scene, CLUSTER) == pn_cluster  # a take named after a cluster fills it
    made = model.ensure_cluster(scene, "From take", "REACHING", pn_cluster.armature)
    assert model.active_cluster(scene) == made and [c.kind for c in made.constraints] == ["POSITION"]
    model.set_active_cluster(scene, pn_cluster)
    assert model.step_example(pn_cluster, -1) == pn_cluster.examples[1]  # from the last: the one before
    assert model.mark_param(pn_cluster, 45) == 45 and scene.timeline_markers["param"].frame == 45
    assert model.nudge_param(pn_cluster, -1) == 44 and scene.timeline_markers["param"].frame == 44
    assert model.set_trim(pn_cluster, start=30) == (30, 89)
    with pytest.raises(model.ClusterError, match="exclude"):
        model.set_trim(pn_cluster, end=40)
    action = pn_cluster.examples[0].action
    other = model.add_cluster(scene, "Second", "POINTING", pn_cluster.armature)
    model.add_example(other, action)  # the same Action in two clusters: each keeps it
    assert pn_cluster.armature.animation_data.action == action and scene.timeline_markers["param"].frame == 25
