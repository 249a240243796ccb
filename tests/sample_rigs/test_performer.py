"""The synthetic performer and its shipped demonstration takes: readable, at the device
rates, bracketed by WiiMote events, reproducible to the byte, and reconstructed onto the
sample rig within the capture bars (DESIGN.md §5, issue 5)."""

import math
import pathlib

import numpy as np
import pytest

from demoblend_addon.devices.sample import Kind
from demoblend_addon.devices.takefile import read_take
from demoblend_addon import humanoid
from demoblend_addon.devices.wiimote import BUTTON_BITS
from sample_rigs import performer
from solver import skeleton_from_bone_table
from tests.support import take_analysis

TAKES = pathlib.Path(performer.__file__).resolve().parent / "takes"
RIG = skeleton_from_bone_table(*humanoid.bone_table())
TRACKER_TAKES = ("pointing", "pouring", "reaching")


@pytest.fixture(scope="module")
def takes():
    return {name: read_take(TAKES / f"{name}.dbtake") for name in performer.TAKE_NAMES}


def _rate(stamps):
    stamps = np.asarray(stamps, dtype=np.int64)
    return (len(stamps) - 1) / ((stamps[-1] - stamps[0]) / 1e9)


def _presses(take, button):
    bit = BUTTON_BITS[button]
    return [s.t_host_ns for s in take.samples
            if s.channel == "buttons" and s.kind == Kind.BUTTONS and int(s.data[1]) & bit]


def test_the_performer_is_built_otherwise_than_the_rig():
    _, _, _, tails, _ = performer.bone_table()
    assert max(t[2] for t in tails) == pytest.approx(performer.HEIGHT, abs=0.01)
    sk = performer.skeleton()
    perf_pos, _ = sk.fk(sk.rest_pose())
    rig_pos, _ = RIG.fk(RIG.rest_pose())
    i = lambda s, n: s.index(n)
    arm = lambda s, p: np.linalg.norm(p[i(s, "hand.R")] - p[i(s, "upper_arm.R")])
    torso = lambda s, p: p[i(s, "neck"), 2] - p[i(s, "hips"), 2]
    assert arm(sk, perf_pos) / arm(RIG, rig_pos) > 1.1          # longer arms
    assert torso(sk, perf_pos) / torso(RIG, rig_pos) < 1.0       # a shorter torso
    assert perf_pos[i(sk, "head"), 2] > rig_pos[i(RIG, "head"), 2] + 0.05   # and taller


@pytest.mark.parametrize("name", performer.TAKE_NAMES)
def test_takes_are_complete_and_at_the_device_rates(takes, name):
    take = takes[name]
    assert take.complete and not take.warnings
    meta = take.header["metadata"]
    assert meta["generator"] == performer.GENERATOR and meta["take"] == name and meta["seed"] == 0
    assert take.header["created_utc"] == performer.CREATED_UTC
    channels = set(take.channels())
    if name == "pointing_vest":
        expected_pose = {("vest", p) for p in ("spine", "head", "upper_arm.R", "forearm.R", "hand.R")}
        assert expected_pose | {("vrpn:Hat", "head")} <= channels
        for part in ("spine", "head", "upper_arm.R", "forearm.R", "hand.R"):
            stamps = [s.t_host_ns for s in take.samples if s.source == "vest" and s.channel == part]
            assert all(s.kind == Kind.ORIENTATION for s in take.samples if s.source == "vest"
                       and s.channel == part)
            assert _rate(stamps) == pytest.approx(100.0, rel=0.01)
        hat = [s for s in take.samples if s.source == "vrpn:Hat"]
        assert all(s.kind == Kind.POSE for s in hat)
        assert _rate([s.t_host_ns for s in hat]) == pytest.approx(100.0, rel=0.01)
    else:
        for part in ("spine", "head", "hand.L", "hand.R"):
            samples = [s for s in take.samples if s.source == "vrpn:Vicon" and s.channel == part]
            assert all(s.kind == Kind.POSE and len(s.data) == 7 for s in samples)
            assert _rate([s.t_host_ns for s in samples]) == pytest.approx(120.0, rel=0.01)
            # and the device clock ticks at exactly the camera rate
            assert np.allclose(np.diff([s.t_device for s in samples]), 1 / 120, atol=2e-6)
    glove = [s for s in take.samples if s.channel == "glove.R"]
    assert all(s.kind == Kind.SCALARS and len(s.data) == 5 and s.flags == 0 for s in glove)
    assert all(0.0 <= v <= 1.0 for s in glove for v in s.data)
    assert _rate([s.t_host_ns for s in glove]) == pytest.approx(60.0, rel=0.01)
    accel = [s for s in take.samples if s.channel == "accel"]
    assert all(s.kind == Kind.ACCEL and s.flags == 0 for s in accel)
    assert _rate([s.t_host_ns for s in accel]) == pytest.approx(100.0, rel=0.01)
    # held still, the controller feels about 1 g
    assert np.median([np.linalg.norm(s.data) for s in accel]) == pytest.approx(1.0, abs=0.05)
    stamps = [s.t_host_ns for s in take.samples]
    assert stamps == sorted(stamps)


