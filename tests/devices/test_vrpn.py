"""VRPN tracker client: byte vectors, stream framing under damage, and a real loopback TCP
server written here (cookie, descriptions with the server's own ids, Pos_Quat, reconnect)."""

from __future__ import annotations

import socket
import struct
import threading
import time

import pytest
from hypothesis import given, settings, strategies as st

from demoblend_addon.devices.source import SourceState
from demoblend_addon.devices.vrpn import (
    COOKIE, DISCONNECT_MESSAGE, POS_QUAT, SENDER_DESCRIPTION, TYPE_DESCRIPTION, VRPNSource, VrpnProtocolError,
    VrpnStreamParser, VrpnTrackerDecoder, decode_description, encode_description, encode_message, encode_pos_quat,
    parse_cookie, parse_device_name, parse_vrpn_bytes,
)

# devices.md §4: header of a 64-byte Pos_Quat at 1700000000.5 s, sender 0, type 1
HEADER_VECTOR = bytes.fromhex("00000058 6553F100 0007A120 00000000 00000001 00000000".replace(" ", ""))


def test_header_vector():
    payload = encode_pos_quat(0, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0))
    assert len(payload) == 64
    message = encode_message(0, 1, payload, sec=1700000000, usec=500000)
    assert message[:24] == HEADER_VECTOR and len(message) == 88
    (parsed,) = VrpnStreamParser().feed(message)
    assert (parsed.sender, parsed.type, parsed.time_s, parsed.payload) == (0, 1, 1700000000.5, payload)


def test_cookie():
    assert len(COOKIE) == 24 and COOKIE.startswith(b"vrpn: ver. 07.38  0")
    assert parse_cookie(COOKIE) == (7, 38)
    assert parse_cookie(b"vrpn: ver. 07.35  0".ljust(24, b"\0")) == (7, 35)
    with pytest.raises(VrpnProtocolError):
        parse_cookie(b"HTTP/1.1 400 Bad Request\r\n")


def test_descriptions_and_padding():
    message = encode_description(4, TYPE_DESCRIPTION, "vrpn_Tracker Pos_Quat")
    assert len(message) % 8 == 0
    (parsed,) = VrpnStreamParser().feed(message)
    assert parsed.type == TYPE_DESCRIPTION and parsed.sender == 4
    assert decode_description(parsed.payload) == "vrpn_Tracker Pos_Quat"
    with pytest.raises(VrpnProtocolError):
        decode_description(b"\x00\x00\x00\x10abc")


def server_stream(tracker_id=1, pos_quat_id=4, sensors=((0, (1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 1.0)),)) -> bytes:
    out = [encode_description(0, SENDER_DESCRIPTION, "VRPN Control"),
           encode_description(tracker_id, SENDER_DESCRIPTION, "Tracker0"),
           encode_description(2, SENDER_DESCRIPTION, "vrpn_Forwarder_Brain"),
           encode_description(3, TYPE_DESCRIPTION, "vrpn_Tracker Velocity"),
           encode_description(pos_quat_id, TYPE_DESCRIPTION, "vrpn_Tracker Pos_Quat")]
    for sensor, pos, quat in sensors:
        out.append(encode_message(tracker_id, pos_quat_id, encode_pos_quat(sensor, pos, quat),
                                  sec=1700000000, usec=250000))
        out.append(encode_message(tracker_id, 3, b"\x00" * 64))  # velocity: ignored
        out.append(encode_message(2, pos_quat_id, encode_pos_quat(9, pos, quat)))  # another sender
    return b"".join(out)


def test_stream_byte_by_byte_equals_all_at_once():
    data = server_stream(sensors=[(s, (s, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)) for s in range(3)])
    whole = VrpnStreamParser().feed(data)
    parser = VrpnStreamParser()
    pieces = []
    for i in range(len(data)):
        pieces += parser.feed(data[i:i + 1])
    assert pieces == whole and parser.malformed == 0


