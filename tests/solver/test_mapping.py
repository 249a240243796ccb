"""The live mapping (solver.mapping): calibration on the synthetic performer, per-frame
`map` against `map_batch`, held samples, glove curls, the IMU vest path, bone-map errors,
an A-pose rig and a Rigify-named rig."""

import json
import math

import numpy as np
import pytest

from demoblend_addon import humanoid
from sample_rigs import performer
from solver import SolverError, quat, skeleton_from_bone_table
from solver.body import FINGERS, VEST_PARTS
from solver.calibration import arms_to_tpose
from solver.fingers import finger_curl_rotations
from solver.ik import ArmChain, solve_arm_batch
from solver.mapped_pose import MappedPose
from solver.mapping import TrackerMapper
from solver.vest import VestCalibration, VestMapper

RIG = skeleton_from_bone_table(*humanoid.bone_table())
PERFORMER = performer.skeleton()
MAP = humanoid.BONE_MAP
OFFSETS = performer.tracker_point_offsets()
TRACKED = ("spine", "head", "hand.L", "hand.R")


def _tpose_burst(n=30):
    """Noise-free tracker samples of the performer holding its T-pose (a short burst)."""
    plan = performer._plan("pointing", 0)
    motion = performer.perform(plan, np.linspace(0.3, 1.2, n))
    return performer.tracker_samples_clean(motion)


@pytest.fixture(scope="module")
def mapper():
    m = TrackerMapper(RIG, MAP, tracker_point_offsets=OFFSETS)
    m.calibrate(_tpose_burst())
    return m


@pytest.fixture(scope="module")
def demo_motion():
    """About 2.5 s of the pointing take's ground truth (T-pose exit and two pointings)."""
    plan = performer._plan("pointing", 0)
    t = np.arange(int(1.5 * 120), int(5.5 * 120)) / 120.0
    return plan, performer.perform(plan, t)


def _frames(samples, i):
    return {part: (p[i], q[i]) for part, (p, q) in samples.items()}


# -- calibration ------------------------------------------------------------------------------


def _trackers_of(pose):
    """Noise-free tracker samples (capture space) of one performer pose."""
    pos, rot = PERFORMER.fk(pose)
    samples = {}
    for part, bone in performer.TRACKER_BONES.items():
        j = PERFORMER.index(bone)
        tp = pos[j] + quat.rotate(rot[j], performer._offset_local(PERFORMER, part))
        samples[part] = performer._to_capture(tp, quat.multiply(rot[j], performer._mounting(part)))
    return samples


def test_the_device_layers_copy_of_the_finger_names_is_the_vocabularys():
    # devices/ imports nothing outside its package, so the glove keeps its own copy
    from demoblend_addon.devices import glove

    assert glove.FINGERS == FINGERS


