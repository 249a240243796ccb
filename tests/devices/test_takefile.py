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
    MAGIC, PREAMBLE, DamageKind, TakeFileTypeError, TakeFormatError, TakeWriter, parse_take, read_take,
    stream_take,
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


def record_spans(data: bytes) -> list[tuple[bytes, int, int]]:
    """(tag, start, end) of every record of an intact take, walked independently of the reader."""
    spans = []
    offset = PREAMBLE.size
    while offset < len(data):
        tag, length = struct.unpack_from("<cI", data, offset)
        end = offset + 5 + length + 4
        spans.append((tag, offset, end))
        offset = end
    return spans


def samples_ending_before(data: bytes, samples: list[Sample], offset: int) -> list[Sample]:
    """The samples whose record ends at or before ``offset`` (the ones damage there must not lose)."""
    sample_ends = [end for tag, _start, end in record_spans(data) if tag == b"D"]
    return [s for s, end in zip(samples, sample_ends) if end <= offset]


def test_a_flipped_byte_anywhere_loses_at_most_its_record(tmp_path):
    samples = some_samples()
    data = write_take(tmp_path / "c.dbtake", samples)
    spans = record_spans(data)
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
        tag, start, end = next(span for span in spans if span[1] <= index < span[2])
        assert take.damage, index
        first = take.damage[0]
        assert first.offset == start, (index, first)
        assert first.kind in (DamageKind.CRC_MISMATCH, DamageKind.BAD_LENGTH, DamageKind.TRUNCATED)
        assert take.valid_bytes == start
        assert take.samples[:len(samples_ending_before(data, samples, start))] == \
            samples_ending_before(data, samples, start)
        if tag == b"D":  # resynchronised on the next record: only the damaged sample is lost
            lost = samples_ending_before(data, samples, end)[-1]
            assert take.samples == [s for s in samples if s is not lost], index
            assert first.resumed_at == end and take.complete
        if tag in (b"S", b"H"):  # a lost stream definition loses that stream's samples, named
            assert all(s in samples for s in take.samples)
        assert f"byte {start}" in take.warnings[0] and "damaged.dbtake" in take.warnings[0]


def test_resynchronises_after_a_damaged_run_of_bytes(tmp_path):
    samples = [Sample("vmc", "hand.R", i, None, i, Kind.POSE, (0.0, 0.0, float(i), 1.0, 0.0, 0.0, 0.0))
               for i in range(200)]
    data = bytearray(write_take(tmp_path / "r.dbtake", samples))
    spans = [span for span in record_spans(bytes(data)) if span[0] == b"D"]
    hole_start, hole_end = spans[50][1] + 3, spans[80][1] + 7  # garbage from inside one record into another
    data[hole_start:hole_end] = bytes((i * 37 + 11) & 0xFF for i in range(hole_end - hole_start))
    take = parse_take(bytes(data), "r.dbtake")
    assert take.samples == samples[:50] + samples[81:]
    (damage,) = take.damage
    assert damage.offset == spans[50][1] and damage.resumed_at == spans[81][1]
    assert damage.kind in (DamageKind.CRC_MISMATCH, DamageKind.BAD_LENGTH)  # the length field was hit
    assert damage.samples_before == 50
    assert damage.skipped_bytes == spans[81][1] - spans[50][1]
    assert take.complete


def test_a_cut_inside_a_record_is_truncation_with_every_sample_before_it(tmp_path):
    samples = some_samples()
    data = write_take(tmp_path / "t.dbtake", samples)
    for tag, start, end in record_spans(data)[1:]:
        for cut in (start + 1, start + 5, end - 1):
            take = parse_take(data[:cut], "cut.dbtake")
            assert take.samples == samples_ending_before(data, samples, start)
            (damage,) = take.damage
            assert damage.kind == DamageKind.TRUNCATED and damage.offset == start
            assert damage.resumed_at is None and damage.skipped_bytes == cut - start
            assert not take.complete and take.interrupted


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


