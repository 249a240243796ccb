"""MDV1, the serial format of a DIY IMU vest (and DIY flex gloves): parse and encode.

Wire format (devices.md §3). Each frame is COBS-encoded and ends with 0x00; the decoded
frame is a little-endian body followed by its CRC-16/CCITT-FALSE (poly 0x1021, init
0xFFFF) over the body, stored little-endian.

    common       ver u8 (=1) | type u8
    type 1 imu   seq u16 | t_dev_us u32 | mask u8 | per set bit of mask, lowest first:
                 {id u8 | q int16 x4, Q14, w x y z | status u8}
    type 2 glove hand u8 (0 left, 1 right) | seq u16 | t_dev_us u32 | 1..10 x u16 ADC
    type 3 event seq u16 | t_dev_us u32 | code u8 | value u16
                 (code 1: value = the vest's button state bits)

The imu quaternion rotates sensor coordinates into the vest's world frame, which the
firmware must give as Blender's: right-handed, Z up (an ENU game-rotation vector is). Bit
7 of `status` means the sensor failed (the sample is flagged untracked); bits 0-1 are
the sensor's own accuracy estimate, 0..3. `mask` bit i is set when the bundle carries
sensor slot i; the record's `id` names the sensor (normally id == i).

The glove layout puts the hand byte before `seq`. devices.md's "single-sensor example"
(`01 02 01 4D00 40E20100 0040...`) has type 2 and reads, in this layout, as the right
glove, seq 77, t_dev 123456 us, ADC values (16384, 0, 0, 0); it round-trips byte-exactly.

Calibration hooks (`HeadingCalibration`): a heading reset (a yaw about world Z that
re-faces the performer forward, from the spine sensor) and a per-sensor yaw drift rate,
the residual gyro z-bias that a 6-axis fusion cannot observe, applied as
q' = Rz(offset - drift * (t - t_ref)) * q before a sample leaves the parser.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
from dataclasses import dataclass, field
from typing import Iterable, Mapping

from ._quat import quat_multiply
from .device_clock import sequence_gap
from .framing import DEFAULT_MAX_FRAME, CobsFrameSplitter, FramingError, cobs_decode, crc16, encode_frame
from .glove import normalised_fingers
from .sample import FLAG_UNTRACKED, Kind, Sample

log = logging.getLogger(__name__)

VERSION = 1
TYPE_IMU_BUNDLE = 1
TYPE_GLOVE = 2
TYPE_EVENT = 3

EVENT_BUTTON_STATE = 1

STATUS_SENSOR_FAULT = 0x80
STATUS_ACCURACY_MASK = 0x03

Q14 = 16384.0
MAX_GLOVE_VALUES = 10
MAX_SENSORS = 8

_HEADER = struct.Struct("<BBHIB")        # ver, type, seq, t_dev_us, mask
_SENSOR = struct.Struct("<BhhhhB")       # id, w, x, y, z, status
_GLOVE_HEADER = struct.Struct("<BBBHI")  # ver, type, hand, seq, t_dev_us
_EVENT = struct.Struct("<BBHIBH")        # ver, type, seq, t_dev_us, code, value
_CRC = struct.Struct("<H")

DEFAULT_BODY_PARTS: Mapping[int, str] = {
    0: "spine",
    1: "head",
    2: "upper_arm.L",
    3: "upper_arm.R",
    4: "forearm.L",
    5: "forearm.R",
    6: "hand.L",
    7: "hand.R",
}


class Mdv1Error(ValueError):
    """A frame that is not valid MDV1; the message names the byte offset in the frame."""


class Mdv1CrcError(Mdv1Error):
    """The frame's CRC does not match its body (line noise, lost bytes)."""


@dataclass(frozen=True, slots=True)
class SensorReading:
    sensor_id: int
    quaternion: tuple[float, float, float, float]  # w, x, y, z (as sent: Q14 steps, not renormalised)
    status: int = 0


@dataclass(frozen=True, slots=True)
class ImuBundle:
    seq: int
    t_dev_us: int
    sensors: tuple[SensorReading, ...]


