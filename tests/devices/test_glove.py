"""Glove parsers: 5DT Data Glove 5 records and info, CSV flex sensors, finger calibration."""

import pytest
from hypothesis import given, settings, strategies as st

from demoblend_addon.devices import glove
from demoblend_addon.devices.sample import FLAG_UNCALIBRATED, Kind


def test_record_decoding_and_scaling():
    record = bytes([0x80, 0, 51, 102, 204, 255, 10, 20, 0x40])
    parser = glove.FiveDtParser("g", "glove.R")
    (sample,) = parser.feed(record, 5)
    assert sample.kind is Kind.SCALARS and sample.channel == "glove.R"
    assert sample.data == pytest.approx((0.0, 0.2, 0.4, 0.8, 1.0))
    assert sample.flags & FLAG_UNCALIBRATED
    assert glove.decode_record(record) == glove.FiveDtRecord((0, 51, 102, 204, 255), 10, 20)


@pytest.mark.parametrize("trailer", [0x40, 0x01])
def test_both_trailers_and_the_tenth_byte(trailer):
    one = glove.encode_record([1, 2, 3, 4, 5], trailer=trailer)
    parser = glove.FiveDtParser()
    samples = parser.feed(one + b"\x55" + one + one + b"\x55", 0)
    assert len(samples) == 3
    assert parser.stats.malformed == 0 and parser.stats.skipped_bytes == 0


def test_bad_trailer_is_counted_and_stream_resyncs():
    good = glove.encode_record([10, 20, 30, 40, 50])
    bad = glove.encode_record([10, 20, 30, 40, 50], trailer=0x22)
    parser = glove.FiveDtParser()
    samples = []
    stream = b"\x13\x37" + good + bad + good[:4]
    samples += parser.feed(stream, 0)
    samples += parser.feed(good[4:] + good, 0)
    assert len(samples) == 3
    assert parser.stats.malformed == 1


def test_tilt_channel_when_fitted():
    parser = glove.FiveDtParser(channel="glove.L", has_tilt=True)
    fingers, tilt = parser.feed(glove.encode_record([0] * 5, pitch=255, roll=0), 0)
    assert tilt.channel == "glove.L.tilt" and tilt.data == (1.0, 0.0)


def test_info_block():
    info = glove.parse_info(glove.encode_info(right_hand=True, has_tilt=True))
    assert info.right_hand and info.has_tilt and info.channel == "glove.R"
    left = glove.parse_info(glove.encode_info(right_hand=False))
    assert not left.right_hand and not left.has_tilt and left.channel == "glove.L"
    with pytest.raises(glove.GloveError, match="BR"):
        glove.parse_info(b"XX" + bytes(30))
    with pytest.raises(glove.GloveError, match="truncated"):
        glove.parse_info(b"BR" + bytes(10))


def test_finger_calibration_maps_open_to_0_and_fist_to_1():
    calibration = glove.FingerCalibration()
    assert not calibration.complete
    with pytest.raises(glove.GloveError, match="incomplete"):
        calibration.normalise([0.5] * 5)
    calibration.capture_open([[0.1, 0.2, 0.2, 0.2, 0.9], [0.3, 0.2, 0.2, 0.2, 0.9]])
    calibration.capture_fist([[0.8, 0.7, 0.6, 0.2, 0.1]])
    assert calibration.complete
    values = calibration.normalise([0.5, 0.95, 0.4, 0.5, 0.5])
    # thumb halfway, index past the fist (clamped), middle halfway, ring degenerate, pinky inverted sensor
    assert values == pytest.approx([0.5, 1.0, 0.5, 0.0, 0.5])
    assert glove.FingerCalibration.from_dict(calibration.to_dict()).normalise([0.2] * 5) == calibration.normalise([0.2] * 5)


def test_parser_uses_calibration_from_recent_raw_captures():
    calibration = glove.FingerCalibration()
    parser = glove.FiveDtParser(calibration=calibration)
    parser.feed(glove.encode_record([20] * 5) * 4, 0)
    calibration.capture_open(parser.recent_raw(4))
    parser.feed(glove.encode_record([220] * 5) * 4, 0)
    calibration.capture_fist(parser.recent_raw(4))
    (sample,) = parser.feed(glove.encode_record([120, 20, 220, 255, 0]), 0)
    assert sample.flags == 0
    assert sample.data == pytest.approx((0.5, 0.0, 1.0, 1.0, 0.0))


def test_csv_lenient_lines():
    parser = glove.CsvFlexParser("g", "glove.L")
    text = b"100,200,300,400,500\r\n\n 1; 2 ;3\t4 5\nhello,world\n7,8,9\n" + b"1," * 20 + b"1\n"
    samples = parser.feed(text[:13], 0) + parser.feed(text[13:], 0)
    assert [s.data for s in samples] == [(100, 200, 300, 400, 500), (1, 2, 3, 4, 5), (7, 8, 9)]
    assert all(s.flags & FLAG_UNCALIBRATED and s.channel == "glove.L" for s in samples)
    assert parser.stats.malformed == 2  # the words and the 21-value line


def test_csv_overlong_line_counted_once_then_resyncs():
    parser = glove.CsvFlexParser()
    for _ in range(20):
        parser.feed(b"1" * 100, 0)
    samples = parser.feed(b"\n5,5\n", 0)
    assert [s.data for s in samples] == [(5.0, 5.0)]
    assert parser.stats.malformed == 1


def test_csv_rejects_nan_and_inf():
    parser = glove.CsvFlexParser()
    assert parser.feed(b"nan,1\ninf,2\n3,4\n", 0)[0].data == (3.0, 4.0)
    assert parser.stats.malformed == 2


def test_csv_skip_partial_line():
    parser = glove.CsvFlexParser()
    parser.skip_partial_line()
    assert [s.data for s in parser.feed(b"0,500\n1,2\n", 0)] == [(1.0, 2.0)]
    assert parser.stats.malformed == 0


@given(st.binary(max_size=400), st.integers(1, 40))
@settings(max_examples=300, deadline=None)
def test_5dt_random_bytes_never_raise(noise, chunk):
    parser = glove.FiveDtParser()
    wire = noise + bytes(glove.RECORD_SIZE) + glove.encode_record([9, 9, 9, 9, 9])
    out = []
    for i in range(0, len(wire), chunk):
        out += parser.feed(wire[i:i + chunk], 0)
    assert out and out[-1].data == pytest.approx((9 / 255,) * 5)


@given(st.binary(max_size=400))
@settings(max_examples=300, deadline=None)
def test_csv_random_bytes_never_raise(noise):
    parser = glove.CsvFlexParser()
    parser.feed(noise, 0)
    samples = parser.feed(b"\n1,2,3\n", 0)
    assert samples[-1].data == (1.0, 2.0, 3.0)