def test_samples_map_by_name_not_by_id():
    samples = parse_vrpn_bytes(server_stream(tracker_id=7, pos_quat_id=11), t_host_ns=99)
    (sample,) = samples
    assert sample.channel == "sensor0" and sample.source == "vrpn:Tracker0"
    assert sample.data == (1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0)  # x,y,z,w -> w,x,y,z
    assert sample.t_device == 1700000000.25 and sample.t_host_ns == 99


def test_y_up_conversion():
    import math
    s = math.sqrt(0.5)
    decoder = VrpnTrackerDecoder("Tracker0", "v", {0: "head"}, up_axis="y")
    stream = server_stream(sensors=[(0, (0.1, 1.7, -0.2), (0.0, s, 0.0, s))])  # 90 deg about Y (up)
    (sample,) = decoder.decode(VrpnStreamParser().feed(stream), 0)
    assert sample.channel == "head"
    assert sample.data[:3] == pytest.approx((0.1, 0.2, 1.7))  # Y up -> Z up, -Z forward -> +Y
    assert sample.data[3:] == pytest.approx((s, 0.0, 0.0, s))  # about up (now Z)


def test_short_pos_quat_is_malformed():
    decoder = VrpnTrackerDecoder("Tracker0", "v")
    data = server_stream()[:0] + encode_description(1, SENDER_DESCRIPTION, "Tracker0") \
        + encode_description(4, TYPE_DESCRIPTION, "vrpn_Tracker Pos_Quat") + encode_message(1, 4, b"\x00" * 10)
    assert decoder.decode(VrpnStreamParser().feed(data), 0) == [] and decoder.malformed == 1


def test_sequence_gaps_are_counted_across_the_connection():
    decoder = VrpnTrackerDecoder("Tracker0", "v")
    data = encode_description(1, SENDER_DESCRIPTION, "Tracker0") + encode_description(
        4, TYPE_DESCRIPTION, "vrpn_Tracker Pos_Quat")
    for seq in (3, 4, 7, 8):  # 5 and 6 missing
        data += encode_message(1, 4, encode_pos_quat(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)), seq=seq)
    samples = decoder.decode(VrpnStreamParser().feed(data), 0)
    assert [s.seq for s in samples] == [3, 4, 7, 8] and decoder.gaps == 2


def test_impossible_length_desyncs_and_is_counted():
    parser = VrpnStreamParser()
    assert parser.feed(struct.pack(">6I", 3, 0, 0, 0, 0, 0)) == []
    assert parser.desynced and parser.malformed == 1
    assert parser.feed(server_stream()) == []


def test_truncation_at_every_offset():
    data = server_stream(sensors=[(s, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)) for s in range(2)])
    full = VrpnStreamParser().feed(data)
    for cut in range(len(data)):
        messages = VrpnStreamParser().feed(data[:cut])
        assert messages == full[:len(messages)]


