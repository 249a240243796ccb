"""COBS, CRC-16/CCITT-FALSE and the streaming frame splitter (devices.md §3 vectors)."""

import pytest
from hypothesis import given, settings, strategies as st

from demoblend_addon.devices.framing import (
    CobsFrameSplitter, FramingError, cobs_decode, cobs_encode, crc16, crc16_ccitt_false, encode_frame,
)

VEST_RAW = bytes.fromhex("01 02 01 4D00 40E20100 00400000 00000000 D4D7")
VEST_WIRE = bytes.fromhex("05010201 4D0440E2 01010240 01010101 0103D4D7 00")


def test_crc_check_value():
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert crc16(b"123456789") == 0x29B1


def test_crc_continues_over_chunks():
    assert crc16(b"6789", crc16(b"12345")) == 0x29B1


@given(st.binary(max_size=300))
@settings(max_examples=200, deadline=None)
def test_table_crc_equals_bitwise(data):
    assert crc16(data) == crc16_ccitt_false(data)


def test_devices_md_single_sensor_example():
    assert crc16(VEST_RAW[:-2]) == int.from_bytes(VEST_RAW[-2:], "little")
    assert encode_frame(VEST_RAW) == VEST_WIRE
    assert cobs_decode(VEST_WIRE[:-1]) == VEST_RAW


@pytest.mark.parametrize("raw, encoded", [
    (b"", b"\x01"),
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255)) + b"\x01"),
])
def test_cobs_known_vectors(raw, encoded):
    assert cobs_encode(raw) == encoded
    assert cobs_decode(encoded) == raw


@given(st.binary(max_size=1200))
@settings(max_examples=300, deadline=None)
def test_cobs_round_trip_and_no_zero(data):
    encoded = cobs_encode(data)
    assert 0 not in encoded
    assert len(encoded) <= len(data) + len(data) // 254 + 1
    assert cobs_decode(encoded) == data


@pytest.mark.parametrize("bad, offset", [(b"", 0), (b"\x05\x11\x22", 0), (b"\x02\x00", 1), (b"\x03\x11\x22\x05\x01", 3)])
def test_cobs_decode_errors_name_offset(bad, offset):
    with pytest.raises(FramingError) as info:
        cobs_decode(bad)
    assert info.value.offset == offset
    assert "offset" in str(info.value)


@given(st.binary(max_size=600))
@settings(max_examples=300, deadline=None)
def test_cobs_decode_never_raises_anything_else(data):
    try:
        cobs_decode(data)
    except FramingError:
        pass


def test_splitter_across_chunks_and_leading_delimiters():
    frames = [b"abc", b"\x00\x01\x02", bytes(300)]
    wire = b"\x00\x00" + b"".join(encode_frame(f) for f in frames)
    splitter = CobsFrameSplitter()
    out = []
    for i in range(0, len(wire), 7):
        out += splitter.feed(wire[i:i + 7])
    assert out == frames
    assert splitter.malformed == 0 and splitter.frames == 3


def test_splitter_resyncs_after_byte_loss():
    frames = [bytes([i, 0, i + 1, 0xFF]) * 5 for i in range(1, 6)]
    wire = bytearray(b"".join(encode_frame(f) for f in frames))
    del wire[len(encode_frame(frames[0])) + 3]  # lose one byte of the second frame
    splitter = CobsFrameSplitter()
    out = splitter.feed(bytes(wire))
    assert frames[0] in out and frames[2:] == out[-3:]
    # The damaged frame either fails to decode (counted) or decodes to wrong bytes that a
    # CRC above this layer rejects; it never takes a good frame with it.
    assert len(out) + splitter.malformed == 5


def test_splitter_bounds_frame_size():
    splitter = CobsFrameSplitter(max_frame=64)
    wire = b"\x07" * 500 + b"\x00" + encode_frame(b"ok")
    assert splitter.feed(wire) == [b"ok"]
    assert splitter.malformed == 1
    # an oversized frame spread over many chunks is still one malformed frame
    for _ in range(50):
        splitter.feed(b"\x09" * 20)
    assert splitter.feed(b"\x00" + encode_frame(b"again")) == [b"again"]
    assert splitter.malformed == 2


def test_splitter_accepts_frame_of_exactly_max_size():
    splitter = CobsFrameSplitter(max_frame=300)
    body = bytes(range(1, 256)) + bytes(45)
    assert splitter.feed(encode_frame(body)) == [body]


@given(st.lists(st.binary(min_size=1, max_size=80), max_size=10), st.binary(max_size=200), st.integers(1, 50))
@settings(max_examples=200, deadline=None)
def test_splitter_random_noise_then_frames(frames, noise, chunk):
    splitter = CobsFrameSplitter(max_frame=128)
    wire = noise + b"\x00" + b"".join(encode_frame(f) for f in frames)
    out = []
    for i in range(0, len(wire), chunk):
        out += splitter.feed(wire[i:i + chunk])
    assert out[len(out) - len(frames):] == frames