@dataclass(frozen=True, slots=True)
class GloveFrame:
    hand: int  # 0 left, 1 right
    seq: int
    t_dev_us: int
    values: tuple[int, ...]


@dataclass(frozen=True, slots=True)
class EventFrame:
    seq: int
    t_dev_us: int
    code: int
    value: int


Frame = ImuBundle | GloveFrame | EventFrame


# ---------------------------------------------------------------------------------------
# Quaternion helpers (w, x, y, z): `quat_multiply` lives in `_quat` (shared with vmc) and
# stays importable from here.

def quat_normalize(q):
    norm = math.sqrt(sum(c * c for c in q))
    if norm < 1e-9:
        raise Mdv1Error("zero-length quaternion")
    return tuple(c / norm for c in q)


def yaw_quaternion(yaw_rad: float):
    """Rotation by `yaw_rad` about world Z."""
    half = 0.5 * yaw_rad
    return (math.cos(half), 0.0, 0.0, math.sin(half))


def heading_of(q) -> float:
    """Yaw (radians, about world Z) of the rotation's forward (+X of the sensor) projected
    on the ground plane; stable as long as the sensor's X axis is not vertical."""
    w, x, y, z = q
    # First column of the rotation matrix: where the sensor's X axis points in the world.
    fx = 1.0 - 2.0 * (y * y + z * z)
    fy = 2.0 * (x * y + w * z)
    return math.atan2(fy, fx)


# ---------------------------------------------------------------------------------------
# Encoding and decoding of frame bodies.

def _q14(value: float, sensor_id: int) -> int:
    raw = int(round(value * Q14))
    if not -32768 <= raw <= 32767:
        raise Mdv1Error(f"quaternion component {value} of sensor {sensor_id} does not fit Q14")
    return raw


def encode_body(frame: Frame) -> bytes:
    """The body of `frame` without CRC."""
    if isinstance(frame, ImuBundle):
        mask = 0
        records = bytearray()
        for reading in sorted(frame.sensors, key=lambda r: r.sensor_id):
            if not 0 <= reading.sensor_id < MAX_SENSORS:
                raise Mdv1Error(f"sensor id {reading.sensor_id} is outside 0..{MAX_SENSORS - 1}")
            if mask & (1 << reading.sensor_id):
                raise Mdv1Error(f"sensor id {reading.sensor_id} appears twice in one bundle")
            mask |= 1 << reading.sensor_id
            w, x, y, z = (_q14(c, reading.sensor_id) for c in reading.quaternion)
            records += _SENSOR.pack(reading.sensor_id, w, x, y, z, reading.status & 0xFF)
        return _HEADER.pack(VERSION, TYPE_IMU_BUNDLE, frame.seq & 0xFFFF, frame.t_dev_us & 0xFFFFFFFF, mask) + records
    if isinstance(frame, GloveFrame):
        if not 1 <= len(frame.values) <= MAX_GLOVE_VALUES:
            raise Mdv1Error(f"a glove frame carries 1..{MAX_GLOVE_VALUES} values, not {len(frame.values)}")
        return _GLOVE_HEADER.pack(VERSION, TYPE_GLOVE, frame.hand, frame.seq & 0xFFFF, frame.t_dev_us & 0xFFFFFFFF) + struct.pack(
            f"<{len(frame.values)}H", *frame.values)
    if isinstance(frame, EventFrame):
        return _EVENT.pack(VERSION, TYPE_EVENT, frame.seq & 0xFFFF, frame.t_dev_us & 0xFFFFFFFF, frame.code, frame.value)
    raise TypeError(f"not an MDV1 frame: {frame!r}")


def encode_with_crc(frame: Frame) -> bytes:
    """Body plus its little-endian CRC: the decoded content of one COBS frame."""
    body = encode_body(frame)
    return body + _CRC.pack(crc16(body))


def encode(frame: Frame) -> bytes:
    """The wire bytes of `frame`: COBS(body + CRC) + 0x00."""
    return encode_frame(encode_with_crc(frame))


