"""Real human motion: a pointing cluster from the Perception Neuron BVH takes.

Eight pointing gestures (24 fps, centimetres, Y up) with their hand-annotated emphasis
frames as parameterization frames: time alignment of examples of different timing, and
a 2-DOF pointing solve on the real data.
"""

import json
import pathlib

import numpy as np
import pytest

import solver
from solver import quat
from solver.align import aligned_timeline
from solver.bvh import parse_bvh, read_bvh

# Real human pointing gestures, shipped with the tests (LGPL-2.1 data, see its README).
DATA = pathlib.Path(__file__).resolve().parents[1] / "data" / "pn-gestures"

INDEX_TIP = "RightHandIndex3"


@pytest.fixture(scope="module")
def phases():
    return json.loads((DATA / "phases.json").read_text())


@pytest.fixture(scope="module")
def takes(phases):
    """(motion, emphasis frame): the frame number as annotated, 1-based like Blender's."""
    out = []
    for name in sorted(phases):
        motion = read_bvh(DATA / name)
        assert motion.n_frames == phases[name]["frames"]
        out.append((motion, phases[name]["phases"]["emphasis"]["frame"]))
    return out


@pytest.fixture(scope="module")
def cluster(takes):
    return solver.Cluster([m.clip(e) for m, e in takes], "pointing")


def world_pose(skeleton, rotations, root):
    translations = np.zeros(rotations.shape[:-2] + (skeleton.n_joints, 3))
    translations[..., 0, :] = root
    return skeleton.fk(rotations, translations)


def test_bvh_takes_load_in_blender_units(takes):
    motion, frame = takes[0]
    emphasis = frame - 1  # the row of the file's 1-based frame
    sk = motion.skeleton
    assert sk.names[0] == "Hips"  # the static "reference" root was dropped
    assert np.isclose(motion.fps, 24.0, atol=1e-2)
    pos, _ = world_pose(sk, motion.rotations, motion.root_translation)
    hand = pos[:, sk.index("RightHand")]
    head = pos[:, sk.index("Head")]
    # Z up, metres: the hand starts near the hip (about 0.93 m) and rises at the stroke.
    assert 0.85 < hand[0, 2] < 1.0
    assert hand[emphasis, 2] > hand[0, 2] + 0.15
    assert 1.5 < head[0, 2] < 1.8
    for other, _ in takes[1:]:
        assert other.skeleton.same_structure(sk)


def test_alignment_of_real_examples_of_different_timing(takes, cluster):
    clips = cluster.clips
    lead_ins = np.array([c.lead_in for c in clips])
    assert lead_ins.max() - lead_ins.min() > 0.5  # the takes really differ in timing
    weights = np.linspace(1.0, 2.0, len(clips))
    timeline = aligned_timeline(clips, weights)
    p = timeline.param_index
    # Source frames are the takes' own frame numbers: the annotated emphasis frames.
    assert np.allclose(timeline.sample_frames[:, p], [e for _, e in takes])
    w = weights / weights.sum()
    assert p == round(float(w @ lead_ins) * timeline.fps)
    # Whole blend of two takes of different timing: at the aligned param frame it is the
    # param-frame blend, and the hand is up where both takes have it up.
    i, j = int(np.argmin(lead_ins)), int(np.argmax(lead_ins))
    motion = cluster.blend_motion([i, j], [0.5, 0.5])
    pose, root = cluster.blend_param_pose([i, j], [0.5, 0.5])
    frame = int(motion.param_index)
    assert quat.angle_between(motion.rotations[frame], pose).max() < 1e-7
    sk = cluster.skeleton
    pos, _ = world_pose(sk, motion.rotations, motion.root_translation)
    hand_z = pos[:, sk.index("RightHand"), 2]
    assert hand_z[frame] > hand_z[0] + 0.15


def pointing_axis(takes):
    """The index tip bone's own direction (towards its End Site), in its local frame."""
    end = takes[0][0].end_sites[INDEX_TIP]
    return end / np.linalg.norm(end)