def frame_bounds(messages: list) -> list[int]:
    """Byte offsets at which each framed message starts (and the end), from its payload size."""
    bounds = [0]
    for message in messages:
        bounds.append(bounds[-1] + 24 + (len(message.payload) + 7) // 8 * 8)
    return bounds


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_are_framed_or_counted_as_a_desync(data):
    parser = VrpnStreamParser()
    decoder = VrpnTrackerDecoder("Tracker0", "v")
    messages = parser.feed(data)
    decoder.decode(messages, 0)
    assert parser.malformed == (1 if parser.desynced else 0)  # a desync is counted, once
    if parser.desynced:
        # unframeable: nothing more comes out until the connection is reset ...
        assert parser.feed(server_stream()) == []
        # ... and after the reset the server's stream decodes exactly as a clean one
        recovered = VrpnTrackerDecoder("Tracker0", "v").decode(VrpnStreamParser().feed(server_stream()), 0)
        assert [(x.channel, x.data) for x in recovered] == [("sensor0", (1.0, 2.0, 3.0, 1.0, 0.0, 0.0, 0.0))]
    else:
        # every byte is accounted for: in a framed message or waiting for the rest of one
        assert frame_bounds(messages)[-1] + len(parser._buffer) == len(data)
        assert len(parser._buffer) < 24 or struct.unpack_from(">I", parser._buffer)[0] > len(parser._buffer) - 7


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 400), st.binary(min_size=1, max_size=8))
def test_damage_spoils_only_the_frames_it_hits(offset, noise):
    clean_bytes = server_stream(sensors=[(s, (s, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)) for s in range(3)])
    clean = VrpnStreamParser().feed(clean_bytes)
    bounds = frame_bounds(clean)
    assert bounds[-1] == len(clean_bytes)
    offset = min(offset, len(clean_bytes) - 1)
    damaged = bytearray(clean_bytes)
    damaged[offset:offset + len(noise)] = noise[:len(clean_bytes) - offset]
    end = offset + len(noise[:len(clean_bytes) - offset])  # damage covers [offset, end)
    first_hit = max(i for i in range(len(clean)) if bounds[i] <= offset)
    last_hit = max(i for i in range(len(clean)) if bounds[i] < end)
    parser = VrpnStreamParser()
    got = parser.feed(bytes(damaged))
    assert parser.malformed == (1 if parser.desynced else 0)
    # every frame before the damage is intact and decodes exactly as in the clean stream
    assert got[:first_hit] == clean[:first_hit]
    decoder, reference = VrpnTrackerDecoder("Tracker0", "v"), VrpnTrackerDecoder("Tracker0", "v")
    assert decoder.decode(got[:first_hit], 0) == reference.decode(clean[:first_hit], 0)
    length_hit = any(offset < bounds[i] + 4 and bounds[i] < end for i in range(first_hit, last_hit + 1))
    if not length_hit:
        # the framing survived: the damaged frames are replaced one for one, the rest intact
        assert not parser.desynced and len(got) == len(clean)
        assert got[last_hit + 1:] == clean[last_hit + 1:]
        system = (SENDER_DESCRIPTION, TYPE_DESCRIPTION, DISCONNECT_MESSAGE)
        hit = list(zip(got[first_hit:last_hit + 1], clean[first_hit:last_hit + 1]))
        if not any(g.type in system or c.type in system for g, c in hit):
            # no name table was touched: every sample after the damage decodes as in the clean stream
            decoder.decode(got[first_hit:last_hit + 1], 0)
            reference.decode(clean[first_hit:last_hit + 1], 0)
            assert decoder.decode(got[last_hit + 1:], 0) == reference.decode(clean[last_hit + 1:], 0)


@pytest.mark.parametrize("spec,expected", [
    ("Tracker0@localhost", ("Tracker0", "localhost", 3883)),
    ("Tracker0@127.0.0.1:3884", ("Tracker0", "127.0.0.1", 3884)),
    ("Rigid Body 1@[::1]:4000", ("Rigid Body 1", "::1", 4000)),
])
def test_device_names(spec, expected):
    assert parse_device_name(spec) == expected


@pytest.mark.parametrize("spec", ["Tracker0", "@host", "T@", "T@host:x", "T@host:70000", "T@tcp://h:1"])
def test_bad_device_names(spec):
    with pytest.raises(ValueError, match="VRPN device"):
        parse_device_name(spec)


