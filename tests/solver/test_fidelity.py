"""Capture fidelity (issue 14): the torso, shoulders, elbows and legs of the tracker mapping.

Reaches built from the synthetic performer's T-pose (a floor reach, a high reach, an
across-body reach, a walk), real human motion from the Perception Neuron gestures
(`tests/data/pn-gestures`, FK'd by `tests/support/independent_performer.py`, which shares
no code with the solver) for the elbow's continuity, and the T-pose checks on good,
drooped, raised and swapped T-poses of that same real skeleton.
"""

import math

import numpy as np
import pytest

from demoblend_addon import humanoid
from sample_rigs import performer
from solver import quat, skeleton_from_bone_table
from solver.mapping import TposeRefused, TrackerMapper
from solver.tpose_checks import check_tpose, failed
from tests.support import independent_performer as ip

RIG = skeleton_from_bone_table(*humanoid.bone_table())
MAP = humanoid.BONE_MAP
OFFSETS = performer.tracker_point_offsets()
UP = np.array([0.0, 0.0, 1.0])


def _tpose():
    plan = performer._plan("pointing", 0)
    return performer.tracker_samples_clean(performer.perform(plan, np.linspace(0.3, 1.2, 30)))


@pytest.fixture(scope="module")
def calibrated():
    mapper = TrackerMapper(RIG, MAP, tracker_point_offsets=OFFSETS)
    burst = _tpose()
    mapper.calibrate(burst)
    mean = {part: (p.mean(axis=0), quat.normalize(q[0])) for part, (p, q) in burst.items()}
    left, right = mean["hand.L"][0], mean["hand.R"][0]
    lateral = (left - right) * [1.0, 1.0, 0.0]
    lateral /= np.linalg.norm(lateral)
    # the performer's left and front in capture space, and the same on the rig
    turn = np.array(mapper.calibration.alignment_rotation)
    frame = {"lateral": lateral, "forward": np.cross(lateral, UP)}
    frame.update(rig_lateral=quat.rotate(turn, frame["lateral"]), rig_forward=quat.rotate(turn, frame["forward"]))
    return mapper, mean, frame


def _turned(sample, pivot, rotation, shift=np.zeros(3)):
    """A tracker sample turned by `rotation` about `pivot`, then moved by `shift`."""
    position, q = sample
    return (pivot + quat.rotate(rotation, position - pivot) + shift, quat.multiply(rotation, q))


def _reach(mean, frame, *, lean_deg=0.0, drop=0.0, hands=None, travel=np.zeros(3)):
    """One frame of trackers: the trunk leaning forward `lean_deg` about the spine tracker,
    the body `drop` m lower and moved by `travel`, each hand at `hands[side]` (capture space)
    or where the lean carries it."""
    pivot = mean["spine"][0]
    lean = quat.from_axis_angle(frame["lateral"], math.radians(lean_deg) * -1.0)
    shift = travel - UP * drop
    out = {part: _turned(mean[part], pivot, lean, shift) for part in ("spine", "head")}
    for side in "LR":
        part = f"hand.{side}"
        position, q = _turned(mean[part], pivot, lean, shift)
        if hands and side in hands:
            position = hands[side]
        out[part] = (position, q)
    return out


def _world(out):
    return RIG.fk(out.rotations, out.translations)


def _angle(a, b):
    return math.degrees(math.acos(np.clip(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)), -1.0, 1.0)))


# -- legs ---------------------------------------------------------------------------------------


