"""OSC parser and the VMC receiver: byte vectors, python-osc as an independent encoder,
fuzzing, the Unity -> Blender frame conversion, and real loopback UDP."""

from __future__ import annotations

import math
import time
import random
import socket
import struct

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from pythonosc import osc_bundle_builder, osc_message_builder, udp_client
from pythonosc.osc_bundle import OscBundle
from pythonosc.osc_message import OscMessage as PyOscMessage

from demoblend_addon.devices import osc
from demoblend_addon.devices.device_clock import DeviceClock
from demoblend_addon.devices.sample import FLAG_STALE, FLAG_UNTRACKED, Kind
from demoblend_addon.devices.source import SourceState
from demoblend_addon.devices.vmc import (
    DEFAULT_ADDRESS, DEFAULT_PORT, VMCSource, VmcDecoder, parse_vmc_packet, unity_to_blender_position,
    unity_to_blender_quaternion,
)

# devices.md §4: /VMC/Ext/Bone/Pos "Head" 0 1.5 0 0 0 0 1
VMC_VECTOR = bytes.fromhex(
    "2F564D43 2F457874 2F426F6E 652F506F 73000000 2C736666 66666666 66000000 48656164 00000000"
    " 00000000 3FC00000 00000000 00000000 00000000 00000000 3F800000".replace(" ", ""))


def py_message(address, *args) -> bytes:
    builder = osc_message_builder.OscMessageBuilder(address=address)
    for arg in args:
        builder.add_arg(arg)
    return builder.build().dgram


def py_bundle(*messages: bytes) -> bytes:
    builder = osc_bundle_builder.OscBundleBuilder(osc_bundle_builder.IMMEDIATELY)
    for dgram in messages:
        builder.add_content(PyOscMessage(dgram))
    return builder.build().dgram


# ----- OSC ---------------------------------------------------------------------------------
def test_vmc_vector_parses_and_round_trips():
    assert len(VMC_VECTOR) == 68
    messages, malformed = osc.parse_packet(VMC_VECTOR)
    assert malformed == 0
    assert messages == [osc.OscMessage("/VMC/Ext/Bone/Pos", ("Head", 0.0, 1.5, 0.0, 0.0, 0.0, 0.0, 1.0))]
    assert osc.encode_message("/VMC/Ext/Bone/Pos", "Head", 0.0, 1.5, 0.0, 0.0, 0.0, 0.0, 1.0) == VMC_VECTOR


def test_python_osc_encodes_the_same_bytes_and_reads_ours():
    assert py_message("/VMC/Ext/Bone/Pos", "Head", 0.0, 1.5, 0.0, 0.0, 0.0, 0.0, 1.0) == VMC_VECTOR
    theirs = PyOscMessage(osc.encode_message("/a/b", 3, 2.5, "x", b"\x01\x02\x03", True, False, None))
    assert theirs.address == "/a/b"
    assert theirs.params == [3, 2.5, "x", b"\x01\x02\x03", True, False, None]


def test_all_type_tags():
    dgram = py_message("/types", 7, 0.5, "text", b"blob!", True, False, None)
    (message,), malformed = osc.parse_packet(dgram)
    assert malformed == 0 and message.args == (7, 0.5, "text", b"blob!", True, False, None)
    raw = (b"/x\x00\x00" + b",hdcmI[if]S\x00" + struct.pack(">q", -5) + struct.pack(">d", 0.25)
           + struct.pack(">I", ord("A")) + b"\x90\x3c\x7f\x00" + struct.pack(">i", 1) + struct.pack(">f", 2.0)
           + b"sym\x00")
    (message,), malformed = osc.parse_packet(raw)
    assert malformed == 0
    assert message.args == (-5, 0.25, "A", b"\x90\x3c\x7f\x00", None, (1, 2.0), "sym")


def test_nested_bundles_with_python_osc():
    inner = py_bundle(py_message("/inner", 1), py_message("/inner", 2))
    builder = osc_bundle_builder.OscBundleBuilder(osc_bundle_builder.IMMEDIATELY)
    builder.add_content(PyOscMessage(py_message("/outer", 0)))
    builder.add_content(OscBundle(inner))
    messages, malformed = osc.parse_packet(builder.build().dgram)
    assert malformed == 0
    assert [(m.address, m.args) for m in messages] == [("/outer", (0,)), ("/inner", (1,)), ("/inner", (2,))]
    assert messages[0].timetag == 1


