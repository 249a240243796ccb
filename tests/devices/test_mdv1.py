"""MDV1 vest frames: encode/decode, the devices.md vector, streaming, calibration hooks."""

import math
import struct

import pytest
from hypothesis import given, settings, strategies as st

from demoblend_addon.devices import mdv1
from demoblend_addon.devices.device_clock import DeviceClock
from demoblend_addon.devices.framing import cobs_decode, crc16, encode_frame
from demoblend_addon.devices.sample import FLAG_UNCALIBRATED, FLAG_UNTRACKED, Kind

VEST_WIRE = bytes.fromhex("05010201 4D0440E2 01010240 01010101 0103D4D7 00")
IDENTITY = (1.0, 0.0, 0.0, 0.0)


def bundle(seq=1, t_dev_us=10_000, count=5, q=IDENTITY, status=0):
    return mdv1.ImuBundle(seq, t_dev_us, tuple(mdv1.SensorReading(i, q, status) for i in range(count)))


def test_devices_md_example_round_trips_byte_exactly():
    frame = mdv1.decode(VEST_WIRE)
    assert frame == mdv1.GloveFrame(hand=1, seq=77, t_dev_us=123456, values=(16384, 0, 0, 0))
    assert mdv1.encode(frame) == VEST_WIRE


def test_bundle_layout_is_little_endian_with_crc():
    q = (0.5, -0.5, 0.25, 0.0)
    wire = mdv1.encode(mdv1.ImuBundle(0x1234, 0xA1B2C3D4, (mdv1.SensorReading(3, q, 0x81),)))
    decoded = cobs_decode(wire[:-1])
    body = decoded[:-2]
    assert body == bytes([1, 1, 0x34, 0x12, 0xD4, 0xC3, 0xB2, 0xA1, 0x08, 3]) + struct.pack("<4h", 8192, -8192, 4096, 0) + b"\x81"
    assert decoded[-2:] == struct.pack("<H", crc16(body))


def test_five_sensor_bundle_round_trip_and_size():
    frame = bundle()
    wire = mdv1.encode(frame)
    assert len(wire) == 63  # 9 header + 5 x 10 + CRC 2, COBS +1, delimiter +1
    assert mdv1.decode(wire) == frame


@st.composite
def bundles(draw):
    ids = draw(st.sets(st.integers(0, 7), max_size=8))
    component = st.integers(-32768, 32767).map(lambda v: v / 16384.0)
    sensors = tuple(mdv1.SensorReading(i, tuple(draw(component) for _ in range(4)), draw(st.integers(0, 255)))
                    for i in sorted(ids))
    return mdv1.ImuBundle(draw(st.integers(0, 0xFFFF)), draw(st.integers(0, 0xFFFFFFFF)), sensors)


frames = st.one_of(
    bundles(),
    st.builds(mdv1.GloveFrame, st.integers(0, 1), st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF),
              st.lists(st.integers(0, 0xFFFF), min_size=1, max_size=10).map(tuple)),
    st.builds(mdv1.EventFrame, st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF), st.integers(0, 255),
              st.integers(0, 0xFFFF)),
)


@given(frames)
@settings(max_examples=300, deadline=None)
def test_every_frame_round_trips(frame):
    wire = mdv1.encode(frame)
    assert mdv1.decode(wire) == frame
    assert mdv1.encode(mdv1.decode(wire)) == wire


def test_encoder_rejects_what_the_format_cannot_hold():
    with pytest.raises(mdv1.Mdv1Error, match="sensor id 8"):
        mdv1.encode(mdv1.ImuBundle(0, 0, (mdv1.SensorReading(8, IDENTITY),)))
    with pytest.raises(mdv1.Mdv1Error, match="twice"):
        mdv1.encode(mdv1.ImuBundle(0, 0, (mdv1.SensorReading(1, IDENTITY), mdv1.SensorReading(1, IDENTITY))))
    with pytest.raises(mdv1.Mdv1Error, match="Q14"):
        mdv1.encode(mdv1.ImuBundle(0, 0, (mdv1.SensorReading(1, (2.5, 0, 0, 0)),)))
    with pytest.raises(mdv1.Mdv1Error, match="1..10"):
        mdv1.encode(mdv1.GloveFrame(0, 0, 0, tuple(range(11))))


