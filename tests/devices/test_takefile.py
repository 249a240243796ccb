"""Take files: round trip, truncation at every byte, corruption, flushing, concurrency."""

from __future__ import annotations

import json
import struct
import threading

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from demoblend_addon.devices.sample import FLAG_STALE, FLAG_UNTRACKED, Kind, Sample
from demoblend_addon.devices.source import Source
from demoblend_addon.devices.takefile import (
    MAGIC, PREAMBLE, TakeFormatError, TakeWriter, parse_take, read_take,
)


def some_samples() -> list[Sample]:
    return [
        Sample("vmc", "hand.R", 1_000_000, 12.5, None, Kind.POSE, (0.1, -0.2, 1.5, 1.0, 0.0, 0.0, 0.0)),
        Sample("vmc", "head", 1_000_500, None, None, Kind.POSE, (0.0, 0.0, 1.7, 0.7071, 0.7071, 0.0, 0.0),
               FLAG_STALE),
        Sample("wiimote", "buttons", 1_001_000, None, 7, Kind.BUTTONS, (0x0808, 0x0008, 0)),
        Sample("wiimote", "accel", 1_001_100, None, 8, Kind.ACCEL, (0.16, 0.31, 1.25)),
        Sample("vest", "upper_arm.L", 1_002_000, 0.002, 65535, Kind.ORIENTATION, (1.0, 0.0, 0.0, 0.0),
               FLAG_UNTRACKED),
        Sample("glove", "glove.R", 1_003_000, None, None, Kind.SCALARS, (0.0, 0.25, 0.5, 0.75, 1.0)),
        Sample("glove", "empty", 1_004_000, None, None, Kind.SCALARS, ()),
        Sample("vmc", "hand.R", 1_005_000, 12.6, None, Kind.POSE, (0.2, -0.2, 1.5, 1.0, 0.0, 0.0, 0.0)),
    ]


def write_take(path, samples, **kwargs):
    sources = [{"name": "vmc", "type": "vmc", "settings": {"port": 39539}, "units": "m", "axes": "z-up"}]
    with TakeWriter(path, sources, metadata={"performer": "ana"}, **kwargs) as writer:
        for s in samples:
            writer.append(s)
    return path.read_bytes()


def test_round_trip(tmp_path):
    path = tmp_path / "a.dbtake"
    samples = some_samples()
    write_take(path, samples)
    take = read_take(path)
    assert take.samples == samples
    assert take.warnings == []
    assert take.complete
    assert take.header["version"] == [1, 0]
    assert take.header["sources"][0]["settings"] == {"port": 39539}
    assert take.header["metadata"] == {"performer": "ana"}
    assert take.header["units"] == "m"
    assert isinstance(take.samples[2].data[0], int)
    assert take.channels()[0] == ("vmc", "hand.R")
    assert take.duration_s == pytest.approx(5e-6)


def test_events_and_late_sources(tmp_path):
    path = tmp_path / "e.dbtake"
    with TakeWriter(path) as writer:
        writer.append(some_samples()[0])
        writer.add_source({"name": "glove", "type": "glove5dt", "settings": {}})
        writer.add_event({"event": "note", "text": "T-pose"})
    take = read_take(path)
    assert [e.get("event") for e in take.events] == ["source", "note"]
    assert [s["name"] for s in take.sources] == ["glove"]


def test_truncation_at_every_byte_offset_returns_a_prefix_and_names_the_offset(tmp_path):
    path = tmp_path / "t.dbtake"
    samples = some_samples()
    data = write_take(path, samples)
    cut_file = tmp_path / "cut.dbtake"
    for cut in range(len(data)):
        cut_file.write_bytes(data[:cut])
        take = read_take(cut_file)  # must never raise
        assert take.samples == samples[:len(take.samples)]
        assert not take.complete
        assert take.warnings, cut
        assert "byte" in take.warnings[0] and str(cut_file) in take.warnings[0]
        assert take.valid_bytes <= cut
    full = read_take(path)
    assert full.complete and full.samples == samples