@pytest.mark.parametrize("name", performer.TAKE_NAMES)
def test_demonstrations_are_bracketed_by_record_presses_with_the_stroke_between(takes, name):
    take = takes[name]
    meta = take.header["metadata"]
    demos = meta["demonstrations"]
    assert len(demos) >= (performer.VEST_DEMOS if name == "pointing_vest" else 12)
    home, a, b = _presses(take, "home"), _presses(take, "a"), _presses(take, "b")
    assert home == [meta["calibration"]["t_button_ns"]]
    assert len(a) == 2 * len(demos) and len(b) == len(demos)
    assert home[0] < a[0]
    window = meta["calibration"]["tpose_window_ns"]
    assert window[1] - window[0] >= 900_000_000 and window[1] == home[0]
    for k, d in enumerate(demos):
        assert (a[2 * k], b[k], a[2 * k + 1]) == (d["t_record_start_ns"], d["t_stroke_button_ns"],
                                                   d["t_record_stop_ns"])
        assert d["t_record_start_ns"] < d["t_motion_start_ns"] < d["t_stroke_ns"] < d["t_motion_end_ns"] \
            < d["t_record_stop_ns"]
        # the stroke button comes when a person would press it: within a few reports
        assert abs(d["t_stroke_button_ns"] - d["t_stroke_ns"]) < 45_000_000
        assert d["kind"] == performer.GESTURE_OF_TAKE[name]   # the gesture, under the header key "kind"
        assert 1.3 <= (d["t_record_stop_ns"] - d["t_record_start_ns"]) / 1e9 <= 3.0
    # each press is released again (edges on both sides)
    released = [s for s in take.samples if s.channel == "buttons" and int(s.data[2])]
    assert len(released) == len(a) + len(b) + 1


def test_targets_spread_over_the_front_volume(takes):
    for name in TRACKER_TAKES:
        meta = takes[name].header["metadata"]
        targets = np.array([d["target"] for d in meta["demonstrations"]])
        stance = np.array(meta["performer"]["stance"]["position"])
        yaw = math.radians(meta["performer"]["stance"]["yaw_deg"])
        # into the performer's own frame: facing -Y, feet at the origin
        c, s = math.cos(-yaw), math.sin(-yaw)
        local = (targets - stance) @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        assert np.all(local[:, 1] < -0.2), name                       # in front
        azimuth = np.degrees(np.arctan2(local[:, 0], -local[:, 1]))
        assert np.ptp(azimuth) > (45.0 if name != "pouring" else 30.0), name
        assert np.ptp(local[:, 2]) > {"pouring": 0.15, "reaching": 0.35}.get(name, 0.8), name
        durations = [(d["t_motion_end_ns"] - d["t_motion_start_ns"]) / 1e9 for d in meta["demonstrations"]]
        assert np.ptp(durations) > 0.15, name                         # varied timing


