"""Capture measured against an independent truth: the check sees a calibration error.

The performer (`tests/support/independent_performer.py`) is real human motion (a
Perception Neuron gesture) with trackers strapped onto the source skeleton; the truth is
that skeleton's own FK, scaled by the body ratio measured from the two skeletons. A take
goes through the public operators onto real rigs in Blender. The reconstruction check must
pass a correct calibration and FAIL one that is 3 % off (and one without eq. 1 on a
smaller body) — a check that cannot fail measures nothing. The device streams come
from encoders that are not the project's (python-osc, cobs + crc, struct from devices.md),
pinned here against published vectors so they can be trusted as references.
"""

import math

import numpy as np
import pytest

from demoblend_addon.devices import mdv1, takefile, vmc, wiimote
from tests.support import independent_performer as ip

# Reachable-frame median hand error (mm) a correct calibration stays under on the sample rig
# and that a 3 % scale error must exceed: the right hand works ~0.5 m from the shoulder-height
# spine point, so 3 % moves its target ~15 mm, well above the ~5 mm of sensor noise, the
# set-up sheet's ruler error and the rig's reach.
RECONSTRUCTION_BAR_MM = 8.0


@pytest.fixture(scope="module")
def take(tmp_path_factory):
    """One gesture (pointcenter2, ready .. relax): a 2 s T-pose and about 3 s of motion."""
    return ip.write_take(tmp_path_factory.mktemp("independent") / "pointcenter.dbtake",
                         ip.pn_excerpts(["pointcenter2.bvh"]), seed=3)


# ---------------------------------------------------------------------------------------
# The references themselves
# ---------------------------------------------------------------------------------------


def test_crc_library_gives_ccitt_false_check_value():
    assert ip.CRC16_CCITT_FALSE.checksum(b"123456789") == 0x29B1


def test_cobs_glove_frame_is_the_published_vector_and_the_parser_reads_it():
    # devices.md §3 / README: right glove, seq 77, t_dev 123456 us, ADC 16384, 0, 0, 0
    wire = ip.mdv1_glove_frame(1, 77, 123456, [16384, 0, 0, 0])
    assert wire == bytes.fromhex("050102014D0440E20101024001010101" "0103D4D700")
    frame = mdv1.decode(wire)
    assert (frame.hand, frame.seq, frame.t_dev_us, tuple(frame.values)) == (1, 77, 123456, (16384, 0, 0, 0))


def test_wiimote_report_and_calibration_block_match_devices_md():
    assert ip.wiimote_report([], (538, 554, 660)) == bytes.fromhex("314020868AA5")
    assert ip.wiimote_report(["a"], (512, 512, 512))[1:3] == bytes.fromhex("0008")
    assert ip.wiimote_report(["home"], (512, 512, 512))[1:3] == bytes.fromhex("0080")
    block = ip.wiimote_calibration_block((521, 521, 521), (627, 626, 632), spare=0x40)
    assert block == bytes.fromhex("828282159C9C9E38403E")
    calibration = wiimote.parse_calibration(block)
    assert tuple(calibration.zero) == (521, 521, 521) and tuple(calibration.one_g) == (627, 626, 632)


def test_vmc_stream_by_python_osc_decodes_to_the_blender_pose():
    # The project's Unity -> Blender conversion against an independent one (matrices, M R M^T).
    rng = np.random.default_rng(11)
    decoder = vmc.VmcDecoder("vmc", {"tracker:T1": "hand.R"})
    for _ in range(20):
        q = rng.normal(size=4)
        rotation = ip.q_to_matrix(q / np.linalg.norm(q))
        position = rng.uniform(-2.0, 2.0, 3)
        (sample,) = decoder.decode(ip.vmc_bundle(100.5, {"T1": (position, rotation)}), 1)
        assert sample.channel == "hand.R" and sample.t_device == pytest.approx(100.5)
        assert np.allclose(sample.data[:3], position, atol=1e-6)
        decoded = ip.q_to_matrix(np.array(sample.data[3:7]))
        assert np.degrees(ip.rotation_angle(decoded.T @ rotation)) < 1e-3


def test_source_fk_matches_the_data_sets_own_notice():
    # README of pn-gestures: in pointcenter2.bvh the right hand rises from about 0.93 m to
    # 1.31 m at the emphasis frame (Blender's importer, global_scale 0.01).
    bvh = ip.read_bvh(ip.DATA / "pointcenter2.bvh")
    rotations, translations = ip.bvh_local_channels(bvh)
    positions, _r, _e = ip.fk(bvh, rotations, translations)
    hand = positions[:, bvh.index("RightHand"), 2]
    emphasis = ip.pn_excerpts(["pointcenter2.bvh"])[0].stroke_frame
    assert hand[emphasis] == pytest.approx(1.31, abs=0.015)
    assert hand[0] == pytest.approx(0.93, abs=0.03)