def test_pointing_solve_on_real_gestures(takes, cluster):
    axis = pointing_axis(takes)
    constraint = solver.PointingConstraint(INDEX_TIP, axis=axis)
    blender = solver.InverseBlender(cluster, constraint, k=6)
    sk = cluster.skeleton
    tip = sk.index(INDEX_TIP)
    rng = np.random.default_rng(0)
    for pair in ([0, 1], [2, 3], [1, 6]):
        # A target the cluster can point at: 2.5 m along the ray of a blend of two takes.
        weights = rng.dirichlet([2.0, 2.0])
        pose, root = cluster.blend_param_pose(pair, weights)
        pos, rot = world_pose(sk, pose, root)
        target = pos[tip] + 2.5 * quat.rotate(rot[tip], axis)
        result = blender.solve(target)
        rbf = blender.rbf(target)
        assert result.error <= rbf.error
        assert result.error < 1e-3, (pair, result.error, rbf.error)
        # The baked motion points there at its param frame.
        motion = blender.blend_motion(result)
        mpos, mrot = world_pose(sk, motion.rotations, motion.root_translation)
        f = int(motion.param_index)
        ray = quat.rotate(mrot[f, tip], axis)
        to_target = target - mpos[f, tip]
        assert np.linalg.norm(ray - to_target / np.linalg.norm(to_target)) < 2e-3


def test_bvh_errors_name_the_problem():
    with pytest.raises(solver.SolverError, match="cannot read"):
        read_bvh(DATA / "missing.bvh")
    with pytest.raises(solver.SolverError, match="HIERARCHY"):
        parse_bvh("MOTION Frames: 1")
    text = (DATA / "pointcenter2.bvh").read_text()
    cut = text[: text.index("MOTION") + 200]
    with pytest.raises(solver.SolverError, match="frames"):
        parse_bvh(cut)


def test_chain_blend_matches_full_fk_on_the_bvh_rig(takes, cluster):
    # The BVH rig has a rotated root rest frame (Y up -> Z up) and a moving root.
    axis = pointing_axis(takes)
    blender = solver.InverseBlender(cluster, solver.PointingConstraint(INDEX_TIP, axis=axis, origin=(0.01, 0.0, 0.0)), k=5)
    rng = np.random.default_rng(1)
    indices = np.array([[0, 2, 4, 6, 7]])
    weights = rng.dirichlet(np.ones(5), size=(1, 3))
    world = blender.chain_blend.world(*blender.chain_blend.gather(indices), weights)[INDEX_TIP]
    sk = cluster.skeleton
    tip = sk.index(INDEX_TIP)
    for b in range(3):
        pose, root = cluster.blend_param_pose(indices[0], weights[0, b])
        pos, rot = world_pose(sk, pose, root)
        assert np.allclose(world[0, b, 0], pos[tip] + quat.rotate(rot[tip], [0.01, 0.0, 0.0]), atol=1e-12)
        assert np.allclose(world[0, b, 1], quat.rotate(rot[tip], axis), atol=1e-12)


