"""Source / ThreadedSource contract over a real loopback TCP line protocol; clock helpers."""

from __future__ import annotations

import random
import socket
import threading
import time
from dataclasses import dataclass

import pytest
from hypothesis import given, settings, strategies as st

from demoblend_addon.devices.sample import FLAG_STALE, FLAG_UNTRACKED, Kind, Sample
from demoblend_addon.devices.device_clock import DeviceClock, SequenceCounter, Unwrapper, sequence_gap
from demoblend_addon.devices.source import FatalSourceError, Source, SourceState, ThreadedSource, TransportLost


def pose(channel: str, i: int, source: str = "test") -> Sample:
    return Sample(source, channel, i, None, i, Kind.POSE, (float(i), 0.0, 0.0, 1.0, 0.0, 0.0, 0.0))


def buttons(i: int, source: str = "test") -> Sample:
    return Sample(source, "buttons", i, None, i, Kind.BUTTONS, (i, i, 0))


# ----- the queue, without threads ----------------------------------------------------------
def test_drain_returns_everything_in_order():
    src = Source("test")
    samples = [pose("hand.R", 1), buttons(2), pose("hand.R", 3), pose("head", 4)]
    src._publish(samples)
    assert src.drain() == samples
    assert src.drain() == []
    assert src.stats.received == 4


def test_newest_only_keeps_every_event_and_newest_pose_per_channel():
    src = Source("test")
    src._publish([pose("hand.R", 1), buttons(2), pose("hand.R", 3), buttons(4), pose("head", 5),
                  pose("hand.R", 6)])
    got = src.drain(newest_only=True)
    assert [(s.channel, s.t_host_ns) for s in got] == [("buttons", 2), ("buttons", 4), ("head", 5), ("hand.R", 6)]
    assert src.stats.coalesced == 2


def orientation(channel: str, i: int, source: str = "test") -> Sample:
    return Sample(source, channel, i, None, i, Kind.ORIENTATION, (1.0, 0.0, 0.0, 0.0))


def accel(channel: str, i: int, source: str = "test") -> Sample:
    return Sample(source, channel, i, None, i, Kind.ACCEL, (0.0, 0.0, float(i)))


def test_newest_only_keeps_the_newest_of_each_kind_on_a_channel():
    src = Source("test")
    src._publish([orientation("imu", 1), accel("imu", 1), orientation("imu", 2), accel("imu", 2),
                  buttons(3)])
    got = src.drain(newest_only=True)
    assert [(s.kind, s.t_host_ns) for s in got] == [(Kind.ORIENTATION, 2), (Kind.ACCEL, 2), (Kind.BUTTONS, 3)]
    assert src.stats.coalesced == 2


def test_queue_compaction_keeps_each_kind():
    src = Source("test")
    src.max_pending_poses = 4
    src._publish([sample for i in range(10) for sample in (orientation("imu", i), accel("imu", i))])
    got = src.drain()  # one publish of 20 pose-like samples: compacted once, to the newest of each kind
    assert [(s.kind, s.t_host_ns) for s in got] == [(Kind.ORIENTATION, 9), (Kind.ACCEL, 9)]
    assert src.stats.coalesced == 18


def test_last_pose_prefers_pose_or_orientation_and_takes_a_kind():
    src = Source("test")
    assert src.last_pose("imu") is None
    src._publish([accel("imu", 1)])
    assert src.last_pose("imu").kind is Kind.ACCEL  # nothing better on that channel
    src._publish([orientation("imu", 2), accel("imu", 3)])
    assert src.last_pose("imu").kind is Kind.ORIENTATION  # preferred over the newer accel
    assert src.last_pose("imu", kind=Kind.ACCEL).t_host_ns == 3
    assert src.last_pose("imu", kind=Kind.POSE) is None


def test_undrained_queue_coalesces_poses_but_never_events():
    src = Source("test")
    src.max_pending_poses = 10
    for i in range(100):
        src._publish([pose("hand.R", i), buttons(i)])
    got = src.drain()
    assert [s.t_host_ns for s in got if s.kind is Kind.BUTTONS] == list(range(100))
    poses = [s for s in got if s.kind is Kind.POSE]
    assert poses[-1].t_host_ns == 99 and len(poses) <= 11
    assert src.stats.coalesced + len(poses) == 100


