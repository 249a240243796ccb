"""ReplaySource: real-speed playback within a tolerance, fast playback, seek, loop."""

from __future__ import annotations

import time

import pytest

from demoblend_addon.devices.replay import ReplaySource
from demoblend_addon.devices.sample import Kind, Sample
from demoblend_addon.devices.source import SourceState
from demoblend_addon.devices.takefile import TakeWriter, read_take

PERIOD_NS = 20_000_000  # 50 Hz


def make_take(path, count=20, start_ns=5_000_000_000):
    with TakeWriter(path, [{"name": "vmc", "type": "vmc", "settings": {}}], fsync=False) as writer:
        for i in range(count):
            t = start_ns + i * PERIOD_NS
            writer.append(Sample("vmc", "hand.R", t, i * 0.02, i, Kind.POSE, (float(i), 0, 0, 1, 0, 0, 0)))
            if i % 5 == 0:
                writer.append(Sample("wii", "buttons", t + 1, None, None, Kind.BUTTONS, (i, i, 0)))
    return path


def collect(src, until, timeout_s=5.0):
    """Drain every few ms, noting when each sample became available."""
    got, arrivals = [], []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        batch = src.drain()
        now = time.monotonic_ns()
        got += batch
        arrivals += [now] * len(batch)
        if until(got):
            break
        time.sleep(0.002)
    return got, arrivals


def test_real_speed_keeps_spacing_and_timing(tmp_path):
    path = make_take(tmp_path / "r.dbtake")
    original = read_take(path).samples
    src = ReplaySource(path, speed=1.0)
    src.open()
    start = time.monotonic_ns()
    src.start()
    try:
        got, arrivals = collect(src, lambda g: len(g) == len(original))
        assert src.wait_state([SourceState.DISCONNECTED], 2.0)
    finally:
        src.close()
    assert src.finished
    assert [(s.source, s.channel, s.data, s.seq, s.t_device) for s in got] == \
        [(s.source, s.channel, s.data, s.seq, s.t_device) for s in original]
    # host stamps are re-based to now and keep the original spacing exactly
    assert [b.t_host_ns - a.t_host_ns for a, b in zip(got, got[1:])] == \
        [b.t_host_ns - a.t_host_ns for a, b in zip(original, original[1:])]
    assert abs(got[0].t_host_ns - start) < 200_000_000
    # each sample is delivered near its stamp (loose: a shared 2-core machine)
    lateness = [(arrival - s.t_host_ns) / 1e9 for s, arrival in zip(got, arrivals)]
    assert min(lateness) > -0.005 and max(lateness) < 0.25
    duration = (arrivals[-1] - arrivals[0]) / 1e9
    assert 0.3 < duration < 0.8  # the take spans 0.38 s


def test_fast_replay_delivers_everything_with_original_spacing(tmp_path):
    path = make_take(tmp_path / "f.dbtake", count=2000)
    original = read_take(path).samples
    src = ReplaySource(path, speed=None)
    src.max_pending_poses = 200  # back-pressure must hold playback rather than coalesce
    with src:
        got, _ = collect(src, lambda g: len(g) == len(original), timeout_s=20)
        assert src.wait_state([SourceState.DISCONNECTED], 2.0)
    assert len(got) == len(original) and src.stats.coalesced == 0
    assert [s.seq for s in got] == [s.seq for s in original]
    assert [b.t_host_ns - a.t_host_ns for a, b in zip(got, got[1:])] == \
        [b.t_host_ns - a.t_host_ns for a, b in zip(original, original[1:])]
    assert src.state_reason == "end of take"


