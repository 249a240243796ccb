"""VRPN tracker client over TCP (port 3883): Vicon Tracker, OptiTrack Motive, ART, Polhemus.

Wire protocol (vrpn ``vrpn_Connection.C``, ``vrpn_Tracker.C``), all big-endian:

* Both ends first send a 24-byte cookie, ``b"vrpn: ver. 07.38  0"`` NUL-padded; only the
  major version (``07``) has to match.
* Then messages: a header of 6 u32 words ``length sec usec sender type seq`` where
  ``length = 24 + payload length``, followed by the payload padded with NULs to a multiple of 8.
  The 6th word is formally alignment padding; servers put a per-connection message sequence
  number there (vrpn-rs documents this). When it is non-zero it is kept as ``Sample.seq`` and
  gaps are counted across all messages of the connection (over TCP there should be none).
* System messages use negative type ids: -1 describes a sender (the message's ``sender``
  field is the id being named; payload ``u32 name length`` + NUL-terminated name), -2
  describes a type the same way, -5 announces a disconnect. Ids are each side's own choice,
  so names are mapped to ids per connection.
* ``vrpn_Tracker Pos_Quat`` payload: ``i32 sensor, i32 pad, 3 x f64 position,
  4 x f64 quaternion x, y, z, w``.

The header's ``sec``/``usec`` is the server's clock; :class:`~.source.DeviceClock` maps it to
host time (windowed minimum of host - device time). Axes: Vicon Tracker streams Z up
(``up_axis="z"``, no change); Motive defaults to Y up (``up_axis="y"``): Blender
``(x, y, z) = (x, -z, y)``, a +90 degree rotation about X, applied to the quaternion's vector
part the same way (both frames are right-handed, so no reflection).
"""

from __future__ import annotations

import logging
import re
import socket
import struct
import time
from dataclasses import dataclass
from typing import Any, Mapping

from .device_clock import DeviceClock, SequenceCounter
from .sample import Kind, Sample
from .source import FatalSourceError, ThreadedSource, TransportLost

log = logging.getLogger(__name__)

DEFAULT_PORT = 3883
COOKIE_SIZE = 24
COOKIE = b"vrpn: ver. 07.38  0".ljust(COOKIE_SIZE, b"\x00")
MAJOR_VERSION = 7
HEADER = struct.Struct(">6I")
HEADER_SIZE = HEADER.size  # 24
POS_QUAT = struct.Struct(">ii3d4d")  # 64 bytes
SENDER_DESCRIPTION = -1
TYPE_DESCRIPTION = -2
DISCONNECT_MESSAGE = -5
POS_QUAT_TYPE_NAME = "vrpn_Tracker Pos_Quat"
MAX_MESSAGE = 1 << 20  # anything longer is a framing error, not a real message
#: a sender or type name longer than this is refused (vrpn's own names are < 100 bytes):
#: a hostile server must not make us keep megabytes per description
MAX_NAME_LENGTH = 255
#: senders and types remembered per connection (a real server describes ~20 of each)
MAX_DESCRIPTIONS = 256

_COOKIE_RE = re.compile(rb"^vrpn: ver\. (\d\d)\.(\d\d)")


class VrpnProtocolError(ValueError):
    pass


@dataclass(frozen=True, slots=True)
class VrpnMessage:
    sender: int
    type: int        # signed: system types are negative
    sec: int
    usec: int
    seq: int
    payload: bytes   # unpadded

    @property
    def time_s(self) -> float:
        return self.sec + self.usec * 1e-6


def _signed(value: int) -> int:
    return value - (1 << 32) if value & 0x80000000 else value


def _padded(length: int) -> int:
    return (length + 7) & ~7


def parse_cookie(data: bytes) -> tuple[int, int]:
    """(major, minor) of a 24-byte cookie; raises :class:`VrpnProtocolError` if it is not one."""
    match = _COOKIE_RE.match(bytes(data[:COOKIE_SIZE]))
    if len(data) < COOKIE_SIZE or match is None:
        raise VrpnProtocolError(f"not a VRPN cookie: {bytes(data[:COOKIE_SIZE])!r}")
    return int(match.group(1)), int(match.group(2))


def encode_message(sender: int, type_id: int, payload: bytes, sec: int = 0, usec: int = 0, seq: int = 0) -> bytes:
    """One VRPN message (header + payload padded to 8 bytes)."""
    header = HEADER.pack(HEADER_SIZE + len(payload), sec, usec, sender & 0xFFFFFFFF, type_id & 0xFFFFFFFF,
                         seq & 0xFFFFFFFF)
    return header + payload + b"\x00" * (_padded(len(payload)) - len(payload))