def wire_of(body: bytes, crc_delta: int = 0) -> bytes:
    return encode_frame(body + struct.pack("<H", (crc16(body) + crc_delta) & 0xFFFF))


@pytest.mark.parametrize("wire, message", [
    (wire_of(mdv1.encode_body(bundle())[:-1]), "needs"),                      # truncated record
    (wire_of(mdv1.encode_body(bundle()) + b"\x00"), "needs"),                 # trailing byte
    (wire_of(b"\x02" + mdv1.encode_body(bundle())[1:]), "version 2"),
    (wire_of(b"\x01\x09" + bytes(8)), "type 9"),
    (wire_of(mdv1.encode_body(bundle()), crc_delta=1), "CRC"),
    (wire_of(b"\x01\x02\x05" + bytes(8)), "hand 5"),
    (wire_of(b"\x01\x02\x01" + bytes(7)), "glove frame"),                    # odd value bytes
    (wire_of(b"\x01\x03" + bytes(8)), "event frame"),
    (encode_frame(b"\x01\x01"), "shorter"),
    (b"\x05\x01\x02", "COBS"),
])
def test_bad_frames_raise_with_offset(wire, message):
    with pytest.raises(mdv1.Mdv1Error, match=message):
        mdv1.decode(wire)


def test_parser_samples_channels_and_device_time():
    parser = mdv1.Mdv1Parser("vest")
    samples = parser.feed(mdv1.encode(bundle(seq=9, t_dev_us=2_500_000)), 123)
    assert [s.channel for s in samples] == ["spine", "head", "upper_arm.L", "upper_arm.R", "forearm.L"]
    assert all(s.kind is Kind.ORIENTATION and s.data == IDENTITY and s.seq == 9 for s in samples)
    assert samples[0].t_device == pytest.approx(2.5) and samples[0].t_host_ns == 123
    assert parser.stats.frames == 1 and parser.stats.malformed == 0


def test_parser_configurable_body_parts_and_unknown_ids():
    parser = mdv1.Mdv1Parser("vest", body_parts={0: "hand.R"})
    samples = parser.feed(mdv1.encode(bundle(count=2)), 0)
    assert [s.channel for s in samples] == ["hand.R", "imu1"]


def test_parser_normalises_and_flags_faults():
    parser = mdv1.Mdv1Parser()
    q = (0.5, 0.5, 0.5, 0.5001)
    readings = (mdv1.SensorReading(0, q, 0), mdv1.SensorReading(1, (0, 0, 0, 0), 0),
                mdv1.SensorReading(2, IDENTITY, mdv1.STATUS_SENSOR_FAULT))
    samples = parser.feed(mdv1.encode(mdv1.ImuBundle(0, 0, readings)), 0)
    assert math.isclose(sum(c * c for c in samples[0].data), 1.0, rel_tol=1e-12)
    assert samples[0].flags == 0
    assert samples[1].flags & FLAG_UNTRACKED and samples[1].data == IDENTITY
    assert samples[2].flags & FLAG_UNTRACKED


def test_parser_counts_sequence_gaps_with_wraparound():
    parser = mdv1.Mdv1Parser()
    wire = b"".join(mdv1.encode(bundle(seq=s, count=1)) for s in (65533, 65534, 0, 1, 5))
    parser.feed(wire, 0)
    assert parser.stats.seq_gaps == 1 + 3  # 65535 and 2, 3, 4 missing