def _glove_at(take, stamp):
    glove = [s for s in take.samples if s.channel == "glove.R" and s.t_host_ns <= stamp]
    return glove[-1].data


def test_hand_shapes_and_the_pour_at_the_stroke(takes):
    pointing = takes["pointing"]
    for d in pointing.header["metadata"]["demonstrations"]:
        _, index, middle, ring, pinky = _glove_at(pointing, d["t_stroke_button_ns"])
        assert index < 0.15 and min(middle, ring, pinky) > 0.7
    reaching = takes["reaching"]
    for d in reaching.header["metadata"]["demonstrations"]:
        # open on the way, closing on the target
        early = _glove_at(reaching, (d["t_motion_start_ns"] + d["t_stroke_ns"]) // 2)
        late = _glove_at(reaching, d["t_stroke_ns"] + 200_000_000)
        assert np.mean(late[1:]) > np.mean(early[1:]) + 0.3
    # the pour: the hand rolls by most of a right angle between arriving and the stroke
    plan = performer._plan("pouring", 0)
    for demo in plan.demonstrations:
        motion = performer.perform(plan, np.array([demo.t_arrive, demo.t_stroke]))
        j = performer.skeleton().index("hand.R")
        from solver import quat
        assert math.degrees(float(quat.angle_between(motion.world[0, j], motion.world[1, j]))) > 80.0


def test_same_seed_same_bytes(tmp_path):
    written = performer.write_takes(tmp_path, seed=0)
    for name, path in written.items():
        assert path.read_bytes() == (TAKES / f"{name}.dbtake").read_bytes(), name
    total = sum(p.stat().st_size for p in TAKES.glob("*.dbtake"))
    assert total <= 5_000_000


def test_another_seed_another_performance(tmp_path):
    path = performer.record_take("pointing_vest", tmp_path, seed=1)
    assert path.read_bytes() != (TAKES / "pointing_vest.dbtake").read_bytes()


@pytest.mark.parametrize("name", TRACKER_TAKES)
def test_reconstruction_meets_the_bars(name):
    report = take_analysis.reconstruction_report(TAKES / f"{name}.dbtake", RIG, humanoid.BONE_MAP)
    assert report["frames"] > 2000
    assert report["hand_error_mm_max"] <= 5.0
    assert report["hand_error_mm_median"] <= 1.5
    assert report["elbow_in_torso_frames"] == 0
    # a few frames of a stretched arm fall beyond the rig's reach (the closest pose then)
    assert report["unreachable_frames"] < 0.06 * report["hand_frames"]
    assert report["strokes_unreachable"] <= 3
    assert report["stroke_error_mm_max"] <= 5.0
    # the calibration matters: the performer's arms are longer than the rig's
    assert report["scale_factors"]["hand.R"] < 0.95


def test_vest_take_reconstructs_segment_orientations():
    report = take_analysis.reconstruction_report(TAKES / "pointing_vest.dbtake", RIG, humanoid.BONE_MAP)
    assert report["frames"] > 600
    assert report["segment_error_deg_median"] < 1.0
    assert report["segment_error_deg_max"] < 3.0


def test_an_a_pose_rig_reconstructs_as_well(a_pose_rig):
    rig, t_pose = a_pose_rig(math.radians(35.0))
    report = take_analysis.reconstruction_report(TAKES / "reaching.dbtake", rig, humanoid.BONE_MAP, rig_tpose=t_pose)
    assert report["hand_error_mm_max"] <= 5.0 and report["elbow_in_torso_frames"] == 0
    vest = take_analysis.reconstruction_report(TAKES / "pointing_vest.dbtake", rig, humanoid.BONE_MAP, rig_tpose=t_pose)
    assert vest["segment_error_deg_max"] < 3.0