def test_calibration_puts_the_rig_hands_on_the_scaled_tracked_hands(mapper):
    # a burst of a swaying T-pose calibrates to within a fraction of a millimetre of ...
    static = TrackerMapper(RIG, MAP, tracker_point_offsets=OFFSETS)
    cal = static.calibrate(_trackers_of(PERFORMER.rest_pose()))
    assert mapper.calibration.scale_factors["hand.R"] == pytest.approx(cal.scale_factors["hand.R"], rel=1e-3)
    # ... the T-pose itself
    rest_pos, _ = RIG.fk(RIG.rest_pose())
    perf_pos, _ = PERFORMER.fk(PERFORMER.rest_pose())
    # eq. 1 measured independently: hands' midpoint p (the spine at shoulder height)
    hands = [perf_pos[PERFORMER.index(f"hand.{s}")] for s in "LR"]
    rig_hands = [rest_pos[RIG.index(f"hand.{s}")] for s in "LR"]
    p, pv = 0.5 * (hands[0] + hands[1]), 0.5 * (rig_hands[0] + rig_hands[1])
    s = np.linalg.norm(rig_hands[0] - pv) / np.linalg.norm(hands[0] - p)
    assert cal.scale_factors["hand.R"] == pytest.approx(s, rel=1e-4)
    assert s < 0.95        # longer arms than the rig's: calibration matters
    # in the T-pose the rig stands in its own T-pose, hands exactly on the rig's hands
    out = static.map(_trackers_of(PERFORMER.rest_pose()))
    pos, rot = RIG.fk(out.rotations, out.translations)
    rest_rot = RIG.fk(RIG.rest_pose())[1]
    for side in "LR":
        j = RIG.index(f"hand.{side}")
        assert np.linalg.norm(pos[j] - rest_pos[j]) < 1e-6
        assert quat.angle_between(rot[j], rest_rot[j]) < 1e-6
    # the performer moves the right hand (body still): the rig's wrist lands on
    # p^v + s · A · (wrist - p), A the calibration's turn from capture to armature space
    a = np.array(cal.alignment_rotation)
    pose = PERFORMER.rest_pose()
    chain = ArmChain.from_bone_map(PERFORMER, MAP, "R")
    rng = np.random.default_rng(5)
    shoulder = perf_pos[chain.upper_arm]
    for _ in range(8):
        direction = quat.normalize(rng.normal(size=3) * [1.0, 1.0, 0.6] + [-0.4, -0.6, 0.0])
        wrist_target = shoulder + rng.uniform(0.3, 0.5) * direction
        hand_target = quat.normalize(rng.normal(size=4))
        sol = solve_arm_batch(chain, pose, wrist_target[None], hand_target[None])
        moved = sol.pose(pose)[0]
        pos_p, rot_p = PERFORMER.fk(moved)
        out = static.map(_trackers_of(moved))
        wrist_capture = performer._to_capture(pos_p[chain.hand], None)[0]
        p_capture = performer._to_capture(p, None)[0]
        expected = pv + s * quat.rotate(a, wrist_capture - p_capture)
        rig_pos, rig_rot = RIG.fk(out.rotations, out.translations)
        assert out.reached["R"]
        assert np.linalg.norm(rig_pos[RIG.index("hand.R")] - expected) < 1e-6
        assert np.allclose(out.wrist_positions["R"], rig_pos[RIG.index("hand.R")], atol=1e-9)
        # the rig's hand turns as the performer's did (both rest in the same T-pose axes)
        turned = quat.multiply(a, performer._to_capture(None, rot_p[chain.hand])[1])
        assert quat.angle_between(rig_rot[RIG.index("hand.R")], turned) < 1e-6
    # the calibration survives JSON and a new mapper
    again = TrackerMapper(RIG, MAP, json.loads(json.dumps(cal.to_dict())), tracker_point_offsets=OFFSETS)
    assert again.calibration == cal


def test_uncalibrated_and_foreign_calibrations_are_refused(mapper):
    with pytest.raises(SolverError, match="not calibrated"):
        TrackerMapper(RIG, MAP).map(_frames(_tpose_burst(2), 0))
    other = dict(MAP, **{"hand.L": "forearm.L", "forearm.L": "upper_arm.L", "upper_arm.L": "clavicle.L"})
    with pytest.raises(SolverError, match="calibrate again"):
        TrackerMapper(RIG, other, mapper.calibration)
    with pytest.raises(SolverError, match="'head' tracker"):
        TrackerMapper(RIG, MAP).calibrate({k: v for k, v in _tpose_burst(2).items() if k != "head"})


# -- one frame against a whole take -------------------------------------------------------------