def test_sinks_see_every_sample_and_broken_sinks_are_counted():
    src = Source("test")
    seen = []
    src.add_sink(seen.append)

    def broken(sample):
        raise RuntimeError("sink bug")

    src.add_sink(broken)
    src.max_pending_poses = 2
    samples = [pose("hand.R", i) for i in range(20)]
    for s in samples:
        src._publish([s])
    assert seen == samples
    assert src.stats.sink_errors == 20
    src.remove_sink(broken)
    src._publish([pose("hand.R", 99)])
    assert src.stats.sink_errors == 20


def test_outbox_is_bounded():
    src = Source("test")
    for i in range(src.outbox_maxlen + 5):
        src.send(i)
    assert src.stats.send_dropped == 5
    assert src._pop_command() == 5


def test_closed_source_cannot_reopen():
    src = Source("test")
    with src:
        pass
    with pytest.raises(RuntimeError, match="closed"):
        src.open()


# ----- a threaded source over a real TCP connection ----------------------------------------
class LineServer:
    """Loopback TCP server: each connection must start with b"HELLO\\n" (the device init);
    the test pushes lines "channel value" to the current connection and can drop it."""

    def __init__(self) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.listener.settimeout(0.05)
        self.port = self.listener.getsockname()[1]
        self.connections: list[socket.socket] = []
        self.received = bytearray()
        self.hellos = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.thread = threading.Thread(target=self._accept_loop, name="test-line-server")
        self.thread.start()

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self.listener.accept()
            except socket.timeout:
                self._poll_connections()
                continue
            except OSError:
                return
            conn.settimeout(1.0)
            with self._lock:
                self.connections.append(conn)
            self._poll_connections()

    def _poll_connections(self) -> None:
        with self._lock:
            conns = list(self.connections)
        for conn in conns:
            conn.setblocking(False)
            try:
                data = conn.recv(4096)
            except (BlockingIOError, OSError):
                continue
            finally:
                try:
                    conn.setblocking(True)
                except OSError:
                    pass
            self.received += data
            self.hellos = self.received.count(b"HELLO\n")

    @property
    def current(self) -> socket.socket | None:
        with self._lock:
            return self.connections[-1] if self.connections else None

    def push(self, text: str) -> None:
        self.current.sendall(text.encode())

    def drop(self) -> None:
        with self._lock:
            conns, self.connections = self.connections, []
        for conn in conns:
            conn.close()

    def close(self) -> None:
        self._stop.set()
        self.thread.join(5)
        self.listener.close()
        self.drop()


@dataclass(frozen=True)
class Command:
    """An output command of the line protocol declaring how the outbox treats it."""

    data: bytes
    key: str | None = None
    expires_after_s: float | None = None

    @property
    def coalesce_key(self) -> str | None:
        return self.key


class LineSource(ThreadedSource):
    source_type = "line"
    expected_period_s = 0.02
    backoff_initial_s = 0.01
    backoff_max_s = 0.04
    read_timeout_s = 0.01

    def __init__(self, port: int) -> None:
        super().__init__("line")
        self.port = port
        self.sock: socket.socket | None = None
        self.buffer = b""
        self.connect_calls = 0
        self.backoffs: list[float] = []
        self.history: list[SourceState] = []  # every state change, so short states are not missed

    def _set_state(self, state, reason):
        if not self.history or self.history[-1] != state:
            self.history.append(state)
        super()._set_state(state, reason)

    def _connect(self) -> None:
        self.connect_calls += 1
        sock = socket.create_connection(("127.0.0.1", self.port), timeout=0.5)
        sock.sendall(b"HELLO\n")
        self.sock = sock
        self.buffer = b""

    def _read(self, timeout_s: float) -> list[Sample]:
        self.sock.settimeout(timeout_s)
        try:
            data = self.sock.recv(4096)
        except socket.timeout:
            return []
        if not data:
            raise TransportLost("peer closed")
        self.buffer += data
        *lines, self.buffer = self.buffer.split(b"\n")
        out = []
        for line in lines:
            parts = line.decode().split()
            if len(parts) != 2:
                self.stats.malformed += 1
                continue
            if parts[0] == "raise":
                raise ValueError("parser bug")
            if parts[0] == "fatal":
                raise FatalSourceError("device says it is unsupported")
            kind = Kind.BUTTONS if parts[0] == "buttons" else Kind.POSE
            out.append(Sample(self.name, parts[0], time.monotonic_ns(), None, None, kind, (float(parts[1]),)))
        return out

    def _write(self, command) -> None:
        self.sock.sendall(command.data if isinstance(command, Command) else command)

    def _disconnect(self) -> None:
        if self.sock is not None:
            self.sock.close()
            self.sock = None

    def _wait_backoff(self, seconds: float) -> None:
        self.backoffs.append(seconds)
        super()._wait_backoff(seconds)