def test_bad_bundle_elements_are_counted_and_the_rest_kept():
    good = osc.encode_message("/ok", 1)
    bad = b"/bad\x00\x00\x00\x00,q\x00\x00"  # unknown type tag
    messages, malformed = osc.parse_packet(osc.encode_bundle([good, bad, good]))
    assert [m.address for m in messages] == ["/ok", "/ok"] and malformed == 1


def test_oversized_bundle_element_is_malformed():
    data = osc.encode_bundle([osc.encode_message("/ok", 1)])
    data = data[:16] + struct.pack(">i", 10_000) + data[20:]
    assert osc.parse_packet(data) == ([], 1)
    assert osc.parse_packet(osc.BUNDLE_TAG + b"\x00" * 8 + struct.pack(">i", -4)) == ([], 1)


def test_deeply_nested_bundles_are_refused():
    data = osc.encode_message("/deep", 1)
    for _ in range(20):
        data = osc.encode_bundle([data])
    messages, malformed = osc.parse_packet(data)
    assert messages == [] and malformed == 1


def test_truncation_at_every_offset_never_raises():
    packet = osc.encode_bundle([VMC_VECTOR, osc.encode_message("/VMC/Ext/T", 1.25)])
    full, _ = osc.parse_packet(packet)
    boundaries = {16, 16 + 4 + len(VMC_VECTOR)}  # an empty bundle, the first element complete
    for cut in range(len(packet)):
        messages, malformed = osc.parse_packet(packet[:cut])
        assert messages == full[:len(messages)]
        assert malformed == (0 if cut in boundaries else 1), cut


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_raise(data):
    messages, malformed = osc.parse_packet(data)
    assert malformed >= 0
    VmcDecoder().decode(data, 0)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200), st.integers(0, 67))
def test_random_damage_to_a_bundle_never_raises(noise, cut):
    packet = osc.encode_bundle([VMC_VECTOR[:cut] + noise, VMC_VECTOR])
    decoder = VmcDecoder()
    decoder.decode(packet, 0)
    assert decoder.malformed >= 0