def test_map_equals_map_batch_with_gaps_and_glove(mapper, demo_motion):
    _, motion = demo_motion
    rng = np.random.default_rng(11)
    samples = performer.tracker_samples_clean(motion)
    n = len(motion.t)
    # drop samples here and there (occlusions), and the glove runs at half the rate
    for part, (p, q) in samples.items():
        gone = rng.random(n) < 0.05
        p[gone] = np.nan
        q[gone] = np.nan
    curls = motion.curls.copy()
    curls[1::2] = np.nan
    a = TrackerMapper(RIG, MAP, mapper.calibration, tracker_point_offsets=OFFSETS)
    b = TrackerMapper(RIG, MAP, mapper.calibration, tracker_point_offsets=OFFSETS)
    singles = []
    for i in range(n):
        trackers = {part: (p[i], q[i]) for part, (p, q) in samples.items() if np.isfinite(p[i, 0])}
        fingers = {"glove.R": curls[i]} if np.isfinite(curls[i, 0]) else None
        singles.append(a.map(trackers, fingers))
    # in two chunks: the second continues from the first's held state
    half = n // 2
    first = b.map_batch({k: (p[:half], q[:half]) for k, (p, q) in samples.items()}, {"glove.R": curls[:half]})
    second = b.map_batch({k: (p[half:], q[half:]) for k, (p, q) in samples.items()}, {"glove.R": curls[half:]})
    assert isinstance(first, MappedPose) and first.is_batch and len(first) == half
    for k, one in enumerate(singles):
        batch = first if k < half else second
        i = k if k < half else k - half
        assert np.allclose(one.rotations, batch.rotations[i], atol=1e-9), k
        assert np.allclose(one.translations, batch.translations[i], atol=1e-12)
        assert np.allclose(one.root_position, batch.root_position[i], atol=1e-12)
        frame = batch[i]
        for side in "LR":
            assert one.reached[side] == frame.reached[side]
            assert one.clearance[side] == pytest.approx(frame.clearance[side], abs=1e-9)
            assert one.swivel[side] == pytest.approx(frame.swivel[side], abs=1e-9)
            assert np.allclose(one.wrist_positions[side], frame.wrist_positions[side], atol=1e-9)
            assert np.allclose(one.elbow_positions[side], frame.elbow_positions[side], atol=1e-9)
    # every bone's quaternion track is sign-continuous (an Action without flips)
    stacked = np.concatenate((first.rotations, second.rotations))
    assert np.all(np.sum(stacked[1:] * stacked[:-1], axis=-1) >= 0.0)
    # the toes keep their rest pose; the feet stay planted where the first frame put them
    # (within 0.1 mm: when the root rises above its rest height the straight leg's
    # soft limit lifts the ankle that little)
    for name in ("toe.L", "toe.R"):
        assert np.allclose(stacked[:, RIG.index(name)], quat.IDENTITY)
    translations = np.concatenate((first.translations, second.translations))
    pos, _ = RIG.fk(stacked, translations)
    for name in ("foot.L", "foot.R", "toe.L"):
        track = pos[:, RIG.index(name)]
        assert np.allclose(track, track[0], atol=1e-4), name


def test_missing_parts_hold_their_last_value(mapper, demo_motion):
    _, motion = demo_motion
    samples = performer.tracker_samples_clean(motion)
    m = TrackerMapper(RIG, MAP, mapper.calibration, tracker_point_offsets=OFFSETS)
    with pytest.raises(SolverError, match="'spine' tracker"):
        m.map({"hand.R": (samples["hand.R"][0][0], samples["hand.R"][1][0])})
    m.reset()
    # a hand never seen: its arm stays at rest, reported as not reached
    only_body = m.map({k: (samples[k][0][0], samples[k][1][0]) for k in ("spine", "head")})
    assert only_body.reached == {"L": False, "R": False}
    assert math.isnan(only_body.clearance["R"])
    assert np.allclose(only_body.rotations[RIG.index("forearm.R")], quat.IDENTITY)
    m.reset()
    full = m.map(_frames(samples, 10), {"glove.R": [0.5] * 5})
    later = {k: v for k, v in _frames(samples, 40).items() if k != "hand.R"}
    held = m.map(later)
    m.reset()
    m.map(_frames(samples, 10), {"glove.R": [0.5] * 5})
    explicit = m.map(dict(later, **{"hand.R": _frames(samples, 10)["hand.R"]}), {"glove.R": [0.5] * 5})
    assert np.allclose(held.rotations, explicit.rotations, atol=1e-12)
    assert np.allclose(held.wrist_targets["R"], full.wrist_targets["R"], atol=0.02)   # the body moved a little
    assert not np.allclose(held.rotations, full.rotations)
    finger = RIG.index("index_02.R")
    assert np.allclose(held.rotations[finger], full.rotations[finger])
    # POSE sample data (7 values) maps like (position, rotation) pairs; a bad sample raises
    # and is not held
    m.reset()
    rows = {k: np.concatenate((p[40], q[40])) for k, (p, q) in samples.items()}
    as_rows = m.map(rows)
    m.reset()
    assert np.allclose(as_rows.rotations, m.map(_frames(samples, 40)).rotations, atol=1e-12)
    broken = dict(rows, **{"hand.L": np.full(7, np.nan)})
    with pytest.raises(SolverError, match="'hand.L' is not finite"):
        m.map(broken)
    again = m.map({"spine": rows["spine"]})
    assert np.allclose(again.wrist_targets["L"], as_rows.wrist_targets["L"], atol=1e-12)
    batch = TrackerMapper(RIG, MAP, mapper.calibration, tracker_point_offsets=OFFSETS).map_batch(
        {k: np.concatenate((p, q), axis=1)[40:42] for k, (p, q) in samples.items()})
    assert np.allclose(batch.rotations[0], as_rows.rotations, atol=1e-9)