@pytest.fixture
def server():
    srv = LineServer()
    yield srv
    srv.close()


def test_streams_then_goes_stale_with_held_flagged_pose_then_streams_again(server, wait_until):
    src = LineSource(server.port)
    with src:
        assert wait_until(lambda: server.current is not None and server.hellos == 1)
        server.push("hand.R 1\nbuttons 5\n")
        assert wait_until(lambda: src.state == SourceState.STREAMING)
        assert wait_until(lambda: src.state == SourceState.STALE)
        got = src.drain()
        assert [s.channel for s in got[:2]] == ["hand.R", "buttons"]
        held = [s for s in got[2:] if s.flags & FLAG_STALE]
        assert [(s.channel, s.data) for s in held] == [("hand.R", (1.0,))]  # events are not re-sent
        assert src.stats.stale_events == 1
        server.push("hand.R 2\n")
        assert wait_until(lambda: src.stats.received == 3)  # the held pose is not new data
        assert wait_until(lambda: src.history[-2:] == [SourceState.STREAMING, SourceState.STALE])
        assert src.history.count(SourceState.STREAMING) == 2
    assert src.state == SourceState.DISCONNECTED
    assert not src.running


def test_loss_reconnects_and_reruns_init(server, wait_until):
    src = LineSource(server.port)
    with src:
        assert wait_until(lambda: server.hellos == 1)
        server.push("head 1\n")
        assert wait_until(lambda: src.stats.received == 1)
        server.drop()
        assert wait_until(lambda: server.hellos == 2)  # _connect ran again: the device init re-sent
        assert wait_until(lambda: src.stats.reconnects == 1)
        assert wait_until(lambda: server.current is not None)
        server.push("head 2\n")
        assert wait_until(lambda: src.stats.received == 2)
    assert [s.data for s in src.drain()] == [(1.0,), (2.0,)]
    assert src.connect_calls == 2


def test_backoff_doubles_to_the_cap_and_resets_after_data(wait_until):
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    listener.close()  # nothing listens: every attempt is refused
    src = LineSource(port)
    with src:
        assert wait_until(lambda: len(src.backoffs) >= 6)
        assert src.state in (SourceState.ERROR, SourceState.CONNECTING)
    assert src.backoffs[:6] == [0.01, 0.02, 0.04, 0.04, 0.04, 0.04]
    assert src.stats.connect_failures >= 6
    assert src.stats.reconnects == 0
    assert src.state == SourceState.DISCONNECTED


def test_default_backoff_constants():
    assert ThreadedSource.backoff_initial_s == 0.5
    assert ThreadedSource.backoff_max_s == 5.0
    assert ThreadedSource.stale_after_periods == 3.0


def test_error_state_names_the_reason(wait_until):
    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    listener.close()
    src = LineSource(port)
    src.backoff_initial_s = src.backoff_max_s = 0.2
    with src:
        assert wait_until(lambda: src.state == SourceState.ERROR)
        assert "cannot connect" in src.state_reason and "retrying in 0.2 s" in src.state_reason