def test_a_floor_reach_keeps_both_feet_on_the_floor_with_bent_knees(calibrated):
    mapper, mean, frame = calibrated
    mapper.reset()
    rest, _ = RIG.fk(RIG.rest_pose())
    floor = lambda p: p - UP * float(p @ UP)
    target = {s: floor(mean["spine"][0]) + frame["forward"] * 0.45 + frame["lateral"] * (0.15 if s == "L" else -0.15)
              + UP * 0.12 for s in "LR"}
    frames = [_reach(mean, frame, lean_deg=50.0 * k, drop=0.35 * k, hands=target if k == 1.0 else None)
              for k in np.linspace(0.0, 1.0, 25)]
    ankles = []
    for trackers in frames:
        out = mapper.map(trackers)
        pos, _ = _world(out)
        ankles.append(pos[[RIG.index("foot.L"), RIG.index("foot.R")]])
    # planted: the feet did not move while the body went down
    assert np.allclose(ankles, ankles[0], atol=1e-9)
    assert out.root_position[2] < rest[RIG.index("hips"), 2] - 0.25        # the body went down
    for side in "LR":
        ankle, toe = pos[RIG.index(f"foot.{side}")], pos[RIG.index(f"toe.{side}")]
        # where they stood at rest (within the performer's sway at calibration), on the floor
        assert np.allclose(ankle, rest[RIG.index(f"foot.{side}")], atol=2e-3)
        assert toe[2] == pytest.approx(rest[RIG.index(f"toe.{side}"), 2], abs=1e-9)
        hip, knee = pos[RIG.index(f"thigh.{side}")], pos[RIG.index(f"shin.{side}")]
        bend = _angle(knee - hip, ankle - knee)
        assert bend > 40.0, side
        # the knee bends forward, over the toes' side of the hip-ankle line
        assert float((knee - 0.5 * (hip + ankle)) @ frame["rig_forward"]) > 0.05
    # no bone of the rig below the floor
    assert pos[:, 2].min() > -1e-6
    # the trunk leans as the performer's did (the pelvis takes the spine tracker's tilt),
    # and a little further to bring the hands, beyond the arms and clavicles, within reach
    trunk = pos[RIG.index("neck")] - pos[RIG.index("hips")]
    assert 48.0 < _angle(trunk, UP) < 50.0 + 2 * 10.0 + 1.0          # at most 10 degrees per arm
    still = TrackerMapper(RIG, MAP, mapper.calibration, tracker_point_offsets=OFFSETS, follow_shoulders=False)
    for trackers in frames:
        fixed = still.map(trackers)
    gap = lambda o, s: np.linalg.norm(o.wrist_positions[s] - o.wrist_targets[s])
    for side in "LR":
        assert gap(out, side) < gap(fixed, side) - 0.02                  # shoulders and trunk lent reach
    trunk_fixed = np.subtract(*(_world(fixed)[0][[RIG.index("neck"), RIG.index("hips")]]))
    assert _angle(trunk_fixed, UP) == pytest.approx(50.0, abs=3.0)


def test_the_spine_tracker_tilts_the_pelvis_unless_worn_loosely(calibrated):
    mapper, mean, frame = calibrated
    loose = TrackerMapper(RIG, MAP, tracker_point_offsets=OFFSETS, heading_only=True)
    loose.calibrate(_tpose())
    lean = _reach(mean, frame, lean_deg=20.0)
    for m, pelvis, least in ((mapper, 20.0, 18.0), (loose, 0.0, 5.0)):
        m.reset()
        out = m.map(lean)
        hips_up = quat.rotate(out.root_rotation, [0.0, 1.0, 0.0])      # the hips bone points up
        assert _angle(hips_up, UP) == pytest.approx(pelvis, abs=1.0)
        # either way the head takes the tracked orientation, the spine bending in between
        pos, rot = _world(out)
        head_rest = quat.from_matrix(RIG.rest_matrices[RIG.index("head"), :3, :3])
        tilted = quat.multiply(quat.from_axis_angle(frame["rig_lateral"], math.radians(-20.0)), head_rest)
        assert abs(float(np.sum(rot[RIG.index("head")] * tilted))) == pytest.approx(1.0, abs=1e-3)
        trunk = pos[RIG.index("neck")] - pos[RIG.index("hips")]
        assert _angle(trunk, UP) > least