# -- fingers ------------------------------------------------------------------------------------


def _fingertips(sk, rotations, side):
    pos, rot = sk.fk(rotations)
    tips = {}
    for finger in FINGERS:
        j = sk.index(MAP[f"{finger}_03.{side}"])
        tips[finger] = pos[j] + quat.rotate(rot[j], np.array([0.0, 0.02, 0.0]))
    return tips


@pytest.mark.parametrize("side", ["L", "R"])
def test_glove_curls_the_fingers_toward_the_palm(mapper, side):
    chains = mapper.fingers[side]
    assert len(chains.joints) == 15
    # a flexion is a pure hinge: the axis lies across its bone (the bone's Y), never along it
    for axis in chains.axes:
        assert abs(axis[1]) < 1e-9
    open_pose = RIG.rest_pose()
    assert np.allclose(finger_curl_rotations(chains, [0.0] * 5), quat.IDENTITY)
    fist = RIG.rest_pose()
    fist[list(chains.joints)] = finger_curl_rotations(chains, [1.0] * 5)
    half = RIG.rest_pose()
    half[list(chains.joints)] = finger_curl_rotations(chains, [0.5] * 5)
    open_tips, half_tips, fist_tips = (_fingertips(RIG, p, side) for p in (open_pose, half, fist))
    palm_down = np.array([0.0, 0.0, -1.0])          # the T-posed rig's palms face down
    across = np.array([0.0, 1.0, 0.0])              # thumb side (front) -> little finger (back)
    pos, _ = RIG.fk(open_pose)
    for finger in FINGERS:
        # the tip goes to the palm's side and closes in on the knuckle as the curl grows
        assert float(np.dot(half_tips[finger] - open_tips[finger], palm_down)) > 0.01, finger
        assert float(np.dot(fist_tips[finger] - open_tips[finger], palm_down)) > 0.005, finger
        knuckle = pos[RIG.index(MAP[f"{finger}_01.{side}"])]
        reach = [np.linalg.norm(tips[finger] - knuckle) for tips in (open_tips, half_tips, fist_tips)]
        assert reach[0] > reach[1] > reach[2], finger
        # and hardly sideways: a finger curls in the plane of its bones and the palm normal
        # (read from the knuckles, within a degree of straight down on this rig)
        if finger != "thumb":
            direction = pos[RIG.index(MAP[f"{finger}_02.{side}"])] - knuckle
            sideways = np.cross(direction, palm_down)
            sideways /= np.linalg.norm(sideways)
            assert abs(float(np.dot(fist_tips[finger] - open_tips[finger], sideways))) < 0.003, finger
    # the thumb folds across the palm, toward the little finger
    assert float(np.dot(fist_tips["thumb"] - open_tips["thumb"], across)) > 0.01
    # the pointing hand shape through map(): index straight, the others curled
    out = mapper.map(_frames(_tpose_burst(2), 0), {f"glove.{side}": [0.6, 0.0, 1.0, 1.0, 1.0]})
    assert np.allclose(out.rotations[RIG.index(f"index_02.{side}")], quat.IDENTITY)
    assert quat.angle_between(out.rotations[RIG.index(f"middle_02.{side}")], quat.IDENTITY) > math.radians(80)
    with pytest.raises(SolverError, match="glove"):
        mapper.map(_frames(_tpose_burst(2), 0), {f"glove.{side}": [0.5, 0.5]})


# -- the IMU vest -------------------------------------------------------------------------------


IMU_WORLD = quat.from_axis_angle(np.array([0.0, 0.0, 1.0]), 1.1)     # IMU world -> armature


def _vest_mountings():
    rng = np.random.default_rng(9)
    mounts = {p: quat.normalize(rng.normal(size=4)) for p in VEST_PARTS}
    _, rest_rot = PERFORMER.fk(PERFORMER.rest_pose())
    # the spine sensor worn with +X forward (-Y), tilted about that axis
    worn = quat.multiply(quat.between_vectors([1.0, 0.0, 0.0], [0.0, -1.0, 0.0]),
                         quat.from_axis_angle(np.array([1.0, 0.0, 0.0]), 0.8))
    mounts["spine"] = quat.multiply(quat.conjugate(worn), rest_rot[PERFORMER.index("hips")])
    return mounts