# ----- a small VRPN server on loopback --------------------------------------------------------
class ScriptedVrpnServer:
    """Loopback server: answers the cookie, then runs ``script(conn, number)`` for each
    connection (numbered from 1, each in its own thread); the connection closes when the
    script returns."""

    def __init__(self, script, cookie: bytes = COOKIE) -> None:
        self.listener = socket.create_server(("127.0.0.1", 0))
        self.listener.settimeout(0.05)
        self.port = self.listener.getsockname()[1]
        self.script = script
        self.cookie = cookie
        self.client_cookies: list[bytes] = []
        self.connections = 0
        self.sessions: list[threading.Thread] = []
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, name="test-vrpn-server")
        self.thread.start()

    def _serve(self) -> None:
        while not self.stop.is_set():
            try:
                conn, _ = self.listener.accept()
            except socket.timeout:
                continue
            self.connections += 1
            session = threading.Thread(target=self._session, args=(conn, self.connections),
                                       name="test-vrpn-server-session")
            self.sessions.append(session)
            session.start()

    def _session(self, conn: socket.socket, number: int) -> None:
        with conn:
            try:
                conn.settimeout(2.0)
                self.client_cookies.append(conn.recv(24))
                conn.sendall(self.cookie)
                self.script(conn, number)
            except OSError:
                pass

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)
        for session in self.sessions:
            session.join(10)
        self.listener.close()


class FakeVrpnServer(ScriptedVrpnServer):
    """Describes itself with ids that change per connection, then streams Pos_Quat messages
    for two sensors until told to drop."""

    def __init__(self, cookie: bytes = b"vrpn: ver. 07.35  0".ljust(24, b"\0")) -> None:
        self.client_bytes = bytearray()
        self.send_disconnect = False
        self._drop = threading.Event()
        super().__init__(self._stream, cookie)

    def drop(self) -> None:
        self._drop.set()

    def _stream(self, conn: socket.socket, number: int) -> None:
        tracker_id = 1 + number  # the server's choice, different every time
        pos_quat_id = 3 + 2 * number
        try:
            if not self.cookie.startswith(b"vrpn: ver. 07"):
                time.sleep(0.2)
                return
            conn.sendall(encode_description(0, SENDER_DESCRIPTION, "VRPN Control")
                         + encode_description(tracker_id, SENDER_DESCRIPTION, "Tracker0")
                         + encode_description(pos_quat_id, TYPE_DESCRIPTION, "vrpn_Tracker Pos_Quat"))
            conn.settimeout(0.0)
            frame = 0
            while not self.stop.is_set() and not self._drop.is_set():
                now = time.time()
                sec, usec = int(now), int((now % 1) * 1e6)
                chunk = b"".join(
                    encode_message(tracker_id, pos_quat_id,
                                   encode_pos_quat(sensor, (frame * 0.01, sensor, 0.0), (0.0, 0.0, 0.0, 1.0)),
                                   sec=sec, usec=usec)
                    for sensor in (0, 1))
                conn.sendall(chunk)
                if self.send_disconnect and frame == 3:
                    conn.sendall(encode_message(0, DISCONNECT_MESSAGE, b""))
                    self.send_disconnect = False
                try:
                    self.client_bytes += conn.recv(4096)
                except (BlockingIOError, OSError):
                    pass
                frame += 1
                time.sleep(0.01)
        finally:
            self._drop.clear()


@pytest.fixture
def vrpn_server():
    server = FakeVrpnServer()
    yield server
    server.close()


def make_source(port: int) -> VRPNSource:
    src = VRPNSource(f"Tracker0@127.0.0.1:{port}", sensor_map={0: "hand.R", 1: "head"})
    src.backoff_initial_s = 0.02
    src.backoff_max_s = 0.1
    return src


def test_streams_from_a_server_over_tcp(vrpn_server, wait_until):
    src = make_source(vrpn_server.port)
    with src:
        assert wait_until(lambda: src.stats.received >= 10)
        assert src.state == SourceState.STREAMING
        assert src.server_version == (7, 35)
    samples = src.drain()
    assert {s.channel for s in samples} == {"hand.R", "head"}
    assert all(s.source == "vrpn:Tracker0@127.0.0.1" for s in samples)
    head = [s for s in samples if s.channel == "head"]
    assert head[0].data[:3] == (0.0, 1.0, 0.0) and head[0].data[3:] == (1.0, 0.0, 0.0, 0.0)
    # device clock mapped to host time: monotonic, never after arrival
    stamps = [s.t_host_ns for s in samples if s.channel == "hand.R"]
    assert stamps == sorted(stamps) and stamps[-1] <= time.monotonic_ns()
    assert vrpn_server.client_cookies[0].startswith(b"vrpn: ver. 07.38")
    assert src.stats.malformed == 0