def test_legs_step_only_when_the_root_travels_far(calibrated):
    mapper, mean, frame = calibrated
    mapper.reset()
    steps = np.linspace(0.0, 0.8, 81)                   # 0.8 m walked forward, 1 cm a frame
    feet = []
    for d in steps:
        # knees a little bent, as a walker's (a straight-legged root gliding forward would
        # have to stretch the legs)
        out = mapper.map(_reach(mean, frame, drop=0.08, travel=frame["forward"] * d))
        pos, _ = _world(out)
        feet.append(pos[RIG.index("foot.L")])
    feet = np.array(feet)
    moved = np.linalg.norm(np.diff(feet, axis=0), axis=-1)
    # planted between steps: a foot moves on a handful of frames, by a step each time
    assert np.count_nonzero(moved > 1e-6) <= 3
    assert moved.max() > 0.25
    assert np.allclose(feet[:, 2], feet[0, 2], atol=1e-9)   # at the floor all the way


# -- shoulders ---------------------------------------------------------------------------------


def _shoulder_motion(mapper, mean, frame, side, target):
    mapper.reset()
    low = mapper.map(_reach(mean, frame))
    pos_low, _ = _world(low)
    out = mapper.map(_reach(mean, frame, hands={side: target}))
    pos, _ = _world(out)
    j = RIG.index(f"upper_arm.{side}")
    return pos[j] - pos_low[j], out


def test_a_high_reach_elevates_the_clavicle(calibrated):
    mapper, mean, frame = calibrated
    shoulder = mean["hand.R"][0] * 0.0 + 0.5 * (mean["hand.L"][0] + mean["hand.R"][0])
    target = shoulder - frame["lateral"] * 0.25 + UP * 0.55
    moved, out = _shoulder_motion(mapper, mean, frame, "R", target)
    assert float(moved @ UP) > 0.03
    assert out.reached["R"]
    # a hand held low leaves the clavicle at rest
    low = shoulder - frame["lateral"] * 0.2 - UP * 0.5
    moved_low, _ = _shoulder_motion(mapper, mean, frame, "R", low)
    assert np.linalg.norm(moved_low) < 0.005


def test_an_across_body_reach_protracts_the_clavicle(calibrated):
    mapper, mean, frame = calibrated
    centre = 0.5 * (mean["hand.L"][0] + mean["hand.R"][0])
    target = centre + frame["lateral"] * 0.30 + frame["forward"] * 0.35 - UP * 0.05   # right hand, far left
    moved, out = _shoulder_motion(mapper, mean, frame, "R", target)
    assert float(moved @ frame["rig_forward"]) > 0.03
    assert float(moved @ frame["rig_lateral"]) > 0.0                                 # toward the midline
    assert out.reached["R"] and out.clearance["R"] >= 0.0


def test_a_target_just_beyond_the_arm_is_reached_by_the_shoulder(calibrated):
    mapper, mean, frame = calibrated
    still = TrackerMapper(RIG, MAP, mapper.calibration, tracker_point_offsets=OFFSETS, follow_shoulders=False)
    centre = 0.5 * (mean["hand.L"][0] + mean["hand.R"][0])
    reach = mapper.arms["L"].upper_length + mapper.arms["L"].lower_length
    lent, out_of_reach = 0, 0
    for ahead in np.linspace(0.4, 1.2, 41):
        trackers = _reach(mean, frame, hands={"L": centre + frame["lateral"] * 0.15 + frame["forward"] * ahead})
        fixed = still.map(trackers)
        pos, _ = _world(fixed)
        beyond = float(np.linalg.norm(fixed.wrist_targets["L"] - pos[RIG.index("upper_arm.L")])) - reach
        out = mapper.map(trackers)
        if 0.0 < beyond <= 0.04:
            # beyond the arm from a still shoulder: the clavicle lends the reach
            assert not fixed.reached["L"] and out.reached["L"], beyond
            lent += 1
        elif beyond > 0.3:
            # far beyond what a shoulder can lend: the closest arm pose, straight toward the target
            assert not out.reached["L"]
            out_of_reach += 1
    assert lent >= 2 and out_of_reach >= 2