def _imu(pose, mounts, translations=None):
    _, rot = PERFORMER.fk(pose, translations)
    out = {}
    for part in VEST_PARTS:
        seg = rot[..., PERFORMER.index("hips" if part == "spine" else part), :]
        out[part] = quat.multiply(quat.multiply(quat.conjugate(IMU_WORLD), seg), quat.conjugate(mounts[part]))
    return out


def _random_pose(rng, n=None):
    shape = () if n is None else (n,)
    pose = PERFORMER.rest_pose() if n is None else np.tile(PERFORMER.rest_pose(), (n, 1, 1))
    for name, spread in (("hips", 0.3), ("spine_02", 0.3), ("neck", 0.3), ("head", 0.5), ("upper_arm.L", 1.2),
                         ("upper_arm.R", 1.2), ("forearm.L", 1.0), ("forearm.R", 1.0), ("hand.L", 0.8),
                         ("hand.R", 0.8)):
        pose[..., PERFORMER.index(name), :] = quat.from_axis_angle(rng.normal(size=shape + (3,)),
                                                                   rng.uniform(0.0, spread, size=shape))
    return pose


def test_vest_mapper_reproduces_segment_orientations():
    mounts = _vest_mountings()
    perf_pos, _ = PERFORMER.fk(PERFORMER.rest_pose())
    hat = perf_pos[PERFORMER.index("head")] + [0.0, 0.0, 0.23]
    # the hat is matched to the top of the rig's head (its head bone is 0.21 m long)
    vest = VestMapper(RIG, MAP, position_part="head", heading_only=False, position_offset=(0.0, 0.21, 0.0))
    cal = vest.calibrate(_imu(PERFORMER.rest_pose(), mounts), hat)
    assert quat.angle_between(np.array(cal.heading), IMU_WORLD) < 1e-9
    assert cal.scale == pytest.approx(1.75 / np.dot(hat, [0, 0, 1]), rel=1e-9)
    assert VestCalibration.from_dict(json.loads(json.dumps(cal.to_dict()))) == cal
    rng = np.random.default_rng(2)
    poses = _random_pose(rng, 12)
    batch = vest.map_batch(_imu(poses, mounts), np.tile(hat, (12, 1)))
    vest.reset()
    _, rig_rot = RIG.fk(batch.rotations, batch.translations)
    _, perf_rot = PERFORMER.fk(poses)
    for part in VEST_PARTS:
        bone = MAP["root"] if part == "spine" else MAP[part]
        err = quat.angle_between(rig_rot[:, RIG.index(bone)], perf_rot[:, PERFORMER.index(bone)])
        assert np.max(err) < 1e-6, part
    # one frame at a time gives the same; a sensor missing this frame holds its value
    for i in range(3):
        one = vest.map({p: q[i] for p, q in _imu(poses, mounts).items()}, hat)
        assert np.allclose(one.rotations, batch.rotations[i], atol=1e-9)
    held = vest.map({p: q[2] for p, q in _imu(poses, mounts).items() if p != "forearm.R"})
    _, rot = RIG.fk(held.rotations, held.translations)
    assert quat.angle_between(rot[RIG.index("forearm.R")], perf_rot[2, PERFORMER.index("forearm.R")]) < 1e-6
    # the hat's travel moves the root, scaled: the rig's head top follows the scaled hat
    vest.reset()
    translations = np.zeros((PERFORMER.n_joints, 3))
    step = np.array([0.1, -0.05, -0.08])
    translations[PERFORMER.index("hips")] = quat.rotate(quat.conjugate(PERFORMER.rest_rotations[0]), step)
    stepped = vest.map(_imu(PERFORMER.rest_pose(), mounts, translations), hat + step)
    rest_pos, _ = RIG.fk(RIG.rest_pose())
    pos, _ = RIG.fk(stepped.rotations, stepped.translations)
    assert np.allclose(pos[RIG.index("hips")], rest_pos[RIG.index("hips")] + cal.scale * step, atol=1e-9)