def test_parser_glove_and_button_events():
    parser = mdv1.Mdv1Parser()
    wire = (mdv1.encode(mdv1.GloveFrame(0, 1, 10, (100, 200, 300, 400, 500)))
            + mdv1.encode(mdv1.EventFrame(1, 10, mdv1.EVENT_BUTTON_STATE, 0b101))
            + mdv1.encode(mdv1.EventFrame(2, 20, mdv1.EVENT_BUTTON_STATE, 0b110))
            + mdv1.encode(mdv1.EventFrame(3, 30, 99, 1)))
    glove, press, change = parser.feed(wire, 0)
    assert glove.channel == "glove.L" and glove.kind is Kind.SCALARS and glove.flags & FLAG_UNCALIBRATED
    assert glove.data == (100.0, 200.0, 300.0, 400.0, 500.0)
    assert press.kind is Kind.BUTTONS and press.data == (0b101, 0b101, 0)
    assert change.data == (0b110, 0b010, 0b001)
    assert parser.stats.malformed == 0


def test_parser_applies_glove_calibration():
    from demoblend_addon.devices.glove import FingerCalibration
    calibration = FingerCalibration([100] * 5, [1100] * 5)
    parser = mdv1.Mdv1Parser(glove_calibrations={"glove.R": calibration})
    (sample,) = parser.feed(mdv1.encode(mdv1.GloveFrame(1, 0, 0, (100, 600, 1100, 2000, 0))), 0)
    assert sample.data == (0.0, 0.5, 1.0, 1.0, 0.0) and sample.flags == 0


def test_parser_counts_every_bad_frame_and_keeps_good_ones():
    good = mdv1.encode(bundle(count=1))
    bad_crc = wire_of(mdv1.encode_body(bundle(count=1)), crc_delta=7)
    bad_cobs = b"\x09\x01\x02\x00"
    oversized = b"\x11" * 2000 + b"\x00"
    parser = mdv1.Mdv1Parser()
    samples = parser.feed(good + bad_crc + bad_cobs + good + oversized + good, 0)
    assert len(samples) == 3
    assert parser.stats.malformed == 3 and parser.stats.crc_errors == 1


def test_parser_maps_device_clock():
    clock = DeviceClock(window_s=5.0, wrap_s=2 ** 32 / 1e6)
    parser = mdv1.Mdv1Parser(clock=clock)
    first = parser.feed(mdv1.encode(bundle(t_dev_us=1_000_000, count=1)), 10_000_000_000)[0]
    # arrives 3 ms "late" by host time: mapped time follows the device clock instead
    second = parser.feed(mdv1.encode(bundle(seq=2, t_dev_us=1_010_000, count=1)), 10_013_000_000)[0]
    assert first.t_host_ns == 10_000_000_000
    assert second.t_host_ns == 10_010_000_000


@given(st.binary(max_size=400), st.integers(1, 64))
@settings(max_examples=300, deadline=None)
def test_random_bytes_never_raise_and_every_frame_is_accounted_for(noise, chunk):
    parser = mdv1.Mdv1Parser()
    wire = noise + b"\x00"
    for i in range(0, len(wire), chunk):
        parser.feed(wire[i:i + chunk], 0)
    pieces = [p for p in wire.split(b"\x00")[:-1] if p]
    assert parser.stats.frames + parser.stats.malformed == len(pieces)


@given(bundles(), st.integers(0, 1000), st.integers(0, 255))
@settings(max_examples=300, deadline=None)
def test_a_corrupted_byte_is_counted_and_never_passed_on(frame, position, value):
    intact = mdv1.encode(frame)
    damaged = bytearray(intact)
    position %= len(damaged) - 1  # any byte but the delimiter
    if damaged[position] == value:
        value ^= 0x01
    damaged[position] = value
    parser = mdv1.Mdv1Parser()
    samples = parser.feed(bytes(damaged) + intact, 0)
    assert samples == mdv1.Mdv1Parser().feed(intact, 0)
    assert parser.stats.malformed >= 1 and parser.stats.frames == 1


def test_heading_reset_faces_spine_forward():
    calibration = mdv1.HeadingCalibration()
    turned = mdv1.yaw_quaternion(math.radians(70))
    offset = calibration.reset_heading(turned)
    assert offset == pytest.approx(math.radians(-70))
    parser = mdv1.Mdv1Parser(calibration=calibration)
    (sample,) = parser.feed(mdv1.encode(mdv1.ImuBundle(0, 0, (mdv1.SensorReading(0, turned),))), 0)
    assert mdv1.heading_of(sample.data) == pytest.approx(0.0, abs=1e-3)