# ----- frame conversion ---------------------------------------------------------------------
M = np.array([[-1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def quat_matrix(w, x, y, z):
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def test_unity_axes_map_to_blender_axes():
    assert unity_to_blender_position(0, 1, 0) == (0, 0, 1)      # up stays up: +Y -> +Z
    assert unity_to_blender_position(0, 0, 1) == (0, -1, 0)     # Unity forward -> Blender -Y (front)
    assert unity_to_blender_position(1, 0, 0) == (-1, 0, 0)     # Unity right -> Blender -X
    assert np.linalg.det(M) == pytest.approx(-1.0)              # a reflection: handedness flips


def test_quaternion_conversion_equals_conjugating_the_rotation_matrix():
    rng = random.Random(1)
    for _ in range(200):
        q = np.array([rng.gauss(0, 1) for _ in range(4)])
        ux, uy, uz, uw = q / np.linalg.norm(q)
        r_unity = quat_matrix(uw, ux, uy, uz)
        r_blender = quat_matrix(*unity_to_blender_quaternion(ux, uy, uz, uw))
        assert np.allclose(r_blender, M @ r_unity @ M.T, atol=1e-12)
        v = np.array([rng.uniform(-1, 1) for _ in range(3)])
        rotated_then_converted = unity_to_blender_position(*(r_unity @ v))
        converted_then_rotated = r_blender @ np.array(unity_to_blender_position(*v))
        assert np.allclose(rotated_then_converted, converted_then_rotated)


def test_unity_yaw_turns_the_same_way_seen_from_above():
    # Unity: +90 deg about +Y turns forward (+Z) to right (+X) -- clockwise seen from above
    s = math.sqrt(0.5)
    w, x, y, z = unity_to_blender_quaternion(0.0, s, 0.0, s)
    forward_b = quat_matrix(w, x, y, z) @ np.array([0.0, -1.0, 0.0])
    assert np.allclose(forward_b, [-1.0, 0.0, 0.0])  # Blender forward -Y turns to the body's right, -X


def test_vector_through_the_decoder():
    (sample,) = parse_vmc_packet(VMC_VECTOR, t_host_ns=42)
    assert sample.channel == "head" and sample.kind is Kind.POSE and sample.t_host_ns == 42
    assert sample.data == (0.0, 0.0, 1.5, 1.0, 0.0, 0.0, 0.0)


# ----- VMC semantics ------------------------------------------------------------------------
def bone(name, pos, quat_xyzw):
    return osc.encode_message("/VMC/Ext/Bone/Pos", name, *map(float, pos), *map(float, quat_xyzw))


def test_world_space_bones_chain_through_the_hierarchy():
    s = math.sqrt(0.5)
    packet = osc.encode_bundle([
        osc.encode_message("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0,
                           1.0, 1.0, 1.0, 0.0, 0.0, 0.0),  # v2.1: scale and offset appended
        bone("Hips", (0, 1, 0), (0, s, 0, s)),   # hips turned 90 deg about up
        bone("Spine", (0, 0, 0.5), (0, 0, 0, 1)),  # 0.5 m "forward" in hips space
        bone("Head", (0, 0.5, 0), (0, 0, 0, 1)),   # parent Neck/Chest missing: falls back to Spine
    ])
    decoder = VmcDecoder()
    samples = {s.channel: s for s in decoder.decode(packet, 0)}
    assert decoder.malformed == 0
    assert set(samples) == {"root:root", "spine", "bone:Spine", "head"}
    # hips forward is Unity +X after the turn: spine at Unity (0.5, 1, 0) -> Blender (-0.5, 0, 1)
    assert samples["bone:Spine"].data[:3] == pytest.approx((-0.5, 0.0, 1.0), abs=1e-6)
    assert samples["head"].data[:3] == pytest.approx((-0.5, 0.0, 1.5), abs=1e-6)
    local = {s.channel: s for s in VmcDecoder(bone_space="local").decode(packet, 0)}
    assert local["bone:Spine"].data[:3] == pytest.approx((0.0, -0.5, 0.0))


def test_mapping_exact_prefixed_wildcard_and_unmapped():
    decoder = VmcDecoder(mapping={"LHR-1": "hand.L", "tracker:LHR-2": "hand.R", "hmd:*": "head", "Hips": "spine"})
    pose = (0.0,) * 6 + (1.0,)
    packet = osc.encode_bundle([
        osc.encode_message("/VMC/Ext/Tra/Pos", "LHR-1", *pose),
        osc.encode_message("/VMC/Ext/Tra/Pos", "LHR-2", *pose),
        osc.encode_message("/VMC/Ext/Hmd/Pos", "HMD-9", *pose),
        osc.encode_message("/VMC/Ext/Con/Pos", "CTL-3", *pose),
        bone("Hips", (0, 1, 0), (0, 0, 0, 1)),
        osc.encode_message("/VMC/Ext/Blend/Val", "A", 0.5),
    ])
    samples = decoder.decode(packet, 0)
    assert [s.channel for s in samples] == ["hand.L", "hand.R", "head", "controller:CTL-3", "spine"]
    assert decoder.ignored == 1
    assert "controller:CTL-3" in decoder.seen_names


def test_set_mapping_racing_a_lookup_never_leaves_a_stale_cache(monkeypatch):
    # The reader thread is inside channel_for (matching a wildcard under the old mapping)
    # when the main thread calls set_mapping: simulated deterministically by switching the
    # mapping from inside the pattern match.
    from demoblend_addon.devices import vmc
    decoder = VmcDecoder(mapping={"tracker:*": "hand.L"})
    real_fnmatchcase = vmc.fnmatch.fnmatchcase
    switched = []

    def racing_fnmatchcase(name, pattern):
        if not switched:
            switched.append(True)
            decoder.set_mapping({"tracker:*": "hand.R"})
        return real_fnmatchcase(name, pattern)

    monkeypatch.setattr(vmc.fnmatch, "fnmatchcase", racing_fnmatchcase)
    assert decoder.channel_for("tracker:T1") == "hand.L"  # this one lookup used the old mapping
    monkeypatch.setattr(vmc.fnmatch, "fnmatchcase", real_fnmatchcase)
    assert decoder.channel_for("tracker:T1") == "hand.R"  # and nothing stale was cached
    assert dict(decoder.mapping) == {"tracker:*": "hand.R"}


def test_names_from_the_network_are_bounded():
    decoder = VmcDecoder()
    decoder.max_names = 8
    pose = (0.0,) * 6 + (1.0,)
    for i in range(50):
        packet = osc.encode_bundle([osc.encode_message("/VMC/Ext/Tra/Pos", f"T{i}", *pose),
                                    bone(f"Bone{i}", (0, 0, 0), (0, 0, 0, 1))])
        samples = decoder.decode(packet, 0)
        assert [s.channel for s in samples] == [f"tracker:T{i}"] + ([f"bone:Bone{i}"] if i < 8 else [])
    assert len(decoder.seen_names) == 8
    assert len(decoder._mapping_state.cache) == 8 and len(decoder._local) == 8
    # the first 4 packets filled seen_names (a tracker and a bone each); then every new name is
    # refused a listing (46 trackers, bones 4-7), and bones 8-49 are not chained at all
    assert decoder.names_refused == (50 - 4) + (8 - 4) + (50 - 8)
    # a name seen before is still mapped after the cache evicted it
    assert decoder.channel_for("tracker:T0") == "tracker:T0"


def test_per_sender_clocks_are_bounded():
    src = VMCSource(port=0)
    packet = osc.encode_bundle([osc.encode_message("/VMC/Ext/T", 1.0), VMC_VECTOR])
    for i in range(40):
        src._decode(packet, ("10.0.0.1", 1000 + i))
    assert len(src._clocks) == src.max_senders
    assert src.senders_evicted == 40 - src.max_senders
    assert ("10.0.0.1", 1039) in src._clocks and ("10.0.0.1", 1000) not in src._clocks


def test_bad_vmc_arguments_are_malformed():
    decoder = VmcDecoder()
    decoder.decode(osc.encode_message("/VMC/Ext/Bone/Pos", "Head", 1.0, 2.0), 0)
    decoder.decode(osc.encode_message("/VMC/Ext/Tra/Pos", 5, *(0.0,) * 7), 0)
    decoder.decode(osc.encode_message("/VMC/Ext/OK", "yes"), 0)
    assert decoder.malformed == 3


def test_tracking_lost_status_flags_samples_and_device_time_is_mapped():
    decoder = VmcDecoder(clock=DeviceClock())
    decoder.decode(osc.encode_message("/VMC/Ext/OK", 1, 3, 1, 0), 0)
    assert decoder.status == {"loaded": 1, "calibration_state": 3, "calibration_mode": 1, "tracking": 0}
    packet = osc.encode_bundle([osc.encode_message("/VMC/Ext/T", 10.0), VMC_VECTOR])
    (first,) = decoder.decode(packet, 5_000_000_000)
    assert first.flags & FLAG_UNTRACKED and first.t_device == 10.0
    late = osc.encode_bundle([osc.encode_message("/VMC/Ext/T", 10.5), VMC_VECTOR])
    (second,) = decoder.decode(late, 5_530_000_000)  # arrived 30 ms late
    assert second.t_host_ns == 5_500_000_000


# ----- real UDP -----------------------------------------------------------------------------
@pytest.fixture
def vmc_source():
    src = VMCSource(port=0)
    src.backoff_initial_s = 0.05
    src.open()
    src.start()
    yield src
    src.close()


def sender() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    return sock


def test_defaults():
    src = VMCSource()
    assert (src.address, src.port) == (DEFAULT_ADDRESS, DEFAULT_PORT) == ("127.0.0.1", 39539)


def test_receives_over_loopback_udp(vmc_source, wait_until):
    assert wait_until(lambda: vmc_source.bound_port is not None)
    assert vmc_source._socket.getsockname()[0] == "127.0.0.1"
    port = vmc_source.bound_port
    with sender() as sock:
        sock.sendto(VMC_VECTOR, ("127.0.0.1", port))
        sock.sendto(b"\xffjunk", ("127.0.0.1", port))
        sock.sendto(osc.encode_bundle([bone("LeftHand", (0.1, 0, 0), (0, 0, 0, 1)),
                                       osc.encode_message("/VMC/Ext/T", 3.0)]), ("127.0.0.1", port))
        assert wait_until(lambda: vmc_source.stats.received == 2)
    samples = vmc_source.drain()
    assert [s.channel for s in samples] == ["head", "hand.L"]
    assert vmc_source.stats.malformed == 1 and vmc_source.stats.packets == 3
    assert vmc_source.state == SourceState.STREAMING or vmc_source.state == SourceState.STALE
    assert wait_until(lambda: vmc_source.state == SourceState.STALE)


def test_waiting_for_a_sender_says_where_it_listens(vmc_source, wait_until):
    assert wait_until(lambda: vmc_source.state == SourceState.STALE)
    assert vmc_source.state_reason == f"listening on 127.0.0.1:{vmc_source.bound_port}, no data yet"


def test_python_osc_client_as_independent_sender(vmc_source, wait_until):
    assert wait_until(lambda: vmc_source.bound_port is not None)
    client = udp_client.SimpleUDPClient("127.0.0.1", vmc_source.bound_port)
    try:
        for i in range(20):
            client.send_message("/VMC/Ext/Tra/Pos", ["LHR-7", 0.0, 1.0, 2.0, 0.0, 0.0, 0.0, 1.0])
        client.send(OscBundle(py_bundle(py_message("/VMC/Ext/Hmd/Pos", "HMD", 0.0, 1.6, 0.0, 0.0, 0.0, 0.0, 1.0),
                              py_message("/VMC/Ext/T", 1.0))))
        assert wait_until(lambda: vmc_source.stats.received == 21)
    finally:
        client._sock.close()
    samples = vmc_source.drain(newest_only=True)
    by_channel = {s.channel: s for s in samples}
    assert by_channel["tracker:LHR-7"].data == (0.0, -2.0, 1.0, 1.0, 0.0, 0.0, 0.0)
    assert by_channel["hmd:HMD"].data[:3] == pytest.approx((0.0, 0.0, 1.6))
    assert vmc_source.stats.coalesced == 19


def test_port_in_use_is_an_error_with_the_address_then_recovers(wait_until):
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", 0))
    port = blocker.getsockname()[1]
    src = VMCSource(port=port)
    src.backoff_initial_s = src.backoff_max_s = 0.05
    try:
        with src:
            assert wait_until(lambda: src.state == SourceState.ERROR)
            assert f"127.0.0.1:{port}" in src.state_reason
            blocker.close()
            assert wait_until(lambda: src.state == SourceState.STALE and src._socket is not None)
    finally:
        blocker.close()
    assert src.stats.connect_failures >= 1


def test_set_mapping_applies_to_new_samples(vmc_source, wait_until):
    assert wait_until(lambda: vmc_source.bound_port is not None)
    vmc_source.set_mapping({"Head": "spine"})
    with sender() as sock:
        sock.sendto(VMC_VECTOR, ("127.0.0.1", vmc_source.bound_port))
        assert wait_until(lambda: vmc_source.stats.received == 1)
    assert vmc_source.drain()[0].channel == "spine"
    assert vmc_source.settings()["mapping"] == {"Head": "spine"}


# ----- untrusted values: hostile datagrams from another socket -------------------------------
NAN, INF = float("nan"), float("inf")


def tracker(serial, pos, quat_xyzw=(0.0, 0.0, 0.0, 1.0)):
    return osc.encode_message("/VMC/Ext/Tra/Pos", serial, *map(float, pos), *map(float, quat_xyzw))


def test_a_non_finite_device_time_never_stops_the_source(vmc_source, wait_until):
    assert wait_until(lambda: vmc_source.bound_port is not None)
    address = ("127.0.0.1", vmc_source.bound_port)
    with sender() as sock:
        for t in (NAN, INF, -INF, 1e38, 12.0):
            sock.sendto(osc.encode_bundle([osc.encode_message("/VMC/Ext/T", t), tracker("LHR-1", (0, 1, 0))]),
                        address)
        assert wait_until(lambda: vmc_source.stats.received == 5)
    assert vmc_source.running and vmc_source.state in (SourceState.STREAMING, SourceState.STALE)
    assert vmc_source.last_error is None and vmc_source.stats.reader_failures == 0
    samples = vmc_source.drain()
    assert [s.t_device for s in samples] == [None, None, None, None, 12.0]  # bad times dropped, poses kept
    assert vmc_source.stats.malformed == 4


def test_nan_zero_and_absurd_poses_are_flagged_untracked_and_counted(vmc_source, wait_until):
    assert wait_until(lambda: vmc_source.bound_port is not None)
    address = ("127.0.0.1", vmc_source.bound_port)
    hostile = [tracker("LHR-1", (NAN, 1, 0)), tracker("LHR-1", (0, 1, 0), (0, 0, 0, 0)),
               tracker("LHR-1", (0, 1, 0), (NAN, 0, 0, 1)), tracker("LHR-1", (2e4, 1, 0)),
               tracker("LHR-1", (0, 1, 0), (0, 0, 0, 3.0)), tracker("LHR-1", (0, 3.4e38, 0))]
    with sender() as sock:
        sock.sendto(tracker("LHR-1", (0, 1, 0)), address)
        for packet in hostile:
            sock.sendto(packet, address)
        sock.sendto(tracker("LHR-2", (0, 0, 0), (0, 0, 0, 0)), address)  # never a good value: dropped
        sock.sendto(tracker("LHR-1", (0, 2, 0)), address)
        assert wait_until(lambda: vmc_source.stats.rejected_values == 7 and vmc_source.stats.received == 8)
    samples = [s for s in vmc_source.drain() if not s.flags & FLAG_STALE]
    good = (0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0)
    assert [(s.channel, s.data, s.flags) for s in samples] == (
        [("tracker:LHR-1", good, 0)] + [("tracker:LHR-1", good, FLAG_UNTRACKED)] * 6
        + [("tracker:LHR-1", (0.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0), 0)])
    assert all(math.isfinite(v) for s in samples for v in s.data)
    assert vmc_source.flagged_channels["tracker:LHR-1"].rejected == 6
    assert "quaternion norm 0" in vmc_source.flagged_channels["tracker:LHR-2"].reason
    assert vmc_source.running and vmc_source.last_error is None


def test_a_nan_bone_never_poisons_the_bones_chained_below_it():
    decoder = VmcDecoder(bone_space="world")
    decoder.decode(osc.encode_bundle([bone("Hips", (0, 1, 0), (0, 0, 0, 1)),
                                      bone("Spine", (0, 0.1, 0), (0, 0, 0, 1))]), 0)
    samples = decoder.decode(osc.encode_bundle([bone("Hips", (NAN, 1, 0), (0, 0, 0, 1)),
                                                bone("Spine", (0, 0.2, 0), (0, 0, 0, 1))]), 1)
    by_channel = {s.channel: s for s in samples}
    assert by_channel["bone:Spine"].data[:3] == pytest.approx((0.0, 0.0, 1.2))  # chained on the last good hips
    assert math.isnan(by_channel["spine"].data[0])  # the hips as sent: the source refuses and flags it
    assert decoder.poses_refused == 1
    zero_root = decoder.decode(osc.encode_message("/VMC/Ext/Root/Pos", "root", *(0.0,) * 7), 2)
    assert decoder.poses_refused == 2 and len(zero_root) == 1  # passed on as sent: the source refuses it
    (spine,) = [s for s in decoder.decode(bone("Spine", (0, 0.2, 0), (0, 0, 0, 1)), 3) if s.channel == "bone:Spine"]
    assert spine.data[:3] == pytest.approx((0.0, 0.0, 1.2))  # the zero root was not stored


def test_ok_bundled_with_the_poses_applies_to_them_in_the_same_bundle():
    decoder = VmcDecoder()
    lost = decoder.decode(osc.encode_bundle([VMC_VECTOR, osc.encode_message("/VMC/Ext/OK", 1, 3, 1, 0)]), 0)
    assert [s.flags & FLAG_UNTRACKED for s in lost] == [FLAG_UNTRACKED]  # not one packet late
    found = decoder.decode(osc.encode_bundle([VMC_VECTOR, osc.encode_message("/VMC/Ext/OK", 1, 3, 1, 1)]), 1)
    assert [s.flags & FLAG_UNTRACKED for s in found] == [0]
    still = decoder.decode(VMC_VECTOR, 2)  # the status holds until the sender changes it
    assert [s.flags for s in still] == [0]


def test_one_silent_tracker_among_live_ones_is_held_and_flagged(vmc_source, wait_until):
    assert wait_until(lambda: vmc_source.bound_port is not None)
    address = ("127.0.0.1", vmc_source.bound_port)
    with sender() as sock:
        for _ in range(10):
            sock.sendto(osc.encode_bundle([tracker("A", (0, 1, 0)), tracker("B", (1, 1, 0))]), address)
            time.sleep(0.01)
        deadline = time.monotonic() + 5.0
        while "tracker:B" not in vmc_source.stale_channels and time.monotonic() < deadline:
            sock.sendto(tracker("A", (0, 1, 0)), address)  # B went silent (battery, occlusion)
            time.sleep(0.01)
        assert "tracker:B" in vmc_source.stale_channels
        assert vmc_source.state == SourceState.STREAMING
        held = [s for s in vmc_source.drain() if s.flags & FLAG_STALE and s.channel == "tracker:B"]
        assert len(held) == 1 and held[0].data == (-1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0)
        sock.sendto(osc.encode_bundle([tracker("A", (0, 1, 0)), tracker("B", (1, 1, 0))]), address)
        assert wait_until(lambda: "tracker:B" not in vmc_source.stale_channels)