def test_send_goes_through_the_outbox_in_the_io_thread(server, wait_until):
    src = LineSource(server.port)
    with src:
        assert wait_until(lambda: server.hellos == 1)
        src.send(b"RUMBLE 1\n")
        src.send(b"LED 3\n")
        assert wait_until(lambda: b"LED 3\n" in server.received)
        assert server.received.index(b"RUMBLE 1\n") < server.received.index(b"LED 3\n")
        assert src.stats.sent == 2


class SteppingClock:
    """An injected source clock: every reading advances it by `step` seconds (thread-safe),
    so write spacing is checked on the source's own schedule, not on wall-clock timings."""

    def __init__(self, step: float) -> None:
        self.step = step
        self.now = 1000.0
        self.lock = threading.Lock()

    def __call__(self) -> float:
        with self.lock:
            self.now += self.step
            return self.now


def test_min_write_interval_spaces_writes(server, wait_until):
    src = LineSource(server.port)
    src.min_write_interval_s = 0.03
    src.clock = SteppingClock(0.004)
    with src:
        assert wait_until(lambda: server.hellos == 1)
        for i in range(3):
            src.send(b"X%d\n" % i)
        assert wait_until(lambda: b"X0\nX1\nX2\n" in bytes(server.received))
    schedule = list(src.write_log)
    assert [what for _, what in schedule] == [b"X0\n", b"X1\n", b"X2\n"]
    gaps = [b - a for (a, _), (b, _) in zip(schedule, schedule[1:])]
    assert min(gaps) >= 0.03  # on the source's clock: the spacing it guarantees


def test_state_commands_coalesce_and_a_full_outbox_keeps_them():
    src = Source("test")
    src.send(Command(b"LED 1\n", key="leds"))
    src.send(Command(b"RUMBLE 1\n", key="rumble"))
    src.send(Command(b"LED 2\n", key="leds"))
    src.send(Command(b"RUMBLE 0\n", key="rumble"))
    assert [src._pop_command().data for _ in range(2)] == [b"LED 2\n", b"RUMBLE 0\n"]
    assert src._pop_command() is None and src.stats.send_coalesced == 2
    # a full outbox drops the oldest one-shot command, never the pending state
    src.send(Command(b"RUMBLE 0\n", key="rumble"))
    for i in range(src.outbox_maxlen):
        src.send(b"X%d" % i)
    assert src.stats.send_dropped == 1
    assert src._pop_command().data == b"RUMBLE 0\n"
    assert src._pop_command() == b"X1"


def test_expired_one_shot_commands_are_dropped_when_popped():
    src = Source("test")
    clock = SteppingClock(0.0)
    src.clock = clock
    src.send(Command(b"PULSE\n", expires_after_s=0.1))
    src.send(b"KEEP\n")
    clock.now += 0.2  # the device was away longer than the pulse lasts
    src.send(Command(b"PULSE 2\n", expires_after_s=0.1))
    assert src._pop_command() == b"KEEP\n"
    assert src._pop_command().data == b"PULSE 2\n"
    assert src.stats.send_expired == 1


def test_queued_while_disconnected_only_newest_state_is_written(server, wait_until):
    src = LineSource(server.port)
    src.send(Command(b"RUMBLE 1\n", key="rumble"))
    src.send(Command(b"PULSE\n", expires_after_s=0.0))
    src.send(Command(b"RUMBLE 0\n", key="rumble"))
    time.sleep(0.01)  # the zero-length pulse is stale by the time the source connects
    with src:
        assert wait_until(lambda: src.stats.sent == 1 and src.stats.send_expired == 1)
        assert wait_until(lambda: b"RUMBLE 0\n" in bytes(server.received))
    assert b"RUMBLE 1" not in bytes(server.received) and b"PULSE" not in bytes(server.received)


def test_unexpected_exception_is_an_error_then_retried(server, wait_until):
    src = LineSource(server.port)
    with src:
        assert wait_until(lambda: server.hellos == 1)
        server.push("raise 1\n")
        assert wait_until(lambda: server.hellos == 2)
        assert src.stats.reconnects == 1