def test_reconnects_after_the_server_drops_and_remaps_ids(vrpn_server, wait_until):
    src = make_source(vrpn_server.port)
    with src:
        assert wait_until(lambda: src.stats.received >= 4)
        vrpn_server.drop()
        assert wait_until(lambda: src.stats.reconnects == 1)
        before = src.stats.received
        assert wait_until(lambda: src.stats.received >= before + 4)  # new ids, still decoded
        assert src.state == SourceState.STREAMING
    assert vrpn_server.connections == 2


def test_server_disconnect_message_triggers_reconnect(vrpn_server, wait_until):
    vrpn_server.send_disconnect = True
    src = make_source(vrpn_server.port)
    with src:
        assert wait_until(lambda: src.stats.reconnects >= 1)


def test_major_version_mismatch_is_a_fatal_error(wait_until):
    server = FakeVrpnServer(cookie=b"vrpn: ver. 06.00  0".ljust(24, b"\0"))
    try:
        src = make_source(server.port)
        with src:
            assert wait_until(lambda: not src.running)
            assert src.state == SourceState.ERROR
            assert "06.00" in src.state_reason and "major" in src.state_reason
        assert server.connections == 1
    finally:
        server.close()


def test_nobody_listening_is_an_error_then_retries(wait_until):
    probe = socket.create_server(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    src = make_source(port)
    with src:
        assert wait_until(lambda: src.stats.connect_failures >= 2)
        assert src.state in (SourceState.ERROR, SourceState.CONNECTING)


def test_settings_for_take_headers():
    src = VRPNSource("Tracker0@localhost", sensor_map={0: "spine"}, up_axis="y")
    assert src.describe()["settings"] == {"device": "Tracker0@localhost", "sensor_map": {"0": "spine"},
                                          "up_axis": "y", "use_device_clock": True}
    assert POS_QUAT.size == 64


# ----- hostile and broken servers ------------------------------------------------------------
def describe_tracker0(tracker_id: int = 1, pos_quat_id: int = 4) -> bytes:
    return (encode_description(0, SENDER_DESCRIPTION, "VRPN Control")
            + encode_description(tracker_id, SENDER_DESCRIPTION, "Tracker0")
            + encode_description(pos_quat_id, TYPE_DESCRIPTION, "vrpn_Tracker Pos_Quat"))


def pos_quat_message(sensor: int = 0, position=(0.1, 0.2, 1.0), quat_xyzw=(0.0, 0.0, 0.0, 1.0)) -> bytes:
    return encode_message(1, 4, encode_pos_quat(sensor, position, quat_xyzw), sec=int(time.time()))


@pytest.fixture
def scripted():
    servers = []

    def start(script):
        servers.append(ScriptedVrpnServer(script))
        return servers[-1]

    yield start
    for server in servers:
        server.close()


class RecordingVRPNSource(VRPNSource):
    """Records the back-off sequence (tests only)."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.backoffs: list[float] = []

    def _wait_backoff(self, seconds: float) -> None:
        self.backoffs.append(seconds)
        super()._wait_backoff(seconds)


def test_a_server_sending_400_huge_names_keeps_the_tables_and_memory_bounded(scripted, wait_until):
    import resource
    from demoblend_addon.devices.vrpn import MAX_DESCRIPTIONS, MAX_MESSAGE, MAX_NAME_LENGTH
    huge = "x" * (256 << 10)

    def script(conn, number):
        for i in range(400):
            conn.sendall(encode_description(100 + i, SENDER_DESCRIPTION, huge + str(i)))
        for i in range(2 * MAX_DESCRIPTIONS):  # and many short distinct names, filling the tables
            conn.sendall(encode_description(1000 + i, TYPE_DESCRIPTION, f"type{i}")
                         + encode_description(5000 + i, SENDER_DESCRIPTION, f"sender{i}"))
        conn.sendall(describe_tracker0())
        while not server.stop.is_set():
            conn.sendall(pos_quat_message())
            time.sleep(0.01)

    server = scripted(script)
    src = make_source(server.port)
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with src:
        assert wait_until(lambda: src.stats.received >= 5, timeout_s=60.0)
        decoder = src.decoder
        assert len(decoder.senders) <= MAX_DESCRIPTIONS and len(decoder.types) <= MAX_DESCRIPTIONS
        assert max(map(len, decoder.senders.values())) <= MAX_NAME_LENGTH
        assert decoder.descriptions_refused >= 400 + 2 * MAX_DESCRIPTIONS
        assert len(decoder.senders) == len(decoder.types) == MAX_DESCRIPTIONS  # full, yet Tracker0 streams
        assert len(src._parser._buffer) <= MAX_MESSAGE
    grown_mib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss_before) / 1024  # KiB on Linux
    assert grown_mib < 64, grown_mib  # 100 MiB of names went by; at most a few messages' worth stayed
    assert server.connections == 1  # not a framing error: the same connection streams on


def test_a_connection_that_dies_after_partial_data_backs_off_like_any_other(scripted, wait_until):
    def script(conn, number):
        conn.sendall(describe_tracker0() + pos_quat_message())
        time.sleep(0.02)
        conn.sendall(pos_quat_message()[:30])  # half a message, then the server dies

    server = scripted(script)
    src = RecordingVRPNSource(f"Tracker0@127.0.0.1:{server.port}")
    src.backoff_initial_s, src.backoff_max_s = 0.01, 0.08
    src.stable_connection_s = 5.0  # no connection here lasts that long, however slow the machine
    with src:
        assert wait_until(lambda: len(src.backoffs) >= 5, timeout_s=10.0)
    assert src.backoffs[:5] == [0.01, 0.02, 0.04, 0.08, 0.08]  # doubling, not restarting at each sample
    assert src.stats.received >= 4
    assert [f.phase for f in src.pop_failures()] == ["lost"]  # reported once


def test_a_stream_stale_for_seconds_reconnects(scripted, wait_until):
    def script(conn, number):
        conn.sendall(describe_tracker0())
        for _ in range(5):
            conn.sendall(pos_quat_message())
            time.sleep(0.01)
        server.stop.wait(5.0)  # then hangs with the socket open: no close, no data

    server = scripted(script)
    src = make_source(server.port)
    src.stale_reconnect_s = 0.3
    with src:
        assert wait_until(lambda: src.stats.reconnects >= 1, timeout_s=5.0)
        assert src.stats.received >= 5
        failure = src.last_error
        assert failure.phase == "lost" and "no tracker data" in failure.reason and failure.retrying


def test_a_tracker_name_the_server_never_serves_is_reported_with_the_names_it_describes(
        vrpn_server, wait_until):
    src = VRPNSource(f"Tracker9@127.0.0.1:{vrpn_server.port}")
    src.not_served_after_s = 0.3
    with src:
        # the failure, and the source gone STALE (no data in three periods: its own clock)
        assert wait_until(lambda: src.last_error is not None and src.state == SourceState.STALE)
        (failure,) = src.pop_failures()
        assert failure.phase == "not_served" and failure.exception == "TrackerNotServed"
        assert "'Tracker9'" in failure.reason and "'Tracker0'" in failure.reason and "'VRPN Control'" in failure.reason
        assert "Tracker0" in src.state_reason and src.state == SourceState.STALE
        time.sleep(0.5)
        assert src.pop_failures() == [] and src.stats.reconnects == 0  # once, and the connection stays