def encode_description(which: int, kind: int, name: str, sec: int = 0, usec: int = 0) -> bytes:
    """A sender (kind=-1) or type (kind=-2) description naming id ``which``."""
    raw = name.encode("ascii") + b"\x00"
    return encode_message(which, kind, struct.pack(">I", len(raw)) + raw, sec, usec)


def encode_pos_quat(sensor: int, position: tuple, quaternion_xyzw: tuple) -> bytes:
    return POS_QUAT.pack(sensor, 0, *position, *quaternion_xyzw)


def decode_description(payload: bytes) -> str:
    if len(payload) < 4:
        raise VrpnProtocolError("description shorter than its length field")
    (length,) = struct.unpack_from(">I", payload)
    name = payload[4:4 + length]
    if len(name) != length:
        raise VrpnProtocolError("description name runs past the payload")
    return name.split(b"\x00", 1)[0].decode("latin-1")


class VrpnStreamParser:
    """Frames a TCP byte stream into :class:`VrpnMessage` objects; never raises on bad bytes.

    ``feed(data)`` returns the messages completed by ``data``. A header whose length is
    impossible makes the stream unframeable: ``desynced`` becomes True (the connection must
    be reset) and the event is counted in ``malformed``."""

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.malformed = 0
        self.desynced = False

    def feed(self, data: bytes) -> list[VrpnMessage]:
        if self.desynced:
            return []
        buffer = self._buffer
        buffer += data
        out: list[VrpnMessage] = []
        pos = 0
        size = len(buffer)
        unpack = HEADER.unpack_from
        while size - pos >= HEADER_SIZE:
            length, sec, usec, sender, type_id, seq = unpack(buffer, pos)
            if length < HEADER_SIZE or length > MAX_MESSAGE:
                self.malformed += 1
                self.desynced = True
                buffer.clear()
                return out
            payload_len = length - HEADER_SIZE
            total = HEADER_SIZE + _padded(payload_len)
            if size - pos < total:
                break
            start = pos + HEADER_SIZE
            out.append(VrpnMessage(_signed(sender), _signed(type_id), sec, usec, seq,
                                   bytes(buffer[start:start + payload_len])))
            pos += total
        del buffer[:pos]
        return out


class VrpnTrackerDecoder:
    """Per-connection state: the server's sender/type ids by name, and Pos_Quat decoding."""

    def __init__(self, tracker: str, source: str, sensor_map: Mapping[int, str] | None = None,
                 up_axis: str = "z", clock: DeviceClock | None = None) -> None:
        if up_axis not in ("z", "y"):
            raise ValueError(f"up_axis must be 'z' or 'y', not {up_axis!r}")
        self.tracker = tracker
        self.source = source
        self.sensor_map = {int(k): v for k, v in (sensor_map or {}).items()}
        self.up_axis = up_axis
        self.clock = clock
        self.senders: dict[int, str] = {}
        self.types: dict[int, str] = {}
        self.malformed = 0
        #: descriptions not kept: a name over MAX_NAME_LENGTH, or a table already full
        self.descriptions_refused = 0
        #: Pos_Quat messages of our tracker decoded on this connection
        self.tracker_messages = 0
        self.disconnect_requested = False
        self._tracker_id: int | None = None
        self._pos_quat_id: int | None = None
        self._sequence = SequenceCounter(1 << 32)
        self.gaps = 0

    def reset(self) -> None:
        self.senders.clear()
        self.types.clear()
        self._tracker_id = self._pos_quat_id = None
        self.tracker_messages = 0
        self._sequence.reset()
        self.disconnect_requested = False
        if self.clock is not None:
            self.clock.reset()

    def channel_for(self, sensor: int) -> str:
        return self.sensor_map.get(sensor) or f"sensor{sensor}"

    def decode(self, messages: list[VrpnMessage], t_host_ns: int) -> list[Sample]:
        out: list[Sample] = []
        for message in messages:
            if message.seq:
                self.gaps += self._sequence.update(message.seq)
            type_id = message.type
            if type_id == SENDER_DESCRIPTION or type_id == TYPE_DESCRIPTION:
                if len(message.payload) > 4 + MAX_NAME_LENGTH + 1:
                    self.descriptions_refused += 1
                    continue
                try:
                    name = decode_description(message.payload)
                except VrpnProtocolError:
                    self.malformed += 1
                    continue
                # the two names we use are always taken, even when a table is full
                if type_id == SENDER_DESCRIPTION:
                    if name == self.tracker:
                        self._tracker_id = message.sender
                elif name == POS_QUAT_TYPE_NAME:
                    self._pos_quat_id = message.sender
                table = self.senders if type_id == SENDER_DESCRIPTION else self.types
                if message.sender not in table and len(table) >= MAX_DESCRIPTIONS:
                    self.descriptions_refused += 1
                    continue
                table[message.sender] = name
                continue
            if type_id == DISCONNECT_MESSAGE:
                self.disconnect_requested = True
                continue
            if type_id != self._pos_quat_id or message.sender != self._tracker_id:
                continue
            if len(message.payload) < POS_QUAT.size:
                self.malformed += 1
                continue
            sensor, _, px, py, pz, qx, qy, qz, qw = POS_QUAT.unpack_from(message.payload)
            self.tracker_messages += 1
            if self.up_axis == "y":
                px, py, pz = px, -pz, py
                qx, qy, qz = qx, -qz, qy
            t_device = message.time_s
            stamp = self.clock.to_host_ns(t_device, t_host_ns) if self.clock is not None else t_host_ns
            out.append(Sample(self.source, self.channel_for(sensor), stamp, t_device, message.seq or None, Kind.POSE,
                              (px, py, pz, qw, qx, qy, qz)))
        return out