def test_truncated_take_reports_the_offset_of_the_damaged_record(tmp_path):
    data = write_take(tmp_path / "t.dbtake", some_samples())
    whole = parse_take(data, "x")
    take = parse_take(data[:-30], "x")
    offset = take.valid_bytes
    assert f"byte {offset}" in take.warnings[0]
    assert 0 < offset < len(data) - 30
    assert len(take.samples) < len(whole.samples)


def test_corrupt_byte_anywhere_stops_at_the_damage(tmp_path):
    samples = some_samples()
    data = write_take(tmp_path / "c.dbtake", samples)
    for index in range(len(data)):
        damaged = bytearray(data)
        damaged[index] ^= 0x5A
        try:
            take = parse_take(bytes(damaged), "damaged.dbtake")
        except TakeFormatError as exc:
            assert index < PREAMBLE.size  # only a broken preamble makes it "not a take"
            assert "damaged.dbtake" in str(exc)
            continue
        if index < PREAMBLE.size:  # the minor version is free to change
            assert 10 <= index < 12
            continue
        assert take.samples == samples[:len(take.samples)]
        assert take.warnings and "byte" in take.warnings[0]


def test_not_a_take_raises_naming_the_file(tmp_path):
    path = tmp_path / "notes.txt"
    path.write_text("hello, this is not a take\n")
    with pytest.raises(TakeFormatError, match="notes.txt"):
        read_take(path)
    path.write_bytes(b"\x00")
    with pytest.raises(TakeFormatError, match="notes.txt"):
        read_take(path)


def test_empty_file_is_an_interrupted_take(tmp_path):
    path = tmp_path / "empty.dbtake"
    path.write_bytes(b"")
    take = read_take(path)
    assert take.samples == [] and "byte 0" in take.warnings[0]


def test_newer_major_version_is_refused(tmp_path):
    data = bytearray(write_take(tmp_path / "v.dbtake", some_samples()))
    struct.pack_into("<H", data, 8, 2)
    path = tmp_path / "v2.dbtake"
    path.write_bytes(bytes(data))
    with pytest.raises(TakeFormatError, match="format 2.0"):
        read_take(path)


def test_unknown_record_tags_are_skipped(tmp_path):
    import zlib
    data = write_take(tmp_path / "u.dbtake", some_samples())
    head = struct.pack("<cI", b"Z", 3)
    extra = head + b"abc" + struct.pack("<I", zlib.crc32(b"abc", zlib.crc32(head)))
    take = parse_take(data[:-17] + extra + data[-17:], "u")  # before the 17-byte end record
    assert take.samples == some_samples()
    assert any("unknown record" in w for w in take.warnings)


def test_deeply_nested_json_with_a_valid_crc_stops_the_read_with_a_warning(tmp_path):
    import zlib
    tag = b"J"
    data = write_take(tmp_path / "n.dbtake", some_samples())
    body = b"[" * 200_000 + b"]" * 200_000  # valid JSON, deeper than any interpreter stack
    head = struct.pack("<cI", tag, len(body))
    crafted = head + body + struct.pack("<I", zlib.crc32(body, zlib.crc32(head)))
    offset = len(data) - 17
    take = parse_take(data[:offset] + crafted + data[offset:], "n.dbtake")
    assert take.samples == some_samples()
    assert not take.complete
    assert any(f"n.dbtake: unreadable record {tag!r} at byte {offset}" in w for w in take.warnings)