def check_crc(decoded: bytes) -> bytes:
    """Verify the trailing CRC of a COBS-decoded frame and return the body."""
    if len(decoded) < 4:
        raise Mdv1Error(f"frame of {len(decoded)} bytes is shorter than a header and CRC")
    body, (sent,) = decoded[:-2], _CRC.unpack_from(decoded, len(decoded) - 2)
    computed = crc16(body)
    if computed != sent:
        raise Mdv1CrcError(f"CRC mismatch at byte offset {len(body)}: frame says {sent:04X}, body gives {computed:04X}")
    return body


def decode_body(body: bytes) -> Frame:
    """Parse a CRC-checked body. Raises Mdv1Error naming the offset of the problem."""
    if len(body) < 2:
        raise Mdv1Error(f"body of {len(body)} bytes has no header")
    version, frame_type = body[0], body[1]
    if version != VERSION:
        raise Mdv1Error(f"unsupported MDV1 version {version} at byte offset 0")
    if frame_type == TYPE_IMU_BUNDLE:
        if len(body) < _HEADER.size:
            raise Mdv1Error(f"imu bundle truncated at byte offset {len(body)} (header is {_HEADER.size} bytes)")
        _, _, seq, t_dev_us, mask = _HEADER.unpack_from(body)
        count = bin(mask).count("1")
        expected = _HEADER.size + count * _SENSOR.size
        if len(body) != expected:
            raise Mdv1Error(f"imu bundle with mask {mask:02X} needs {expected} bytes, got {len(body)} "
                            f"(byte offset {min(len(body), expected)})")
        sensors = []
        for index in range(count):
            offset = _HEADER.size + index * _SENSOR.size
            sensor_id, w, x, y, z, status = _SENSOR.unpack_from(body, offset)
            sensors.append(SensorReading(sensor_id, (w / Q14, x / Q14, y / Q14, z / Q14), status))
        return ImuBundle(seq, t_dev_us, tuple(sensors))
    if frame_type == TYPE_GLOVE:
        payload = len(body) - _GLOVE_HEADER.size
        if payload < 2 or payload % 2 or payload > 2 * MAX_GLOVE_VALUES:
            raise Mdv1Error(f"glove frame of {len(body)} bytes: values must be 1..{MAX_GLOVE_VALUES} u16 "
                            f"after byte offset {_GLOVE_HEADER.size}")
        _, _, hand, seq, t_dev_us = _GLOVE_HEADER.unpack_from(body)
        if hand > 1:
            raise Mdv1Error(f"glove hand {hand} at byte offset 2 is neither 0 (left) nor 1 (right)")
        values = struct.unpack_from(f"<{payload // 2}H", body, _GLOVE_HEADER.size)
        return GloveFrame(hand, seq, t_dev_us, tuple(values))
    if frame_type == TYPE_EVENT:
        if len(body) != _EVENT.size:
            raise Mdv1Error(f"event frame must be {_EVENT.size} bytes, got {len(body)}")
        _, _, seq, t_dev_us, code, value = _EVENT.unpack(body)
        return EventFrame(seq, t_dev_us, code, value)
    raise Mdv1Error(f"unknown MDV1 frame type {frame_type} at byte offset 1")


def decode(wire: bytes) -> Frame:
    """Decode one frame's wire bytes (COBS, with or without the trailing 0x00)."""
    if wire.endswith(b"\x00"):
        wire = wire[:-1]
    try:
        decoded = cobs_decode(wire)
    except FramingError as exc:
        raise Mdv1Error(str(exc)) from None
    return decode_body(check_crc(decoded))


# ---------------------------------------------------------------------------------------
# Calibration hooks.

@dataclass(frozen=True)
class _HeadingState:
    yaw_offset: float = 0.0
    drift: Mapping[str, tuple[float, float]] = field(default_factory=dict)  # channel -> (rad/s, t_ref s)