def test_a_reader_that_fails_again_and_again_is_restarted_and_reported_once(server, wait_until):
    src = LineSource(server.port)
    with src:
        for expected_hellos in (1, 2, 3):
            assert wait_until(lambda: server.hellos == expected_hellos)
            assert wait_until(lambda: server.current is not None)
            server.push("raise 1\n")  # the same parser bug, three connections in a row
        assert wait_until(lambda: server.hellos == 4)
        assert wait_until(lambda: server.current is not None and src.state == SourceState.STALE)
        server.push("head 2\n")
        assert wait_until(lambda: src.stats.received == 1)  # the source went on after every failure
        failures = src.pop_failures()
        assert [(f.source, f.phase, f.exception, f.reason, f.retrying) for f in failures] == [
            ("line", "reader", "ValueError", "parser bug", True)]  # once, not three times
        assert src.last_error.repeats == 3 and src.stats.reader_failures == 3
        assert src.pop_failures() == []
    assert src.last_error.phase == "reader"  # kept after recovery, for the session to show


def test_non_finite_and_absurd_values_are_refused_counted_and_the_channel_flagged(server, wait_until):
    src = LineSource(server.port)
    with src:
        assert wait_until(lambda: server.current is not None)
        server.push("hand.R 1.5\nhand.R nan\nhand.R inf\nhand.R -1e300\nhead -inf\nhand.R 2.5\n")
        assert wait_until(lambda: src.stats.received == 5)
        got = src.drain()
        assert src.running and src.state == SourceState.STREAMING
    # each bad hand.R value is replaced by the last good one, flagged untracked; head had none
    assert [(s.channel, s.data, s.flags) for s in got if not s.flags & FLAG_STALE] == [
        ("hand.R", (1.5,), 0), ("hand.R", (1.5,), FLAG_UNTRACKED), ("hand.R", (1.5,), FLAG_UNTRACKED),
        ("hand.R", (1.5,), FLAG_UNTRACKED), ("hand.R", (2.5,), 0)]
    assert src.stats.rejected_values == 4 and src.stats.malformed == 4
    flags = src.flagged_channels
    assert set(flags) == {"hand.R", "head"}
    assert flags["hand.R"].rejected == 3 and "beyond" in flags["hand.R"].reason
    assert flags["head"].rejected == 1 and "non-finite" in flags["head"].reason
    assert src.last_error is None  # bad values are not failures: nothing stopped


def test_one_silent_channel_among_live_ones_is_held_and_flagged(server, wait_until):
    src = LineSource(server.port)  # expected period 20 ms: a channel is held after 60 ms of silence
    with src:
        assert wait_until(lambda: server.current is not None)
        server.push("a 1\nb 1\n")
        assert wait_until(lambda: src.stats.received == 2)
        deadline = time.monotonic() + 5.0
        while "b" not in src.stale_channels and time.monotonic() < deadline:
            server.push("a 1\n")  # a stays live, b is silent
            time.sleep(0.01)
        assert src.stale_channels and "b" in src.stale_channels
        assert src.state == SourceState.STREAMING  # the source as a whole is live
        held = [s for s in src.drain() if s.flags & FLAG_STALE and s.channel == "b"]
        assert len(held) == 1 and held[0].data == (1.0,)  # held once, with its last value
        assert src.stats.channel_stale_events >= 1 and src.stats.stale_events == 0
        server.push("a 1\nb 2\n")
        assert wait_until(lambda: "b" not in src.stale_channels)


def test_device_clock_ignores_unusable_device_times():
    clock = DeviceClock()
    assert clock.to_host_ns(1.0, 5_000_000_000) == 5_000_000_000
    for bad in (float("nan"), float("inf"), -float("inf"), 1e300):
        assert clock.to_host_ns(bad, 6_000_000_000) == 6_000_000_000
    assert clock.refused == 4
    assert clock.to_host_ns(2.0, 6_000_000_000) == 6_000_000_000  # the mapping is untouched


def test_fatal_error_stops_without_retry(server, wait_until):
    src = LineSource(server.port)
    src.open()
    src.start()
    try:
        assert wait_until(lambda: server.hellos == 1)
        server.push("fatal 1\n")
        assert wait_until(lambda: not src.running)
        assert src.state == SourceState.ERROR
        assert "unsupported" in src.state_reason
        assert server.hellos == 1
    finally:
        src.close()
    assert src.state == SourceState.ERROR  # stop() keeps the reason visible