def test_deeply_nested_json_with_a_valid_crc_is_skipped_as_unreadable(tmp_path):
    import zlib
    tag = b"J"
    data = write_take(tmp_path / "n.dbtake", some_samples())
    body = b"[" * 200_000 + b"]" * 200_000  # valid JSON, deeper than any interpreter stack
    head = struct.pack("<cI", tag, len(body))
    crafted = head + body + struct.pack("<I", zlib.crc32(body, zlib.crc32(head)))
    offset = len(data) - 17
    take = parse_take(data[:offset] + crafted + data[offset:], "n.dbtake")
    assert take.samples == some_samples()
    assert take.complete  # the framing is intact: the reader goes on after the record
    (damage,) = take.damage
    assert (damage.kind, damage.offset, damage.resumed_at) == (DamageKind.UNREADABLE, offset, offset + len(crafted))
    assert any(f"n.dbtake: unreadable record {tag!r}" in w and f"byte {offset}" in w for w in take.warnings)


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


# ----- header types, file types, bounded memory ---------------------------------------------
def take_with_header(path, header: dict) -> None:
    """A take whose header record is ``header`` as given (a valid CRC), then one sample."""
    import zlib
    good = write_take(path, some_samples()[:1])
    (length,) = struct.unpack_from("<I", good, PREAMBLE.size + 1)
    rest = good[PREAMBLE.size + 5 + length + 4:]
    body = json.dumps(header).encode()
    head = struct.pack("<cI", b"H", len(body))
    path.write_bytes(good[:PREAMBLE.size] + head + body + struct.pack("<I", zlib.crc32(body, zlib.crc32(head))) + rest)


@pytest.mark.parametrize("field, value, words", [
    ("sources", "vmc", "'sources' must be a list of objects, not a string"),
    ("sources", [1], "'sources' must be a list of objects, not a list"),
    ("sources", [{"name": 5}], "'sources[0].name' must be a string, not an integer"),
    ("metadata", [1, 2], "'metadata' must be an object, not a list"),
    ("version", "abc", "'version' must be a list [major, minor] of integers, not a string"),
    ("version", [1, "0"], "'version' must be a list [major, minor] of integers"),
    ("t_host_ns_at_creation", True, "'t_host_ns_at_creation' must be an integer, not a boolean"),
])
def test_a_header_field_of_the_wrong_type_is_refused_naming_file_and_field(tmp_path, field, value, words):
    path = tmp_path / "typed.dbtake"
    header = {"format": "demoblend-take", "version": [1, 0], "sources": [], "metadata": {}}
    header[field] = value
    take_with_header(path, header)
    with pytest.raises(TakeFormatError) as info:
        read_take(path)
    assert str(path) in str(info.value) and words in str(info.value)


def test_a_header_that_is_not_an_object_is_refused(tmp_path):
    path = tmp_path / "list.dbtake"
    take_with_header(path, [1, 2])  # type: ignore[arg-type]
    with pytest.raises(TakeFormatError, match=r"list.dbtake: the take header is a list, not a JSON object"):
        read_take(path)


def test_directories_fifos_and_devices_are_refused_at_once(tmp_path):
    import os
    with pytest.raises(TakeFileTypeError, match=rf"{tmp_path} is a directory, not a take file"):
        read_take(tmp_path)
    fifo = tmp_path / "pipe.dbtake"
    os.mkfifo(fifo)  # nobody writes to it: opening it for reading would block forever
    with pytest.raises(TakeFileTypeError, match=r"pipe.dbtake is a named pipe \(FIFO\), not a take file"):
        read_take(fifo)
    with pytest.raises(TakeFileTypeError, match=r"/dev/zero is a device, not a take file"):
        read_take("/dev/zero")
    link = tmp_path / "link.dbtake"
    link.symlink_to("/dev/null")
    with pytest.raises(TakeFileTypeError, match="is a device"):
        read_take(link)
    with pytest.raises(FileNotFoundError, match="missing.dbtake does not exist"):
        read_take(tmp_path / "missing.dbtake")
    assert not isinstance(TakeFileTypeError("x"), FileNotFoundError)