def test_one_arm_vest_leaves_the_other_arm_at_rest():
    mounts = _vest_mountings()
    parts = ("spine", "head", "upper_arm.R", "forearm.R", "hand.R")
    vest = VestMapper(RIG, MAP)
    vest.calibrate({p: q for p, q in _imu(PERFORMER.rest_pose(), mounts).items() if p in parts})
    pose = _random_pose(np.random.default_rng(4))
    out = vest.map({p: q for p, q in _imu(pose, mounts).items() if p in parts})
    assert np.allclose(out.rotations[RIG.index("upper_arm.L")], quat.IDENTITY)
    _, rig_rot = RIG.fk(out.rotations, out.translations)
    _, perf_rot = PERFORMER.fk(pose)
    j = RIG.index("hand.R")
    assert quat.angle_between(rig_rot[j], perf_rot[j]) < 1e-6
    with pytest.raises(SolverError, match="spine"):
        VestMapper(RIG, MAP).calibrate({"head": quat.IDENTITY})


# -- bone maps and other rigs -------------------------------------------------------------------


def test_bad_bone_maps_raise_naming_the_roles():
    broken = {k: v for k, v in MAP.items() if k not in ("forearm.L", "head")}
    with pytest.raises(SolverError) as error:
        TrackerMapper(RIG, broken)
    assert "forearm.L" in str(error.value) and "head" in str(error.value)
    with pytest.raises(SolverError, match="spine"):
        TrackerMapper(RIG, dict(MAP, spine=[]))
    with pytest.raises(SolverError, match=r"hand\.R -> 'Hand_R'"):
        TrackerMapper(RIG, dict(MAP, **{"hand.R": "Hand_R"}))
    with pytest.raises(SolverError) as error:
        VestMapper(RIG, {k: v for k, v in MAP.items() if k not in ("upper_arm.R", "root")})
    assert "upper_arm.R" in str(error.value) and "root" in str(error.value)
    with pytest.raises(SolverError, match="has a parent"):
        TrackerMapper(RIG, dict(MAP, root="spine_01", spine=["spine_02", "spine_03"]))


def _mapped_positions(mapper, rig, frames, curls):
    out = mapper.map_batch(frames, {"glove.R": curls})
    pos, rot = rig.fk(out.rotations, out.translations)
    return out, pos, rot


def test_a_pose_rig_maps_like_the_t_pose_rig(mapper, demo_motion, a_pose_rig):
    _, motion = demo_motion
    a_rig, t_pose = a_pose_rig(math.radians(40.0))
    a_mapper = TrackerMapper(a_rig, MAP, rig_tpose=t_pose, tracker_point_offsets=OFFSETS)
    a_mapper.calibrate(_tpose_burst())
    frames = performer.tracker_samples_clean(motion)
    ref = TrackerMapper(RIG, MAP, mapper.calibration, tracker_point_offsets=OFFSETS)
    out_t, pos_t, _ = _mapped_positions(ref, RIG, frames, motion.curls)
    out_a, pos_a, _ = _mapped_positions(a_mapper, a_rig, frames, motion.curls)
    # the same rig once its arms are lifted: the same scale, the same wrists where reached
    assert a_mapper.calibration.scale_factors["hand.R"] == pytest.approx(mapper.calibration.scale_factors["hand.R"],
                                                                         rel=1e-9)
    for side in "LR":
        ok = out_t.reached[side] & out_a.reached[side]
        assert ok.mean() > 0.8
        j = RIG.index(f"hand.{side}")
        assert np.max(np.linalg.norm(pos_a[ok, j] - pos_t[ok, j], axis=-1)) < 1e-6
    # fingers curl toward the palm on the tilted hands too (palm normal turned 40 degrees)
    chains = a_mapper.fingers["R"]
    fist = a_rig.rest_pose()
    fist[list(chains.joints)] = finger_curl_rotations(chains, [1.0] * 5)
    tips_open, tips_fist = _fingertips(a_rig, a_rig.rest_pose(), "R"), _fingertips(a_rig, fist, "R")
    palm = quat.rotate(quat.from_axis_angle([0.0, -1.0, 0.0], math.radians(40.0)), np.array([0.0, 0.0, -1.0]))
    for finger in FINGERS:
        assert float(np.dot(tips_fist[finger] - tips_open[finger], palm)) > 0.01, finger


RIGIFY_NAMES = {
    "hips": "DEF-spine", "spine_01": "DEF-spine.001", "spine_02": "DEF-spine.002", "spine_03": "DEF-spine.003",
    "neck": "DEF-spine.004", "head": "DEF-spine.006", "clavicle": "DEF-shoulder", "upper_arm": "DEF-upper_arm",
    "forearm": "DEF-forearm", "hand": "DEF-hand", "thigh": "DEF-thigh", "shin": "DEF-shin", "foot": "DEF-foot",
    "toe": "DEF-toe", "thumb": "DEF-thumb", "index": "DEF-f_index", "middle": "DEF-f_middle", "ring": "DEF-f_ring",
    "pinky": "DEF-f_pinky",
}