def test_yaw_drift_estimate_and_correction():
    rate = math.radians(0.5)  # 0.5 deg/s of residual gyro z-bias
    readings = [(t / 10, mdv1.yaw_quaternion(0.3 + rate * t / 10)) for t in range(100)]
    estimate = mdv1.HeadingCalibration.estimate_yaw_drift(readings)
    assert estimate == pytest.approx(rate, rel=1e-3)
    calibration = mdv1.HeadingCalibration()
    calibration.set_yaw_drift("spine", estimate, t_ref_s=0.0)
    corrected = calibration.apply("spine", readings[-1][1], readings[-1][0])
    assert mdv1.heading_of(corrected) == pytest.approx(0.3, abs=1e-3)
    # other channels untouched, and no correction without a device time
    assert calibration.apply("head", readings[-1][1], 9.9) == readings[-1][1]
    assert calibration.apply("spine", readings[-1][1], None) == readings[-1][1]


def test_yaw_drift_estimate_unwraps_across_pi():
    readings = [(t, mdv1.yaw_quaternion(math.pi - 0.2 + 0.1 * t)) for t in range(6)]
    assert mdv1.HeadingCalibration.estimate_yaw_drift(readings) == pytest.approx(0.1, rel=1e-6)


def test_heading_reset_from_corrected_output_is_idempotent():
    calibration = mdv1.HeadingCalibration(yaw_offset=0.4)
    raw = mdv1.yaw_quaternion(1.0)
    calibration.set_yaw_drift("spine", 0.01, 0.0)
    corrected = calibration.apply("spine", raw, 5.0)
    calibration.reset_heading(corrected, forward_yaw=0.2, already_corrected=True)
    assert mdv1.heading_of(calibration.apply("spine", raw, 5.0)) == pytest.approx(0.2, abs=1e-9)


glove_frames = st.builds(mdv1.GloveFrame, st.integers(0, 1), st.integers(0, 0xFFFF), st.integers(0, 0xFFFFFFFF),
                         st.lists(st.integers(0, 0xFFFF), min_size=1, max_size=10).map(tuple))


@given(st.lists(st.one_of(glove_frames, frames), min_size=1, max_size=8), st.binary(max_size=64))
@settings(max_examples=200, deadline=None)
def test_incomplete_glove_calibration_never_raises_and_leaves_values_raw(stream, noise):
    from demoblend_addon.devices.glove import FingerCalibration
    # open hand captured, fist not yet (the user is half-way through calibrating)
    half = FingerCalibration(open_values=[100.0] * 10)
    fist_only = FingerCalibration(fist_values=[900.0] * 10)
    parser = mdv1.Mdv1Parser(glove_calibrations={"glove.L": half, "glove.R": fist_only})
    wire = noise + b"\x00" + b"".join(mdv1.encode(frame) for frame in stream)
    samples = parser.feed(wire, 0)
    gloves = [s for s in samples if s.channel in ("glove.L", "glove.R")]
    expected = [f for f in stream if isinstance(f, mdv1.GloveFrame)]
    intact = gloves[len(gloves) - len(expected):]  # after whatever the noise happened to hold
    assert [s.data for s in intact] == [tuple(float(v) for v in f.values) for f in expected]
    assert all(s.flags & FLAG_UNCALIBRATED for s in intact)
    pieces = [p for p in (noise + b"\x00").split(b"\x00")[:-1] if p]
    assert parser.stats.frames + parser.stats.malformed == len(pieces) + len(stream)


def test_a_calibration_that_refuses_a_frame_is_counted_not_raised():
    from demoblend_addon.devices.glove import GloveError

    class Broken:
        complete = True

        def normalise(self, values):
            raise GloveError("calibration was replaced mid-frame")

    parser = mdv1.Mdv1Parser(glove_calibrations={"glove.R": Broken()})
    (sample,) = parser.feed(mdv1.encode(mdv1.GloveFrame(1, 0, 0, (5, 6))), 0)
    assert sample.data == (5.0, 6.0) and sample.flags & FLAG_UNCALIBRATED