def test_watchdog_counts_silence_as_a_loss(server, wait_until):
    src = LineSource(server.port)
    src.watchdog_s = 0.1
    with src:
        assert wait_until(lambda: server.hellos >= 2)


def test_malformed_lines_are_counted(server, wait_until):
    src = LineSource(server.port)
    with src:
        assert wait_until(lambda: server.hellos == 1)
        server.push("garbage\nhead 1\n")
        assert wait_until(lambda: src.stats.received == 1)
        assert src.stats.malformed == 1


def test_stop_then_start_again(server, wait_until):
    src = LineSource(server.port)
    src.open()
    src.start()
    assert wait_until(lambda: server.hellos == 1)
    src.stop()
    assert src.state == SourceState.DISCONNECTED and not src.running
    src.start()
    assert wait_until(lambda: server.hellos == 2)
    src.close()


# ----- device clock ------------------------------------------------------------------------
def test_device_clock_removes_jitter():
    rng = random.Random(4)
    clock = DeviceClock(window_s=2.0)
    true_offset_ns = 5_000_000_000
    errors = []
    for i in range(1000):
        t_dev = 100.0 + i * 0.01
        delay_ns = int(rng.uniform(0.0, 0.008) * 1e9)
        delay_ns = 0 if i % 50 == 0 else delay_ns  # now and then a packet arrives without delay
        host = int(t_dev * 1e9) + true_offset_ns + delay_ns
        mapped = clock.to_host_ns(t_dev, host)
        assert mapped <= host
        if i > 100:
            errors.append(mapped - (int(t_dev * 1e9) + true_offset_ns))
    assert max(abs(e) for e in errors) < 200_000  # jitter of 8 ms becomes < 0.2 ms


def test_device_clock_follows_drift():
    clock = DeviceClock(window_s=1.0, reset_after_s=0.5)
    for i in range(500):  # 100 ppm drift
        t_dev = i * 0.01
        host = int(t_dev * 1.0001 * 1e9) + 10**9
        mapped = clock.to_host_ns(t_dev, host)
    assert abs(mapped - host) < 150_000  # lags by at most window x drift
    assert clock.resets == 0


def steady(clock, t_dev0, host0, n, period=0.01):
    """Feed n on-time samples; returns the last (t_dev, host, mapped)."""
    for i in range(n):
        t_dev = t_dev0 + i * period
        host = host0 + int(i * period * 1e9)
        mapped = clock.to_host_ns(t_dev, host)
    return t_dev, host, mapped


def test_device_clock_resets_at_once_when_a_sample_arrives_before_it_was_sent():
    clock = DeviceClock(window_s=1.0, reset_after_s=1.0)
    _, host, _ = steady(clock, 0.0, 10**12, 100)
    # the device clock jumped 30 s forward: by the old mapping this sample is from the future
    mapped = clock.to_host_ns(31.0, host + 10_000_000)
    assert clock.resets == 1
    assert mapped == host + 10_000_000


def test_device_clock_survives_a_host_stall():
    clock = DeviceClock(window_s=5.0, reset_after_s=1.0, late_persist_s=0.5)
    host0 = 10**12
    t_dev, host, _ = steady(clock, 0.0, host0, 200)
    offset = clock.offset_ns
    # the host stalls for 2 s; the device's samples queue up and arrive in a burst
    stall_end = host + 2_000_000_000
    mapped = []
    for i in range(1, 201):
        sent = t_dev + i * 0.01
        arrival = max(stall_end + i * 200_000, host0 + int(sent * 1e9))  # the burst drains fast
        mapped.append(clock.to_host_ns(sent, arrival) - (int(round(sent * 1e9)) + offset))
    assert clock.resets == 0
    assert clock.offset_ns == offset
    assert max(abs(m) for m in mapped) == 0  # every sample keeps its send time