def parse_vrpn_bytes(data: bytes, tracker: str = "Tracker0", t_host_ns: int = 0) -> list[Sample]:
    """Stateless convenience: samples of a byte stream that includes its own descriptions."""
    parser = VrpnStreamParser()
    decoder = VrpnTrackerDecoder(tracker, f"vrpn:{tracker}")
    return decoder.decode(parser.feed(data), t_host_ns)


def parse_device_name(spec: str) -> tuple[str, str, int]:
    """``"Tracker0@host[:port]"`` -> (tracker, host, port); raises ValueError if malformed."""
    tracker, at, hostport = spec.strip().partition("@")
    if "://" in hostport:
        raise ValueError(f"VRPN device {spec!r}: give host[:port] without a scheme")
    if not tracker or not at or not hostport:
        raise ValueError(f"VRPN device must be named like 'Tracker0@localhost[:3883]', not {spec!r}")
    if hostport.startswith("["):  # [ipv6]:port
        host, _, rest = hostport[1:].partition("]")
        port_text = rest[1:] if rest.startswith(":") else ""
    elif hostport.count(":") == 1:
        host, _, port_text = hostport.partition(":")
    else:
        host, port_text = hostport, ""
    try:
        port = int(port_text) if port_text else DEFAULT_PORT
    except ValueError:
        raise ValueError(f"VRPN device {spec!r}: port {port_text!r} is not a number") from None
    if not 0 < port < 65536 or not host:
        raise ValueError(f"VRPN device {spec!r}: bad host or port")
    return tracker, host, port


class TrackerNotServed(Exception):
    """The server described itself but sent nothing for our tracker name (not a wire error:
    VRPN just stays silent for a name it does not have). ``described`` lists the sender
    names the server did describe, for the user to pick the right one."""

    def __init__(self, tracker: str, described: list[str], silent_s: float) -> None:
        self.tracker = tracker
        self.described = described
        self.silent_s = silent_s
        names = ", ".join(repr(n) for n in described) or "none"
        super().__init__(f"no data for tracker {tracker!r} after {silent_s:.0f} s: the name may be wrong; "
                         f"the server describes {names}")