def test_the_trunk_leans_for_a_target_the_clavicle_cannot_bring_in_reach(calibrated):
    mapper, mean, frame = calibrated
    still = TrackerMapper(RIG, MAP, mapper.calibration, tracker_point_offsets=OFFSETS, follow_shoulders=False)
    centre = 0.5 * (mean["hand.L"][0] + mean["hand.R"][0])
    leaned = 0
    for ahead in np.linspace(0.6, 1.0, 21):
        # the left hand hangs at the side (well within reach), the right reaches ahead
        trackers = _reach(mean, frame, hands={"L": centre + frame["lateral"] * 0.2 - UP * 0.45,
                                              "R": centre - frame["lateral"] * 0.1 + frame["forward"] * ahead})
        mapper.reset()
        out, fixed = mapper.map(trackers), still.map(trackers)
        pos, rot = _world(out)
        fixed_pos, fixed_rot = _world(fixed)
        head = RIG.index("head")
        # the head keeps its tracked orientation however the trunk leans
        assert abs(float(np.sum(rot[head] * fixed_rot[head]))) == pytest.approx(1.0, abs=1e-9)
        # the trunk turns rigidly about the lowest spine joint's head
        low, top = RIG.index("spine_01"), RIG.index("neck")
        lean = _angle(pos[top] - pos[low], fixed_pos[top] - fixed_pos[low])
        assert lean <= 10.0 + 1e-6
        if lean > 1.0 and out.reached["R"]:
            leaned += 1                                          # the trunk brought the hand in reach
        gap = lambda o: np.linalg.norm(o.wrist_positions["R"] - o.wrist_targets["R"])
        assert gap(out) <= gap(fixed) + 1e-9
    assert leaned >= 2


# -- the map / map_batch twins on these motions --------------------------------------------------


def test_map_equals_map_batch_through_squat_step_and_reaches(calibrated):
    mapper, mean, frame = calibrated
    centre = 0.5 * (mean["hand.L"][0] + mean["hand.R"][0])
    frames = []
    for k in np.linspace(0.0, 1.0, 30):
        high = centre - frame["lateral"] * 0.25 + UP * 0.5 * k
        far = centre + frame["lateral"] * 0.15 + frame["forward"] * (0.5 + 0.5 * k)     # beyond the arm: the trunk leans
        frames.append(_reach(mean, frame, lean_deg=35.0 * k, drop=0.3 * k, travel=frame["forward"] * 0.5 * k,
                             hands={"R": high, "L": far}))
    single = TrackerMapper(RIG, MAP, mapper.calibration, tracker_point_offsets=OFFSETS)
    ones = [single.map(f) for f in frames]
    batch = TrackerMapper(RIG, MAP, mapper.calibration, tracker_point_offsets=OFFSETS).map_batch(
        {part: (np.array([f[part][0] for f in frames]), np.array([f[part][1] for f in frames]))
         for part in frames[0]})
    for i, one in enumerate(ones):
        assert np.allclose(one.rotations, batch.rotations[i], atol=1e-9), i
        assert np.allclose(one.translations, batch.translations[i], atol=1e-12)


# -- elbows on real human motion -----------------------------------------------------------------


@pytest.fixture(scope="module")
def real_motion():
    """The eight PN gestures performed one after another (the independent performer), as
    noise-free trackers at 60 Hz, and the source's own elbows and wrists."""
    perf = ip.Performance(ip.pn_excerpts())
    t = np.arange(0.0, perf.duration, 1.0 / 60.0)
    poses = ip.tracker_poses(perf, t)
    samples = {part: (p, ip.matrix_to_q(r)) for part, (p, r) in poses.items()}
    offsets = {part: -(ip._mounting_matrix(part).T @ ip._tracker_offsets_local()[part]) for part in ("hand.L", "hand.R")}
    tpose = (t >= perf.tpose_window[0]) & (t < perf.tpose_window[1])
    return perf, t, samples, offsets, tpose