def test_device_clock_resets_when_it_stays_late_after_a_device_reboot():
    clock = DeviceClock(window_s=5.0, reset_after_s=1.0, late_persist_s=0.5)
    host0 = 10**12
    _, host, _ = steady(clock, 100.0, host0, 200)
    # the device rebooted: its clock restarts near 0 while host time goes on
    resets_at = None
    for i in range(100):
        t_dev = i * 0.01
        arrival = host + 10_000_000 + int(i * 0.01 * 1e9)
        mapped = clock.to_host_ns(t_dev, arrival)
        if clock.resets and resets_at is None:
            resets_at = i
    assert clock.resets == 1
    assert resets_at * 0.01 == pytest.approx(0.5, abs=0.011)  # after it stayed late for 0.5 s
    assert mapped == arrival  # the new relation: on-time samples map to their arrival


def test_device_clock_unwraps_a_wrapping_counter():
    wrap_s = 2**32 / 1e6  # u32 microseconds
    clock = DeviceClock(window_s=5.0, wrap_s=wrap_s)
    host0 = 10**12
    t_dev = wrap_s - 0.05
    mapped = []
    for i in range(10):
        raw = (t_dev + i * 0.01) % wrap_s
        host = host0 + i * 10_000_000
        mapped.append(clock.to_host_ns(raw, host))
    steps = [b - a for a, b in zip(mapped, mapped[1:])]
    assert all(abs(s - 10_000_000) < 2_000 for s in steps)
    assert clock.resets == 0


def test_unwrapper():
    unwrap = Unwrapper(256)
    values = [250, 253, 2, 5, 3, 255, 10]
    assert [unwrap(v) for v in values] == [250, 253, 258, 261, 259, 255, 266]


@pytest.mark.parametrize("previous,current,modulus,missing", [
    (1, 2, 256, 0), (1, 5, 256, 3), (255, 0, 256, 0), (254, 1, 256, 2), (10, 10, 256, 0),
    (10, 9, 256, 0), (65535, 3, 65536, 3),
])
def test_sequence_gap(previous, current, modulus, missing):
    assert sequence_gap(previous, current, modulus) == missing


def test_sequence_counter_counts_across_wraps_and_ignores_reordering():
    counter = SequenceCounter(256)
    for seq in [250, 251, 253, 255, 0, 1, 0, 4]:
        counter.update(seq)
    assert counter.gaps == 1 + 1 + 2


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**16 - 1), st.integers(0, 2**15 - 1))
def test_sequence_gap_property(start, skipped):
    modulus = 2**16
    assert sequence_gap(start, (start + skipped + 1) % modulus, modulus) == skipped


def test_device_layer_imports_without_bpy_or_mathutils():
    import subprocess
    import sys
    code = (
        "import sys, importlib.abc\n"
        "class Block(importlib.abc.MetaPathFinder):\n"
        "    def find_spec(self, name, path=None, target=None):\n"
        "        if name.split('.')[0] in ('bpy', 'mathutils'):\n"
        "            raise ImportError('blocked ' + name)\n"
        "sys.meta_path.insert(0, Block())\n"
        "import demoblend_addon.devices.source, demoblend_addon.devices.takefile, demoblend_addon.devices.replay\n"
        "import demoblend_addon.devices.osc, demoblend_addon.devices.vmc, demoblend_addon.devices.vrpn\n"
        "assert 'bpy' not in sys.modules and 'mathutils' not in sys.modules\n"
    )
    import pathlib
    root = pathlib.Path(__file__).resolve().parents[2]
    result = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr


def test_a_connection_that_worked_for_a_while_resets_the_back_off_and_the_repeats(server, wait_until):
    src = LineSource(server.port)
    src.stable_connection_s = 0.2
    with src:
        for round_ in range(2):
            assert wait_until(lambda: server.hellos == round_ + 1 and server.current is not None)
            server.push("head 1\n")
            assert wait_until(lambda: src.stats.received == round_ + 1)
            time.sleep(0.3)  # streamed for longer than stable_connection_s
            server.drop()
        assert wait_until(lambda: server.hellos == 3)
    assert src.backoffs[:2] == [0.01, 0.01]  # afresh after each working connection
    assert [f.phase for f in src.pop_failures()] == ["lost", "lost"]  # each loss is news
