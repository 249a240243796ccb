"""BNO08x UART-RVC frames: the devices.md vector, angle order, resync, bad input."""

import math

import pytest
from hypothesis import given, settings, strategies as st

from demoblend_addon.devices import bno08x
from demoblend_addon.devices.sample import Kind

VECTOR = bytes.fromhex("AAAA 2A 2823 3EFE CE04 0F00 ECFF E803 000000 68".replace(" ", ""))


def quat_to_matrix(q):
    w, x, y, z = q
    return [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]


def euler_matrix_zyx(yaw, pitch, roll):
    """Rz(yaw) @ Ry(pitch) @ Rx(roll), written out independently of the module."""
    def mul(a, b):
        return [[sum(a[i][k] * b[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    cz, sz, cy, sy, cx, sx = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch), math.cos(roll), math.sin(roll)
    rz = [[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]
    ry = [[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]]
    rx = [[1, 0, 0], [0, cx, -sx], [0, sx, cx]]
    return mul(mul(rz, ry), rx)


def test_devices_md_vector():
    reading = bno08x.decode_frame(VECTOR)
    assert reading.index == 0x2A
    assert (reading.yaw_deg, reading.pitch_deg, reading.roll_deg) == (90.0, -4.5, 12.3)
    assert reading.accel_mg == (15, -20, 1000)
    assert bno08x.encode_frame(reading) == VECTOR


def test_vector_to_samples_and_euler_convention():
    parser = bno08x.Bno08xRvcParser("rvc", channel="head")
    orientation, accel = parser.feed(VECTOR, 42)
    assert orientation.kind is Kind.ORIENTATION and orientation.channel == "head" and orientation.seq == 0x2A
    assert accel.kind is Kind.ACCEL and accel.data == pytest.approx((0.015, -0.020, 1.0))
    expected = euler_matrix_zyx(math.radians(90), math.radians(-4.5), math.radians(12.3))
    got = quat_to_matrix(orientation.data)
    for row_got, row_expected in zip(got, expected):
        assert row_got == pytest.approx(row_expected, abs=1e-12)
    assert math.isclose(sum(c * c for c in orientation.data), 1.0)


def test_circuitpython_angle_order():
    reading = bno08x.decode_frame(VECTOR, bno08x.ORDER_CIRCUITPYTHON)
    assert (reading.yaw_deg, reading.roll_deg, reading.pitch_deg) == (90.0, -4.5, 12.3)
    assert bno08x.encode_frame(reading, bno08x.ORDER_CIRCUITPYTHON) == VECTOR
    with pytest.raises(ValueError):
        bno08x.Bno08xRvcParser(angle_order=("yaw", "yaw", "roll"))


def test_yaw_sign_mirrors_heading():
    plain = bno08x.Bno08xRvcParser().feed(VECTOR, 0)[0].data
    mirrored = bno08x.Bno08xRvcParser(yaw_sign=-1).feed(VECTOR, 0)[0].data
    assert mirrored != pytest.approx(plain)


@pytest.mark.parametrize("bad, message", [
    (VECTOR[:-1], "19 bytes"),
    (b"\xab" + VECTOR[1:], "AA AA"),
    (VECTOR[:-1] + b"\x69", "checksum"),
])
def test_bad_frames(bad, message):
    with pytest.raises(bno08x.Bno08xError, match=message):
        bno08x.decode_frame(bad)


def frame(index, yaw=0.0):
    return bno08x.encode_frame(bno08x.RvcReading(index, yaw, 1.0, -2.0, (0, 0, 1000)))


def test_stream_resync_after_byte_loss_and_noise():
    stream = b"\x13\xaa\x37" + frame(1) + frame(2)[:7] + frame(3) + b"\xaa" + frame(4)
    parser = bno08x.Bno08xRvcParser()
    samples = []
    for i in range(0, len(stream), 5):
        samples += parser.feed(stream[i:i + 5], 0)
    assert [s.seq for s in samples if s.kind is Kind.ORIENTATION] == [1, 3, 4]
    assert parser.stats.frames == 3
    assert parser.stats.malformed == 1  # the truncated frame 2
    assert parser.stats.seq_gaps == 1


def test_seq_gap_wraps_at_256():
    parser = bno08x.Bno08xRvcParser()
    parser.feed(frame(254) + frame(255) + frame(0) + frame(2), 0)
    assert parser.stats.seq_gaps == 1


def test_heading_calibration_hook():
    from demoblend_addon.devices.mdv1 import HeadingCalibration, heading_of
    calibration = HeadingCalibration()
    parser = bno08x.Bno08xRvcParser(calibration=calibration)
    raw = parser.feed(frame(0, yaw=35.0), 0)[0].data
    calibration.reset_heading(raw)
    assert heading_of(parser.feed(frame(1, yaw=35.0), 0)[0].data) == pytest.approx(0.0, abs=1e-6)


@given(st.binary(max_size=300), st.integers(1, 40))
@settings(max_examples=300, deadline=None)
def test_random_bytes_never_raise_and_good_frames_survive(noise, chunk):
    parser = bno08x.Bno08xRvcParser()
    wire = noise + frame(7) + frame(8)
    out = []
    for i in range(0, len(wire), chunk):
        out += parser.feed(wire[i:i + chunk], 0)
    seqs = [s.seq for s in out if s.kind is Kind.ORIENTATION]
    assert seqs[-1:] == [8]


@given(st.integers(2, 17), st.integers(0, 255))
@settings(max_examples=200, deadline=None)
def test_every_corrupted_frame_is_counted(position, value):
    damaged = bytearray(frame(5))
    if damaged[position] == value:
        value ^= 0x01
    damaged[position] = value
    if position == 2 and value == 0xAA:
        return  # reads as a stray AA before a header (documented); not a frame
    parser = bno08x.Bno08xRvcParser()
    samples = parser.feed(bytes(damaged) + frame(6), 0)
    assert [s.seq for s in samples if s.kind is Kind.ORIENTATION] == [6]
    assert parser.stats.malformed >= 1