def test_the_elbow_never_flips_between_consecutive_frames(real_motion):
    perf, t, samples, offsets, tpose = real_motion
    mapper = TrackerMapper(RIG, MAP, tracker_point_offsets=offsets)
    mapper.calibrate({part: (p[tpose], q[tpose]) for part, (p, q) in samples.items()})
    after = t >= perf.tpose_window[1]
    out = mapper.map_batch({part: (p[after], q[after]) for part, (p, q) in samples.items()})
    pos, _ = _world(out)
    for side in "LR":
        swivel = np.unwrap(out.swivel[side])
        assert np.all(np.isfinite(swivel))
        assert np.degrees(np.abs(np.diff(swivel))).max() < 10.0, side
        # the elbow's direction about the shoulder-wrist axis, frame to frame, wherever the
        # arm is bent enough for it to mean something (a flip would be ~180 degrees)
        shoulder, elbow, wrist = pos[:, RIG.index(f"upper_arm.{side}")], out.elbow_positions[side], out.wrist_positions[side]
        axis = (wrist - shoulder) / np.linalg.norm(wrist - shoulder, axis=-1, keepdims=True)
        out_of_line = (elbow - shoulder) - np.sum((elbow - shoulder) * axis, axis=-1, keepdims=True) * axis
        radius = np.linalg.norm(out_of_line, axis=-1)
        bent = (radius[1:] > 0.03) & (radius[:-1] > 0.03)
        assert np.count_nonzero(bent) > 100
        cos = np.sum(out_of_line[1:] * out_of_line[:-1], axis=-1) / np.maximum(radius[1:] * radius[:-1], 1e-12)
        assert np.degrees(np.arccos(np.clip(cos[bent], -1.0, 1.0))).max() < 20.0, side
        assert np.nanmin(out.clearance[side]) >= 0.0                   # never inside the torso


def test_the_elbow_follows_the_hands_orientation(real_motion):
    """The swivel the tracked hand and the shoulder-to-hand distance imply puts the elbow
    nearer the performer's own than the low default alone does (median angle between the
    arm planes, arms bent more than 20 degrees)."""
    perf, t, samples, offsets, tpose = real_motion
    after = t >= perf.tpose_window[1]
    truth = perf.fk(t[after])[0]
    errors = {}
    evidence = {"default": {"hand_swivel_weight": 0.0, "swivel_distance_gain": 0.0},
                "distance": {"hand_swivel_weight": 0.0}, "hand": {"swivel_distance_gain": 0.0}, "both": {}}
    for name, options in evidence.items():
        mapper = TrackerMapper(RIG, MAP, tracker_point_offsets=offsets, arm_options=options)
        mapper.calibrate({part: (p[tpose], q[tpose]) for part, (p, q) in samples.items()})
        out = mapper.map_batch({part: (p[after], q[after]) for part, (p, q) in samples.items()})
        pos, _ = _world(out)
        angles = []
        for side in "LR":
            # the source turned into the rig's space (the calibration's alignment: a turn about up)
            turn = np.array(mapper.calibration.alignment_rotation)
            src = [quat.rotate(turn, truth[:, perf.joint(f"{j}.{side}")]) for j in ("shoulder", "elbow", "wrist")]
            dst = [pos[:, RIG.index(f"{r}.{side}")] for r in ("upper_arm", "forearm", "hand")]
            n_src = np.cross(src[1] - src[0], src[2] - src[1])
            n_dst = np.cross(dst[1] - dst[0], dst[2] - dst[1])
            bend = lambda p: np.degrees(np.arccos(np.clip(np.sum((p[1] - p[0]) * (p[2] - p[1]), axis=-1) / (
                np.linalg.norm(p[1] - p[0], axis=-1) * np.linalg.norm(p[2] - p[1], axis=-1)), -1.0, 1.0)))
            bent = (bend(src) > 20.0) & (bend(dst) > 20.0)
            cos = np.sum(n_src * n_dst, axis=-1)[bent] / (np.linalg.norm(n_src, axis=-1) * np.linalg.norm(n_dst, axis=-1))[bent]
            angles.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
        errors[name] = float(np.median(np.concatenate(angles)))
    for name in ("distance", "hand"):
        assert errors[name] < errors["default"] - 2.0, errors
    assert errors["both"] < min(errors["distance"], errors["hand"]), errors
    assert errors["both"] < 15.0, errors