def test_a_sparse_file_is_read_with_bounded_memory(tmp_path):
    import tracemalloc
    path = tmp_path / "sparse.dbtake"
    samples = some_samples()
    data = write_take(path, samples)[:-17]  # no end record: a crash ...
    path.write_bytes(data)
    with open(path, "r+b") as handle:  # ... that left a hole of 256 MiB (a preallocated file)
        handle.truncate(len(data) + (256 << 20))
    tracemalloc.start()
    try:
        take = read_take(path)
        _current, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert take.samples == samples
    (damage,) = take.damage
    assert damage.offset == len(data) and damage.resumed_at is None
    assert damage.skipped_bytes == (256 << 20)
    assert peak < 8 << 20, peak  # a few chunks, not the file


def test_stream_take_hands_samples_to_a_sink_and_keeps_none(tmp_path):
    path = tmp_path / "s.dbtake"
    write_take(path, some_samples())
    got = []
    take = stream_take(path, got.append)
    assert got == some_samples() and take.samples == [] and take.samples_read == len(got)
    assert take.complete and not take.damaged


# ----- property-based fuzzing: damage never loses a sample recorded before it ---------------
def fuzz_samples(count: int) -> list[Sample]:
    kinds = [Kind.POSE, Kind.ORIENTATION, Kind.SCALARS, Kind.BUTTONS]
    out = []
    for i in range(count):
        kind = kinds[i % 4]
        data = {Kind.POSE: (0.1 * i, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0), Kind.ORIENTATION: (1.0, 0.0, 0.0, 0.0),
                Kind.SCALARS: tuple(float(v) for v in range(i % 6)), Kind.BUTTONS: (i, i & 1, 0)}[kind]
        out.append(Sample(f"src{i % 3}", f"ch{i % 5}", 1000 + i, None if i % 2 else i / 100, i if i % 3 else None,
                          kind, data, i & 3))
    return out


_FUZZ_SAMPLES = fuzz_samples(60)
_FUZZ_DATA: dict[str, bytes] = {}


def fuzz_take() -> bytes:
    if "data" not in _FUZZ_DATA:
        import tempfile
        with tempfile.TemporaryDirectory() as tmp:
            from pathlib import Path
            _FUZZ_DATA["data"] = write_take(Path(tmp) / "f.dbtake", _FUZZ_SAMPLES, fsync=False)
    return _FUZZ_DATA["data"]


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_fuzz_truncation_keeps_every_sample_that_ends_before_the_cut(data):
    whole = fuzz_take()
    cut = data.draw(st.integers(PREAMBLE.size, len(whole)))
    take = parse_take(whole[:cut], "cut.dbtake")
    expected = samples_ending_before(whole, _FUZZ_SAMPLES, cut)
    assert take.samples == expected
    assert take.complete == (cut == len(whole))
    if take.damage:
        assert [d.kind for d in take.damage] == [DamageKind.TRUNCATED]
        assert take.damage[0].samples_before == len(expected)


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_fuzz_byte_flips_keep_every_sample_that_ends_before_the_first_flip(data):
    whole = fuzz_take()
    flips = data.draw(st.lists(st.tuples(st.integers(PREAMBLE.size, len(whole) - 1), st.integers(1, 255)),
                               min_size=1, max_size=4, unique_by=lambda flip: flip[0]))
    damaged = bytearray(whole)
    for index, mask in flips:
        damaged[index] ^= mask
    take = parse_take(bytes(damaged), "flipped.dbtake")  # never raises past the preamble
    first = min(index for index, _ in flips)
    start = max(s for _tag, s, _e in record_spans(whole) if s <= first)
    expected = samples_ending_before(whole, _FUZZ_SAMPLES, start)
    assert take.samples[:len(expected)] == expected
    assert take.damage and take.damage[0].offset >= start
    # what comes back after the damage is real data, in order, never something invented
    rest = take.samples[len(expected):]
    positions = [_FUZZ_SAMPLES.index(s) for s in rest]
    assert positions == sorted(positions) and all(p >= len(expected) for p in positions)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_a_cut_file_reads_the_same_streamed_from_disk(tmp_path_factory, data):
    whole = fuzz_take()
    cut = data.draw(st.integers(0, len(whole)))
    path = tmp_path_factory.mktemp("fuzz") / "cut.dbtake"
    path.write_bytes(whole[:cut])
    from_disk = read_take(path)
    in_memory = parse_take(whole[:cut], str(path))
    assert from_disk.samples == in_memory.samples and from_disk.damage == in_memory.damage