SMALL_BVH = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT arm
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.04
0 90 0 0 0 0 10 0 0
1 90 0 0 5 0 20 0 0
"""


def test_small_bvh_parses():
    motion = parse_bvh(SMALL_BVH, source="small.bvh")
    assert motion.n_frames == 2 and motion.fps == pytest.approx(25.0)
    assert motion.skeleton.names == ("hips", "arm")


@pytest.mark.parametrize("old, new, message", [
    ("CHANNELS 3 Zrotation", "CHANNELS x Zrotation", r"CHANNELS count of joint 'arm' must be an integer, found 'x'"),
    ("CHANNELS 3 Zrotation", "CHANNELS -1 Zrotation", r"CHANNELS count of joint 'arm' must be at least 0"),
    ("CHANNELS 3 Zrotation", "CHANNELS 99 Zrotation", r"CHANNELS count of joint 'arm' is 99"),
    ("Frames: 2", "Frames: two", r"Frames must be an integer, found 'two'"),
    ("Frames: 2", "Frames: 0", r"Frames must be at least 1"),
    ("Frame Time: 0.04", "Frame Time: fast", r"Frame Time must be a number, found 'fast'"),
    ("Frame Time: 0.04", "Frame Time: inf", r"Frame Time must be finite"),
    ("OFFSET 0 10 0", "OFFSET 0 ten 0", r"OFFSET of joint 'arm' must be a number, found 'ten'"),
    ("OFFSET 0 5 0", "OFFSET 0 5 nan", r"End Site OFFSET of joint 'arm' must be finite, found 'nan'"),
    ("1 90 0 0 5 0 20 0 0", "1 90 0 0 five 0 20 0 0",
     r"MOTION value 'five' \(frame 2, channel 5\) is not a number"),
    ("1 90 0 0 5 0 20 0 0", "1 90 0 0 5 0 20 nan 0",
     r"MOTION value 'nan' \(frame 2, channel 8\) is not finite"),
    ("1 90 0 0 5 0 20 0 0", "1 90 0 0 5 0 20 0 -inf",
     r"MOTION value '-inf' \(frame 2, channel 9\) is not finite"),
])
def test_bvh_bad_numbers_name_the_file_and_the_value(old, new, message):
    assert old in SMALL_BVH
    with pytest.raises(solver.SolverError, match=r"^BVH 'small.bvh': " + message):
        parse_bvh(SMALL_BVH.replace(old, new, 1), source="small.bvh")


@pytest.mark.parametrize("cut_before", ["MOTION", "Frames:", "Frame Time:", "0 90 0 0 0"])
def test_bvh_truncated_after_the_hierarchy_names_the_file(cut_before):
    text = SMALL_BVH[:SMALL_BVH.index(cut_before)]
    with pytest.raises(solver.SolverError, match=r"^BVH 'small.bvh': (unexpected end of file|MOTION has 0 numbers)"):
        parse_bvh(text, source="small.bvh")


def test_bvh_truncated_inside_the_hierarchy_names_the_file():
    text = SMALL_BVH[:SMALL_BVH.index("JOINT arm") + 12]
    with pytest.raises(solver.SolverError, match=r"^BVH 'small.bvh': unexpected end of file"):
        parse_bvh(text, source="small.bvh")
    with pytest.raises(solver.SolverError, match=r"^BVH 'empty.bvh': not a BVH file"):
        parse_bvh("", source="empty.bvh")


# -- frames: the annotated frame numbers are the clips' frame numbers ----------------------------


def test_annotated_frames_and_seconds_agree_on_the_clips(takes, phases):
    for (motion, frame), name in zip(takes, sorted(phases)):
        clip = motion.clip(frame)
        assert clip.frame_start == 1.0 and clip.trim == (1.0, float(motion.n_frames))
        assert clip.param_index == frame - 1
        # phases.json gives seconds too: the same frame, counted from frame 1.
        seconds = phases[name]["phases"]["emphasis"]["seconds"]
        assert round(float(clip.frame_at(seconds))) == frame
    # The last frame is a valid frame number; one past it is not.
    motion, _ = takes[0]
    assert motion.clip(motion.n_frames).param_index == motion.n_frames - 1
    with pytest.raises(solver.SolverError, match="outside its trim range"):
        motion.clip(motion.n_frames + 1)


# -- pointing on a BVH rig: the axis comes from the rig -------------------------------------------


AXES_BVH = """HIERARCHY
ROOT hips
{
  OFFSET 0 90 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    JOINT arm_l
    {
      OFFSET 15 20 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      End Site
      {
        OFFSET 20 0 5
      }
    }
    JOINT arm_r
    {
      OFFSET -15 20 0
      CHANNELS 3 Zrotation Xrotation Yrotation
      JOINT hand_r
      {
        OFFSET -25 0 0
        CHANNELS 3 Zrotation Xrotation Yrotation
      }
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.04
0 90 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0 0
"""


def test_bone_axis_on_a_bvh_rig_comes_from_children_and_end_sites():
    sk = parse_bvh(AXES_BVH, source="axes.bvh").skeleton
    assert not sk.has_bone_frames
    expected = {
        "arm_l": ([20.0, 0.0, 5.0], "tip"),                 # its End Site
        "arm_r": ([-1.0, 0.0, 0.0], "child 'hand_r'"),      # toward its one child
        "spine": ([0.0, 1.0, 0.0], "children"),             # the mean of its children's offsets
        "hand_r": ([-1.0, 0.0, 0.0], "parent"),             # a leaf without End Site: its parent's way
        "hips": ([0.0, 1.0, 0.0], "child 'spine'"),
    }
    for joint, (vector, source) in expected.items():
        axis, how = sk.bone_axis(joint)
        assert how == source, joint
        assert np.allclose(axis, np.array(vector) / np.linalg.norm(vector)), joint
    # A Blender rig (bone frames along +Y): its bones' +Y, whether or not tails are known.
    from demoblend_addon import humanoid
    blender_rig = solver.skeleton_from_bone_table(*humanoid.bone_table())
    assert blender_rig.has_bone_frames
    assert blender_rig.bone_axis("index_03.R")[1] == "tip"
    no_tails = solver.Skeleton.from_rest_matrices(blender_rig.names, blender_rig.parents, blender_rig.rest_matrices)
    for joint in ("index_03.R", "hand.R", "spine_02"):
        assert np.allclose(blender_rig.bone_axis(joint)[0], [0.0, 1.0, 0.0])
        assert no_tails.bone_axis(joint) == (pytest.approx(np.array([0.0, 1.0, 0.0])), "+Y")


def test_default_pointing_axis_on_the_real_bvh_rig_is_the_end_site(takes, cluster):
    sk = cluster.skeleton
    unbound = solver.PointingConstraint(INDEX_TIP)
    with pytest.raises(solver.SolverError, match="has no axis yet"):
        unbound.local_vectors()
    blender = solver.InverseBlender(cluster, unbound, k=6)
    bound = blender.constraints.constraints[0]
    assert bound.axis_source == "tip" and unbound.axis is None
    assert np.allclose(bound.axis, pointing_axis(takes))
    # Blender's "+Y" would be far off on this rig: the finger does not lie along Y.
    assert np.degrees(np.arccos(abs(bound.axis[1]))) > 45.0
    # ... and a constraint with the default axis reaches targets the finger really points at.
    rng = np.random.default_rng(0)
    for pair in ([0, 1], [2, 3], [1, 6]):
        pose = cluster.blend_world(pair, rng.dirichlet([2.0, 2.0]))
        target = pose.position(INDEX_TIP) + 2.5 * pose.direction(INDEX_TIP, bound.axis)
        result = blender.solve(target)
        assert result.error < 1e-3
        ray = blender.world_pose(result)
        to_target = target - ray.position(INDEX_TIP)
        assert np.linalg.norm(ray.direction(INDEX_TIP, bound.axis) - to_target / np.linalg.norm(to_target)) < 2e-3
    assert solver.PointingConstraint(INDEX_TIP, axis=(0.0, 1.0, 0.0)).bind(sk).axis_source == "given"


# -- common start and leave-one-out on the real takes ----------------------------------------------


def test_common_start_undoes_where_and_facing_the_takes_were_recorded(takes):
    """The takes recorded at other spots and facings (as a mocap library has them): with
    floor_heading, the leave-one-out sweep is as good as on the takes as recorded; blended
    as recorded, it is much worse."""
    from solver.blend import moved_to_start, root_start
    clips = [m.clip(e) for m, e in takes]
    scattered = [clips[0]]
    for i, clip in enumerate(clips[1:], start=1):
        # The takes recorded around a 2 m circle, each facing out from its centre.
        position, heading = root_start(clip)
        angle = 2.0 * np.pi * i / len(clips)
        goal = position + 2.0 * np.array([np.cos(angle) - 1.0, np.sin(angle), 0.0])
        moved, _, _ = moved_to_start(clip, position, heading, goal, heading + angle, True)
        scattered.append(moved)
    position = solver.PositionConstraint(INDEX_TIP)

    def loo_median(cluster):
        blender = solver.InverseBlender(cluster, position, k=4)
        sweep = blender.solve_batch(blender.example_targets(), exclude=range(cluster.n_examples))
        return float(np.median(sweep.errors))

    reference = loo_median(solver.Cluster(clips, common_start="floor_heading"))
    normalised = solver.Cluster(scattered, common_start="floor_heading")
    assert loo_median(normalised) == pytest.approx(reference, rel=1e-6)
    assert loo_median(solver.Cluster(scattered)) > 3.0 * reference
    # Every take's first frame now stands where the first take's does, facing its way.
    starts = [root_start(c) for c in normalised.clips]
    assert np.allclose([s[0][:2] for s in starts], starts[0][0][:2], atol=1e-9)
    assert np.allclose([s[1] for s in starts], starts[0][1], atol=1e-9)


def test_a_y_up_target_on_the_real_cluster_is_reported_as_such(cluster):
    blender = solver.InverseBlender(cluster, solver.PositionConstraint(INDEX_TIP), k=6)
    inside = blender.example_targets()[[0, 3]].mean(axis=0)
    x, y, z = inside
    result = blender.solve([x, z, -y])  # the same point as a Y-up tool writes it
    assert not result.reached and result.outside_cover and result.y_up_suspected
    assert result.cover_distance > 0.5
    assert "Y-up" in result.hint and INDEX_TIP in result.hint