# -- T-pose checks --------------------------------------------------------------------------------


def _pn_tpose(droop_deg=0.0):
    perf = ip.Performance(ip.pn_excerpts()[:1], tpose_droop_deg=droop_deg)
    t = np.linspace(perf.tpose_window[0], perf.tpose_window[1], 20)
    poses = ip.tracker_poses(perf, t)
    offsets = {part: -(ip._mounting_matrix(part).T @ ip._tracker_offsets_local()[part]) for part in ("hand.L", "hand.R")}
    return {part: (p, ip.matrix_to_q(r)) for part, (p, r) in poses.items()}, offsets


def _body_points(burst, offsets):
    return {part: (p + quat.rotate(q, offsets[part]) if part in offsets else p, q) for part, (p, q) in burst.items()}


def test_tpose_checks_are_silent_on_a_good_tpose():
    burst, offsets = _pn_tpose()
    checks = check_tpose(_body_points(burst, offsets))
    assert {c.field for c in checks} == {"arm.L", "arm.R", "hands_level", "head_upright", "hands_swapped"}
    assert failed(checks) == []
    mapper = TrackerMapper(RIG, MAP, tracker_point_offsets=offsets)
    calibration = mapper.calibrate(burst)
    assert all(c["ok"] for c in calibration.tpose_checks) and len(calibration.tpose_checks) == 5
    # the shipped synthetic performer's T-pose passes too
    assert failed(check_tpose(_body_points(_tpose(), OFFSETS))) == []


@pytest.mark.parametrize("droop, word", [(10.0, "low"), (-10.0, "high")])
def test_tpose_checks_warn_on_drooped_and_raised_arms(droop, word):
    burst, offsets = _pn_tpose(droop)
    checks = {c.field: c for c in check_tpose(_body_points(burst, offsets))}
    for side, name in (("L", "left"), ("R", "right")):
        check = checks[f"arm.{side}"]
        assert not check.ok and check.severity == "warning"
        assert math.copysign(1.0, check.measured) == math.copysign(1.0, droop)
        assert abs(abs(check.measured) - abs(droop)) < 3.0
        assert check.limit == 5.0 and check.unit == "deg"
        assert check.message.startswith(f"{name} arm {abs(check.measured):.0f}° {word}")
    assert checks["hands_swapped"].ok and checks["hands_level"].ok
    # the mapper calibrates, and keeps the warnings with the calibration (never silently)
    mapper = TrackerMapper(RIG, MAP, tracker_point_offsets=offsets)
    calibration = mapper.calibrate(burst)
    stored = {c["field"]: c for c in calibration.tpose_checks}
    assert not stored["arm.L"]["ok"] and stored["arm.L"]["severity"] == "warning"
    assert [c.field for c in failed(mapper.tpose_checks)] == ["arm.L", "arm.R"]
    assert "straightened" in stored["arm.R"]["message"]
    assert type(calibration).from_dict(calibration.to_dict()).tpose_checks == calibration.tpose_checks