class HeadingCalibration:
    """Heading reset and yaw-drift (residual gyro bias) correction, applied in the parser.

    Safe to change from another thread than the reader: the state is one immutable
    snapshot swapped under a lock.
    """

    def __init__(self, yaw_offset: float = 0.0):
        self._lock = threading.Lock()
        self._state = _HeadingState(yaw_offset)

    @property
    def yaw_offset(self) -> float:
        return self._state.yaw_offset

    def set_yaw_offset(self, yaw_rad: float) -> None:
        with self._lock:
            self._state = _HeadingState(yaw_rad, self._state.drift)

    def reset_heading(self, reference_quaternion, forward_yaw: float = 0.0, already_corrected: bool = False) -> float:
        """Yaw reset: turn the world so the reference sensor (normally the spine) faces
        `forward_yaw`. Give its raw orientation, or, with `already_corrected`, the sample
        this calibration produced (a source's last pose). Returns the new offset."""
        offset = forward_yaw - heading_of(reference_quaternion)
        if already_corrected:
            offset += self._state.yaw_offset
        offset = math.atan2(math.sin(offset), math.cos(offset))
        self.set_yaw_offset(offset)
        return offset

    def set_yaw_drift(self, channel: str, rad_per_s: float, t_ref_s: float) -> None:
        with self._lock:
            drift = dict(self._state.drift)
            drift[channel] = (rad_per_s, t_ref_s)
            self._state = _HeadingState(self._state.yaw_offset, drift)

    def clear_drift(self) -> None:
        with self._lock:
            self._state = _HeadingState(self._state.yaw_offset, {})

    @staticmethod
    def estimate_yaw_drift(readings: Iterable[tuple[float, tuple]]) -> float:
        """Least-squares yaw rate (rad/s) from (t_device_s, raw quaternion) pairs captured
        while the sensor is at rest: the gyro z-bias the fusion integrates into heading."""
        times, yaws = [], []
        previous = None
        unwrap = 0.0
        for t, q in readings:
            yaw = heading_of(q)
            if previous is not None:
                step = yaw - previous
                if step > math.pi:
                    unwrap -= 2 * math.pi
                elif step < -math.pi:
                    unwrap += 2 * math.pi
            previous = yaw
            times.append(t)
            yaws.append(yaw + unwrap)
        if len(times) < 2:
            raise ValueError("a yaw drift estimate needs at least two readings")
        mean_t = sum(times) / len(times)
        mean_y = sum(yaws) / len(yaws)
        denominator = sum((t - mean_t) ** 2 for t in times)
        if denominator == 0:
            raise ValueError("a yaw drift estimate needs readings at different times")
        return sum((t - mean_t) * (y - mean_y) for t, y in zip(times, yaws)) / denominator

    def apply(self, channel: str, quaternion, t_device_s: float | None):
        state = self._state
        yaw = state.yaw_offset
        drift = state.drift.get(channel)
        if drift is not None and t_device_s is not None:
            yaw -= drift[0] * (t_device_s - drift[1])
        if yaw == 0.0:
            return quaternion
        return quat_multiply(yaw_quaternion(yaw), quaternion)


# ---------------------------------------------------------------------------------------
# Streaming parser: bytes -> samples.

@dataclass
class Mdv1Stats:
    frames: int = 0
    malformed: int = 0      # COBS, length, version, type or CRC errors, oversized frames
    crc_errors: int = 0
    seq_gaps: int = 0       # frames missing according to `seq` (with wraparound)
    last_error: str | None = None