def _rigify_name(name):
    base, _, side = name.partition(".")
    stem, _, number = base.rpartition("_")
    if stem in RIGIFY_NAMES and number.isdigit():     # a phalanx: index_02 -> DEF-f_index.02
        return f"{RIGIFY_NAMES[stem]}.{number}.{side}"
    return RIGIFY_NAMES[base] + (f".{side}" if side else "")


def test_rigify_naming_and_rolls_through_an_explicit_bone_map(mapper, demo_motion):
    # the sample rig under Rigify's DEF- names, every arm and finger bone rolled 90 degrees
    _, motion = demo_motion
    names, parents, heads, tails, rolls = (list(x) for x in humanoid.bone_table())
    renamed = [_rigify_name(n) for n in names]
    for i, name in enumerate(names):
        if "." in name and not name.startswith(("thigh", "shin", "foot", "toe")):
            rolls[i] = rolls[i] + (math.pi / 2 if name.endswith(".L") else -math.pi / 2)
    rigify = skeleton_from_bone_table(renamed, parents, heads, tails, rolls)
    bone_map = {}
    for role, bone in MAP.items():
        bone_map[role] = [_rigify_name(b) for b in bone] if isinstance(bone, list) else _rigify_name(bone)
    assert bone_map["index_02.L"] == "DEF-f_index.02.L" and bone_map["spine"][0] == "DEF-spine.001"
    r_mapper = TrackerMapper(rigify, bone_map, tracker_point_offsets=OFFSETS)
    r_mapper.calibrate(_tpose_burst())
    frames = performer.tracker_samples_clean(motion)
    ref = TrackerMapper(RIG, MAP, mapper.calibration, tracker_point_offsets=OFFSETS)
    _, pos_ref, _ = _mapped_positions(ref, RIG, frames, motion.curls)
    _, pos_rig, _ = _mapped_positions(r_mapper, rigify, frames, motion.curls)
    # every joint lands where it lands on the sample rig: rolls and names change nothing
    assert np.max(np.linalg.norm(pos_rig - pos_ref, axis=-1)) < 1e-6


def test_arms_to_tpose_lifts_an_a_posed_rig_to_its_t_pose(a_pose_rig):
    a_rig, expected = a_pose_rig(math.radians(40.0))
    lifted = arms_to_tpose(a_rig, MAP)
    # the same channels as the T-pose built by hand (a unit quaternion's sign is free)
    assert np.allclose(np.abs(np.sum(lifted * expected, axis=-1)), 1.0, atol=1e-9)
    rest_positions, _ = a_rig.fk(a_rig.rest_pose())
    positions, _ = a_rig.fk(lifted)
    t_positions, _ = RIG.fk(RIG.rest_pose())
    for side in "LR":
        shoulder, wrist = a_rig.index(f"upper_arm.{side}"), a_rig.index(f"hand.{side}")
        arm, rest_arm = positions[wrist] - positions[shoulder], rest_positions[wrist] - rest_positions[shoulder]
        assert abs(arm[2]) < 1e-9 < 0.1 < abs(rest_arm[2])  # level now, lowered at rest
        assert np.linalg.norm(arm) == pytest.approx(np.linalg.norm(rest_arm), abs=1e-12)
        # the lifted rig's wrist is where the T-posed sample rig has it
        assert np.allclose(positions[wrist], t_positions[RIG.index(f"hand.{side}")], atol=1e-9)
    # only the upper arms turn; a rig already in a T-pose is left as it stands
    changed = {a_rig.names[j] for j in np.flatnonzero(np.any(np.abs(lifted - a_rig.rest_pose()) > 1e-12, axis=-1))}
    assert changed == {"upper_arm.L", "upper_arm.R"}
    assert np.allclose(np.abs(arms_to_tpose(RIG, MAP)[:, 0]), 1.0, atol=1e-9)
    # a side without arm roles stays at rest
    one_armed = arms_to_tpose(a_rig, {k: v for k, v in MAP.items() if not k.endswith(".L")})
    assert np.allclose(one_armed[a_rig.index("upper_arm.L")], quat.IDENTITY)
    assert not np.allclose(one_armed[a_rig.index("upper_arm.R")], quat.IDENTITY)