class VRPNSource(ThreadedSource):
    """A VRPN tracker (``Tracker0@host[:port]``) read over TCP in its own thread.

    Beyond the base class: a connection whose tracker data stops for ``stale_reconnect_s``
    after it had streamed is dropped and re-opened (a server that hangs keeps the socket
    open); a tracker name that gets no data for ``not_served_after_s`` after connecting is
    reported once per connection as a :class:`TrackerNotServed` failure (``pop_failures()``,
    ``last_error``, phase ``"not_served"``) naming the senders the server described, and
    the state reason says so -- the connection stays open in case the tracker appears."""

    source_type = "vrpn"
    expected_period_s = 1 / 50
    read_timeout_s = 0.05
    connect_timeout_s = 2.0
    stale_reconnect_s = 3.0
    not_served_after_s = 3.0

    def __init__(self, device: str, *, sensor_map: Mapping[int, str] | None = None, up_axis: str = "z",
                 name: str | None = None, use_device_clock: bool = True) -> None:
        self.tracker, self.host, self.port = parse_device_name(device)
        super().__init__(name or f"vrpn:{self.tracker}@{self.host}")
        self.device = device
        self.decoder = VrpnTrackerDecoder(self.tracker, self.name, sensor_map, up_axis,
                                          DeviceClock() if use_device_clock else None)
        self.server_version: tuple[int, int] | None = None
        self._socket: socket.socket | None = None
        self._parser = VrpnStreamParser()
        self._connected_at = 0.0
        self._last_tracker_data: float | None = None
        self._not_served_reported = False

    def settings(self) -> dict[str, Any]:
        return {"device": self.device, "sensor_map": {str(k): v for k, v in self.decoder.sensor_map.items()},
                "up_axis": self.decoder.up_axis, "use_device_clock": self.decoder.clock is not None}

    def _connect(self) -> None:
        sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout_s)
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            sock.sendall(COOKIE)
            cookie = _recv_exactly(sock, COOKIE_SIZE, self.connect_timeout_s)
            try:
                major, minor = parse_cookie(cookie)
            except VrpnProtocolError as exc:
                raise FatalSourceError(f"{self.device}: the server did not answer with a VRPN cookie "
                                       f"({cookie[:24]!r})") from exc
            if major != MAJOR_VERSION:
                raise FatalSourceError(f"{self.device}: server speaks VRPN {major:02d}.{minor:02d}, "
                                       f"this client {MAJOR_VERSION:02d}.x (major versions must match)")
            self.server_version = (major, minor)
            # describe ourselves as a real client does (our ids: sender 0, type 0)
            sock.sendall(encode_description(0, SENDER_DESCRIPTION, self.tracker)
                         + encode_description(0, TYPE_DESCRIPTION, POS_QUAT_TYPE_NAME))
        except BaseException:
            sock.close()
            raise
        self._socket = sock
        self._parser = VrpnStreamParser()
        self.decoder.reset()
        self._connected_at = time.monotonic()
        self._last_tracker_data = None
        self._not_served_reported = False
        log.info("%s: connected to %s:%d (VRPN %02d.%02d)", self.name, self.host, self.port, major, minor)

    def _read(self, timeout_s: float) -> list[Sample]:
        sock = self._socket
        if sock is None:
            raise TransportLost(f"{self.device}: not connected")
        sock.settimeout(timeout_s)
        try:
            data = sock.recv(1 << 16)
        except socket.timeout:
            self._check_silence()
            return []
        if not data:
            raise TransportLost(f"{self.device}: server closed the connection")
        t_host_ns = time.monotonic_ns()
        messages = self._parser.feed(data)
        self.stats.packets += len(messages)
        decoder = self.decoder
        before_malformed, before_gaps = decoder.malformed, decoder.gaps
        samples = decoder.decode(messages, t_host_ns)
        self.stats.malformed += decoder.malformed - before_malformed + self._take_framing_errors()
        self.stats.gaps += decoder.gaps - before_gaps
        if self._parser.desynced:
            raise TransportLost(f"{self.device}: unframeable data from the server")
        if decoder.disconnect_requested:
            self._publish(samples)
            raise TransportLost(f"{self.device}: server sent a disconnect message")
        if decoder.tracker_messages:
            decoder.tracker_messages = 0
            self._last_tracker_data = time.monotonic()
        self._check_silence()
        return samples

    def _check_silence(self) -> None:
        """Reconnect a stream STALE for too long; report a tracker name never served."""
        now = time.monotonic()
        last = self._last_tracker_data
        if last is not None:
            if now - last > self.stale_reconnect_s:
                raise TransportLost(f"{self.device}: no tracker data for {now - last:.1f} s after streaming "
                                    "(server hung?); reconnecting")
            return
        if not self._not_served_reported and now - self._connected_at > self.not_served_after_s:
            self._not_served_reported = True
            problem = TrackerNotServed(self.tracker, sorted(self.decoder.senders.values())[:32],
                                       now - self._connected_at)
            self._set_state(self.state, str(problem))  # before the failure is visible: one consistent view
            if self._note_failure("not_served", problem, retrying=True):
                log.warning("%s: %s", self.name, problem)

    def _take_framing_errors(self) -> int:
        count, self._parser.malformed = self._parser.malformed, 0
        return count

    def _disconnect(self) -> None:
        sock, self._socket = self._socket, None
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()


def _recv_exactly(sock: socket.socket, size: int, timeout_s: float) -> bytes:
    deadline = time.monotonic() + timeout_s
    chunks = bytearray()
    while len(chunks) < size:
        remaining = deadline - time.monotonic()
        if remaining <= 0:
            raise TransportLost(f"timed out waiting for {size} bytes")
        sock.settimeout(remaining)
        chunk = sock.recv(size - len(chunks))
        if not chunk:
            raise TransportLost("connection closed during the handshake")
        chunks += chunk
    return bytes(chunks)