class Mdv1Parser:
    """Turns a vest's serial byte stream into Samples.

    Orientation samples go to the body part of each sensor id (`body_parts`, default
    `DEFAULT_BODY_PARTS`; unknown ids become `imu<id>`); glove frames become SCALARS on
    `glove.L` / `glove.R` (raw ADC counts, flagged uncalibrated unless a calibration for
    that channel is given); button events become BUTTONS on `buttons`.
    """

    def __init__(self, source: str = "vest", body_parts: Mapping[int, str] | None = None,
                 calibration: HeadingCalibration | None = None,
                 glove_calibrations: Mapping[str, object] | None = None,
                 max_frame: int = DEFAULT_MAX_FRAME, clock=None):
        self.source = source
        self.body_parts = dict(DEFAULT_BODY_PARTS if body_parts is None else body_parts)
        self.calibration = calibration or HeadingCalibration()
        self.glove_calibrations = dict(glove_calibrations or {})
        # A DeviceClock (source.py) or any object with to_host_ns(t_device_s, t_host_ns):
        # when given, t_host_ns of every sample is the mapped device time.
        self.clock = clock
        self.splitter = CobsFrameSplitter(max_frame)
        self.stats = Mdv1Stats()
        self._last_seq: dict[int, int] = {}   # frame type (and hand) -> last seq
        self._buttons = 0
        self._splitter_malformed_seen = 0

    def reset(self) -> None:
        """After a reconnect: drop the partial frame, the sequence history and the clock."""
        self.splitter.reset()
        self._last_seq.clear()
        if self.clock is not None:
            self.clock.reset()

    def channel_of(self, sensor_id: int) -> str:
        return self.body_parts.get(sensor_id, f"imu{sensor_id}")

    def feed(self, chunk: bytes, t_host_ns: int) -> list[Sample]:
        samples: list[Sample] = []
        for decoded in self.splitter.feed(chunk):
            samples += self.parse_decoded(decoded, t_host_ns)
        new_bad = self.splitter.malformed - self._splitter_malformed_seen
        if new_bad:
            self._splitter_malformed_seen = self.splitter.malformed
            self.stats.malformed += new_bad
            self.stats.last_error = self.splitter.last_error
        return samples

    def parse_decoded(self, decoded: bytes, t_host_ns: int) -> list[Sample]:
        """Samples of one COBS-decoded frame (body + CRC); a bad frame is counted, not raised."""
        try:
            frame = decode_body(check_crc(decoded))
        except Mdv1Error as exc:
            self.stats.malformed += 1
            if isinstance(exc, Mdv1CrcError):
                self.stats.crc_errors += 1
            self.stats.last_error = str(exc)
            log.debug("%s: dropped an MDV1 frame: %s", self.source, exc)
            return []
        self.stats.frames += 1
        try:
            return self.samples_of(frame, t_host_ns)
        except ValueError as exc:  # a hook (calibration, clock) refused the frame: count, never raise
            self.stats.malformed += 1
            self.stats.last_error = f"frame seq {frame.seq} not converted: {exc}"
            log.warning("%s: %s", self.source, self.stats.last_error)
            return []

    def _track_seq(self, key: int, seq: int) -> None:
        previous = self._last_seq.get(key)
        if previous is not None:
            self.stats.seq_gaps += sequence_gap(previous, seq, 1 << 16)
        self._last_seq[key] = seq

    def samples_of(self, frame: Frame, t_host_ns: int) -> list[Sample]:
        t_device = frame.t_dev_us / 1e6
        if self.clock is not None:
            t_host_ns = self.clock.to_host_ns(t_device, t_host_ns)
        if isinstance(frame, ImuBundle):
            self._track_seq(TYPE_IMU_BUNDLE, frame.seq)
            samples = []
            for reading in frame.sensors:
                channel = self.channel_of(reading.sensor_id)
                flags = FLAG_UNTRACKED if reading.status & STATUS_SENSOR_FAULT else 0
                try:
                    q = quat_normalize(reading.quaternion)
                except Mdv1Error:
                    q, flags = (1.0, 0.0, 0.0, 0.0), flags | FLAG_UNTRACKED
                q = self.calibration.apply(channel, q, t_device)
                samples.append(Sample(self.source, channel, t_host_ns, t_device, frame.seq,
                                      Kind.ORIENTATION, q, flags))
            return samples
        if isinstance(frame, GloveFrame):
            self._track_seq(TYPE_GLOVE << 8 | frame.hand, frame.seq)
            channel = "glove.R" if frame.hand else "glove.L"
            data, flags = normalised_fingers(self.glove_calibrations.get(channel), frame.values)
            return [Sample(self.source, channel, t_host_ns, t_device, frame.seq, Kind.SCALARS, data, flags)]
        self._track_seq(TYPE_EVENT, frame.seq)
        if frame.code == EVENT_BUTTON_STATE:
            state = frame.value
            pressed = state & ~self._buttons
            released = self._buttons & ~state
            self._buttons = state
            return [Sample(self.source, "buttons", t_host_ns, t_device, frame.seq, Kind.BUTTONS,
                           (state, pressed, released))]
        log.debug("%s: ignored MDV1 event code %d", self.source, frame.code)
        return []