def test_double_speed_compresses_stamps(tmp_path):
    path = make_take(tmp_path / "d.dbtake", count=10)
    src = ReplaySource(path, speed=2.0)
    with src:
        got, _ = collect(src, lambda g: len([s for s in g if s.kind is Kind.POSE]) == 10)
    poses = [s for s in got if s.kind is Kind.POSE]
    assert all(abs((b.t_host_ns - a.t_host_ns) - PERIOD_NS // 2) <= 1 for a, b in zip(poses, poses[1:]))


def test_seek_jumps_to_take_time(tmp_path):
    path = make_take(tmp_path / "s.dbtake", count=100)
    src = ReplaySource(path, speed=1.0)
    src.seek(1.0)  # before start: playback begins at 1.0 s
    with src:
        got, _ = collect(src, lambda g: len(g) >= 3)
        assert got[0].seq == 50
        src.seek(0.2)
        time.sleep(0.1)
        src.drain()
        got, _ = collect(src, lambda g: len(g) >= 1)
        assert got[0].seq < 50
        assert src.position_s < 1.0
    assert src.duration_s == pytest.approx(99 * 0.02, abs=1e-6)


def test_loop_starts_over(tmp_path):
    path = make_take(tmp_path / "l.dbtake", count=5)
    src = ReplaySource(path, speed=None, loop=True)
    with src:
        got, _ = collect(src, lambda g: len([s for s in g if s.kind is Kind.POSE]) >= 12)
        assert src.loops_played >= 2
        assert src.state != SourceState.DISCONNECTED
    seqs = [s.seq for s in got if s.kind is Kind.POSE][:12]
    assert seqs == [0, 1, 2, 3, 4, 0, 1, 2, 3, 4, 0, 1]


def test_empty_take_finishes_at_once(tmp_path):
    path = tmp_path / "empty.dbtake"
    TakeWriter(path).close()
    src = ReplaySource(path)
    with src:
        assert src.wait_state([SourceState.DISCONNECTED], 2.0)
        assert src.finished
        assert src.drain() == []


def test_missing_file_fails_in_open_naming_it(tmp_path):
    src = ReplaySource(tmp_path / "nope.dbtake")
    with pytest.raises(FileNotFoundError, match="nope.dbtake"):
        src.open()


def test_restart_after_the_end_plays_again(tmp_path):
    path = make_take(tmp_path / "again.dbtake", count=3)
    src = ReplaySource(path, speed=None)
    src.open()
    try:
        for _ in range(2):
            src.start()
            got, _ = collect(src, lambda g: len([s for s in g if s.kind is Kind.POSE]) == 3)
            assert src.wait_state([SourceState.DISCONNECTED], 2.0)
            src.stop()
            assert [s.seq for s in got if s.kind is Kind.POSE] == [0, 1, 2]
    finally:
        src.close()


def test_describe_for_take_headers(tmp_path):
    path = make_take(tmp_path / "desc.dbtake", count=2)
    description = ReplaySource(path, speed=None).describe()
    assert description["type"] == "replay" and description["settings"]["speed"] is None


def test_a_damaged_take_plays_what_is_intact_and_reports_the_damage_once(tmp_path):
    from demoblend_addon.devices.takefile import DamageKind
    path = make_take(tmp_path / "d.dbtake")
    data = bytearray(path.read_bytes())
    whole = read_take(path).samples
    data[len(data) // 2] ^= 0xFF  # one flipped byte in the middle ...
    path.write_bytes(bytes(data[:-40]))  # ... and cut inside a record, as a crash leaves it
    src = ReplaySource(path, speed=None)
    src.open()
    src.start()
    try:
        got, _ = collect(src, lambda g: src.finished)
    finally:
        src.close()
    kinds = [d.kind for d in src.damage]
    assert kinds[0] in (DamageKind.CRC_MISMATCH, DamageKind.BAD_LENGTH) and kinds[-1] == DamageKind.TRUNCATED
    plain = [(s.channel, s.data) for s in whole]
    assert len(got) >= len(whole) - 3  # the flipped record and the cut one, nothing else
    assert all((s.channel, s.data) in plain for s in got)
    (failure,) = src.pop_failures()
    assert failure.phase == "take_damage" and str(path) in failure.reason and failure.retrying
    assert src.pop_failures() == []


def test_a_fifo_or_a_directory_is_refused_in_open_with_what_it_is(tmp_path):
    import os
    from demoblend_addon.devices.takefile import TakeFileTypeError
    fifo = tmp_path / "live.dbtake"
    os.mkfifo(fifo)
    with pytest.raises(TakeFileTypeError, match="is a named pipe"):
        ReplaySource(fifo).open()
    with pytest.raises(TakeFileTypeError, match="is a directory"):
        ReplaySource(tmp_path).open()