def test_a_sender_cycling_names_cannot_exhaust_the_stream_ids(tmp_path):
    path = tmp_path / "many.dbtake"
    writer = TakeWriter(path, fsync=False)
    writer.max_streams = 16
    known = Sample("vmc", "hand.R", 1, None, None, Kind.POSE, (0.0,) * 7)
    with writer:
        writer.append(known)
        for i in range(100):
            writer.append(Sample("vmc", f"tracker:spoof{i}", 2 + i, None, None, Kind.POSE, (0.0,) * 7))
        writer.append(known)  # a known stream still records past the cap
    assert writer.samples_refused == 100 - 15
    take = read_take(path)
    assert take.warnings == [] and take.complete
    assert len(take.channels()) == 16 and take.samples[-1] == known
    (note,) = [e for e in take.events if e.get("event") == "streams_refused"]
    assert note["max_streams"] == 16 and note["first"] == ["vmc", "tracker:spoof15"]


def test_header_is_plain_json(tmp_path):
    data = write_take(tmp_path / "h.dbtake", some_samples())
    assert data.startswith(MAGIC)
    (length,) = struct.unpack_from("<I", data, PREAMBLE.size + 1)
    header = json.loads(data[PREAMBLE.size + 5:PREAMBLE.size + 5 + length])
    assert header["format"] == "demoblend-take"


def test_refuses_to_overwrite(tmp_path):
    path = tmp_path / "o.dbtake"
    write_take(path, some_samples())
    with pytest.raises(FileExistsError, match="o.dbtake"):
        TakeWriter(path)
    write_take(path, some_samples()[:1], overwrite=True)
    assert len(read_take(path).samples) == 1


def test_flushed_within_a_second_without_close(tmp_path, wait_until):
    path = tmp_path / "live.dbtake"
    writer = TakeWriter(path, flush_interval_s=0.2)
    try:
        writer.append(some_samples()[0])
        # another reader sees the sample without close() -- as after a crash
        assert wait_until(lambda: len(parse_take(path.read_bytes(), "live").samples) == 1, timeout_s=1.5)
        take = read_take(path)
        assert not take.complete and "without an end record" in take.warnings[0]
    finally:
        writer.close()
    assert read_take(path).complete


def test_concurrent_appends_from_threads(tmp_path):
    path = tmp_path / "threads.dbtake"
    per_thread = 500
    with TakeWriter(path, fsync=False) as writer:
        def work(k):
            for i in range(per_thread):
                writer.append(Sample(f"src{k}", "hand.R", i, None, i, Kind.POSE, (float(i),) * 7))
        threads = [threading.Thread(target=work, args=(k,)) for k in range(4)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(10)
    take = read_take(path)
    assert take.complete and not take.warnings
    for k in range(4):
        assert [s.seq for s in take.samples if s.source == f"src{k}"] == list(range(per_thread))


def test_writer_is_a_source_sink(tmp_path):
    path = tmp_path / "sink.dbtake"
    src = Source("vmc")
    with TakeWriter(path, [src]) as writer:
        src.add_sink(writer)
        src._publish(some_samples())
    take = read_take(path)
    assert take.samples == some_samples()
    assert take.header["sources"][0]["type"] == "source"


def test_append_after_close_is_an_error(tmp_path):
    writer = TakeWriter(tmp_path / "closed.dbtake")
    writer.close()
    writer.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        writer.append(some_samples()[0])


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=400))
def test_random_bytes_after_a_valid_preamble_never_raise(noise):
    data = PREAMBLE.pack(MAGIC, 1, 0) + noise
    take = parse_take(data, "fuzz")
    assert take.warnings  # no valid header, no end record: always a warning


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(st.sampled_from(["a", "b", "ü"]), st.integers(-2**62, 2**62),
                          st.one_of(st.none(), st.floats(allow_nan=False)),
                          st.lists(st.floats(allow_nan=False, width=64), max_size=10)), max_size=20))
def test_round_trip_property(rows):
    import os
    import tempfile
    samples = [Sample("s", ch, t, td, None, Kind.SCALARS, tuple(vals)) for ch, t, td, vals in rows]
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "p.dbtake")
        with TakeWriter(path, fsync=False) as writer:
            writer.extend(samples)
        assert read_take(path).samples == samples