def test_bad_bvh_is_refused_with_its_name(tmp_path):
    path = tmp_path / "broken.bvh"
    path.write_text("HIERARCHY\nROOT Hips\n{\n OFFSET 0 0 0\n CHANNELS 3 Xrotation Yrotation Zrotation\n}\n"
                    "MOTION\nFrames: 2\nFrame Time: 0.04\n0 0 0\n")
    with pytest.raises(ValueError, match="broken.bvh"):
        ip.read_bvh(path)


def test_take_carries_noise_dropouts_and_the_device_streams(take):
    read = takefile.read_take(take.path)
    poses = [s for s in read.samples if s.kind.name == "POSE"]
    parts = {s.channel for s in poses}
    assert parts == {"spine", "head", "hand.L", "hand.R"}
    assert {s.source for s in read.samples} == {"vmc", "glove", "wiimote"}
    expected = int(take.performance.duration * ip.TRACKER_HZ) * 4
    assert 0 < expected - len(poses) == sum(take.dropped.values())
    # a latency with jitter on the host clock, the device clock running 60 ppm fast
    spine = [s for s in poses if s.channel == "spine"]
    host = (np.array([s.t_host_ns for s in spine]) - ip.T0_NS) / 1e9
    device = np.array([s.t_device for s in spine])   # /VMC/Ext/T, an OSC float32
    assert np.std(np.diff(host)) > 1e-4
    slope = np.polyfit(host, device, 1)[0]
    assert slope - 1.0 == pytest.approx(ip.CLOCK_DRIFT, abs=1.5e-5)
    presses = [s for s in read.samples if s.channel == "buttons" and s.data[1]]
    assert len(presses) == 1 + 3 * len(take.performance.demonstrations)


# ---------------------------------------------------------------------------------------
# Through the pipeline, in Blender
# ---------------------------------------------------------------------------------------


def test_a_three_percent_scale_error_fails_the_reconstruction_check(take):
    obj = ip.add_rig("sample")
    good = ip.measure(obj, take)
    wrong = ip.measure(obj, take, calibration_edit=ip.miscalibrate(1.03))
    good_mm = float(np.median(good["hand_error_mm_reachable"]))
    wrong_mm = float(np.median(wrong["hand_error_mm_reachable"]))
    assert good_mm < RECONSTRUCTION_BAR_MM < wrong_mm, (good_mm, wrong_mm)
    assert wrong_mm > good_mm + 6.0
    # the rest of the body is measured alike and is sound on this rig
    assert np.median(good["head_deg"]) < 1.0
    assert np.median(good["finger_error"]) < 0.02
    assert good["hand_unreachable_share"] < 0.6


def test_without_eq1_a_smaller_rig_fails_the_check(take):
    obj = ip.add_rig("sample", scale=ip.SMALLER_BODY_SCALE)
    good = ip.measure(obj, take)
    unscaled = ip.measure(obj, take, calibration_edit=ip.miscalibrate(force=1.0))
    ratio = good["scale_factors"]
    assert ratio["R"] < 0.95, ratio   # eq. 1 matters on this body
    good_mm = float(np.median(good["hand_error_mm_reachable"]))
    unscaled_mm = float(np.median(unscaled["hand_error_mm_reachable"]))
    assert unscaled_mm > good_mm + 10.0, (good_mm, unscaled_mm)
    assert math.isfinite(np.median(good["elbow_deg"]))


def test_vest_segments_follow_the_source(tmp_path):
    vest = ip.write_take(tmp_path / "vest.dbtake", ip.pn_excerpts(["pointright2.bvh"]), seed=5, suit="vest")
    read = takefile.read_take(vest.path)
    assert {s.channel for s in read.samples if s.source == "vest"} == {"spine", "head", "upper_arm.R", "forearm.R",
                                                                      "hand.R"}
    errors = ip.measure_vest(ip.add_rig("sample"), vest)
    for segment, degrees in errors.items():
        # 0.2 deg of IMU noise per axis: a segment off by a mounting or a heading shows tens of degrees
        assert np.median(degrees) < 1.0 and np.max(degrees) < 5.0, (segment, np.median(degrees), np.max(degrees))