@pytest.mark.parametrize("droop", [10.0, -10.0])
def test_an_arm_off_level_is_straightened_before_the_calibration(droop):
    """Calibrated on a T-pose held 10 degrees off, the hands land within a couple of cm of
    where a level T-pose puts them (the eq. 1 centre raised or lowered back); calibrated as
    held, they ride ~9 cm off for the whole take."""
    good, offsets = _pn_tpose()
    sloppy, _ = _pn_tpose(droop)
    frame = {part: (p[0], q[0]) for part, (p, q) in good.items()}
    frame["hand.R"] = (good["hand.R"][0][0] + [0.25, -0.35, -0.45], good["hand.R"][1][0])   # a hand in front, low
    hands = {}
    for name, burst, check in (("level", good, True), ("straightened", sloppy, True), ("as held", sloppy, False)):
        mapper = TrackerMapper(RIG, MAP, tracker_point_offsets=offsets, check_tpose=check)
        mapper.calibrate(burst)
        hands[name] = mapper.map(frame).wrist_targets["R"]
    assert np.linalg.norm(hands["straightened"] - hands["level"]) < 0.02
    assert np.linalg.norm(hands["as held"] - hands["level"]) > 0.06


def test_tpose_checks_refuse_swapped_hand_trackers():
    burst, offsets = _pn_tpose()
    swapped = dict(burst, **{"hand.L": burst["hand.R"], "hand.R": burst["hand.L"]})
    swapped_offsets = {"hand.L": offsets["hand.R"], "hand.R": offsets["hand.L"]}
    checks = {c.field: c for c in check_tpose(_body_points(swapped, swapped_offsets))}
    assert not checks["hands_swapped"].ok and checks["hands_swapped"].severity == "error"
    assert "swapped" in checks["hands_swapped"].message
    mapper = TrackerMapper(RIG, MAP, tracker_point_offsets=swapped_offsets)
    with pytest.raises(TposeRefused) as refused:
        mapper.calibrate(swapped)
    assert [c.field for c in refused.value.checks if not c.ok] == ["hands_swapped"]
    assert mapper.calibration is None                                # nothing was calibrated


def test_tpose_checks_warn_on_a_tilted_tpose():
    burst, offsets = _pn_tpose()
    left = burst["hand.L"][0].mean(axis=0)
    right = burst["hand.R"][0].mean(axis=0)
    centre = 0.5 * (left + right)
    tilt = quat.from_axis_angle(np.cross(left - right, UP), math.radians(12.0))
    tilted = {part: (centre + quat.rotate(tilt, p - centre), quat.multiply(tilt, q)) for part, (p, q) in burst.items()}
    checks = {c.field: c for c in check_tpose(_body_points(tilted, offsets))}
    assert not checks["hands_level"].ok and not checks["head_upright"].ok


def test_a_rig_facing_plus_y_bends_its_knees_and_shoulders_its_own_way(calibrated):
    """The sample rig turned half round (facing +Y, as some imports stand): given its front,
    the knees still bend forward and the clavicles still come forward."""
    _, mean, frame = calibrated
    names, parents, heads, tails, rolls = humanoid.bone_table()
    turn = lambda p: (-p[0], -p[1], p[2])
    rig = skeleton_from_bone_table(names, parents, [turn(h) for h in heads], [turn(t) for t in tails], rolls)
    mapper = TrackerMapper(rig, MAP, tracker_point_offsets=OFFSETS, body_forward=(0.0, 1.0, 0.0))
    mapper.calibrate(_tpose())
    front = np.array([0.0, 1.0, 0.0])
    for k in np.linspace(0.0, 1.0, 10):
        out = mapper.map(_reach(mean, frame, lean_deg=30.0 * k, drop=0.3 * k))
    pos, _ = rig.fk(out.rotations, out.translations)
    for side in "LR":
        hip, knee, ankle = (pos[rig.index(f"{b}.{side}")] for b in ("thigh", "shin", "foot"))
        assert float((knee - 0.5 * (hip + ankle)) @ front) > 0.05
    centre = 0.5 * (mean["hand.L"][0] + mean["hand.R"][0])
    mapper.reset()
    still = mapper.map(_reach(mean, frame))
    ahead = mapper.map(_reach(mean, frame, hands={"R": centre + frame["lateral"] * 0.3 + frame["forward"] * 0.35}))
    moved = (rig.fk(ahead.rotations, ahead.translations)[0] - rig.fk(still.rotations, still.translations)[0])[
        rig.index("upper_arm.R")]
    assert float(moved @ front) > 0.03
