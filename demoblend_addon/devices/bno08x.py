"""BNO08x UART-RVC ("robot vacuum cleaner" mode) frames: a streaming parser with resync.

A BNO080/085/086 strapped for UART-RVC sends, at 115200 baud and 100 Hz, 19-byte frames

    AA AA | idx u8 | yaw pitch roll int16 (0.01 deg) | ax ay az int16 (mg) | MI MR rsv u8 | cs

little-endian, where cs = sum(idx .. rsv) & 0xFF. Two libraries disagree on the order of
the three angles (Adafruit's Arduino library reads yaw, pitch, roll; its CircuitPython
library yaw, roll, pitch), so `angle_order` is configurable.

Euler convention used for the orientation: intrinsic Z-Y'-X'' (aerospace yaw, pitch,
roll) in a right-handed, Z-up world with all angles counter-clockwise positive:
q = Rz(yaw) * Ry(pitch) * Rx(roll), the same rotation as Blender's
`Euler((roll, pitch, yaw), 'XYZ')`. The sensor's own X axis is "forward". If a board is
mounted so that its yaw comes out mirrored, set `yaw_sign=-1`.
"""

from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass

from .device_clock import sequence_gap
from .sample import Kind, Sample

log = logging.getLogger(__name__)

HEADER = b"\xaa\xaa"
FRAME_SIZE = 19
BAUD_RATE = 115200
FRAME_PERIOD_S = 0.01

ORDER_ARDUINO = ("yaw", "pitch", "roll")
ORDER_CIRCUITPYTHON = ("yaw", "roll", "pitch")

_BODY = struct.Struct("<Bhhhhhh3B")  # idx, three angles, ax, ay, az, MI, MR, reserved


class Bno08xError(ValueError):
    """A frame that is not a valid RVC frame; the message names the offset."""


@dataclass(frozen=True, slots=True)
class RvcReading:
    index: int
    yaw_deg: float
    pitch_deg: float
    roll_deg: float
    accel_mg: tuple[int, int, int]
    motion_intent: int = 0
    motion_request: int = 0


def checksum(frame_body: bytes) -> int:
    """Checksum of the bytes from idx through the reserved byte."""
    return sum(frame_body) & 0xFF


def decode_frame(frame: bytes, angle_order: tuple[str, str, str] = ORDER_ARDUINO) -> RvcReading:
    """Decode one 19-byte frame. Raises Bno08xError."""
    if len(frame) != FRAME_SIZE:
        raise Bno08xError(f"RVC frame must be {FRAME_SIZE} bytes, got {len(frame)}")
    if frame[:2] != HEADER:
        raise Bno08xError(f"RVC frame does not start with AA AA (byte offset 0: {frame[:2].hex()})")
    computed = checksum(frame[2:18])
    if computed != frame[18]:
        raise Bno08xError(f"RVC checksum mismatch at byte offset 18: frame says {frame[18]:02X}, "
                          f"bytes give {computed:02X}")
    index, a0, a1, a2, ax, ay, az, intent, request, _reserved = _BODY.unpack_from(frame, 2)
    angles = dict(zip(angle_order, (a0 / 100.0, a1 / 100.0, a2 / 100.0)))
    return RvcReading(index, angles["yaw"], angles["pitch"], angles["roll"], (ax, ay, az), intent, request)


def encode_frame(reading: RvcReading, angle_order: tuple[str, str, str] = ORDER_ARDUINO) -> bytes:
    """The 19 bytes a sensor would send for `reading` (tests and synthetic streams)."""
    by_name = {"yaw": reading.yaw_deg, "pitch": reading.pitch_deg, "roll": reading.roll_deg}
    angles = [int(round(by_name[name] * 100)) for name in angle_order]
    body = _BODY.pack(reading.index & 0xFF, *angles, *reading.accel_mg,
                      reading.motion_intent, reading.motion_request, 0)
    return HEADER + body + bytes([checksum(body)])


def euler_zyx_to_quaternion(yaw_rad: float, pitch_rad: float, roll_rad: float) -> tuple[float, float, float, float]:
    """(w, x, y, z) of Rz(yaw) * Ry(pitch) * Rx(roll)."""
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


@dataclass
class RvcStats:
    frames: int = 0
    malformed: int = 0       # candidate frames (AA AA found) with a wrong checksum
    skipped_bytes: int = 0   # bytes thrown away while looking for a header
    seq_gaps: int = 0
    last_error: str | None = None


class Bno08xRvcParser:
    """Streaming RVC parser: `feed(chunk, t_host_ns)` returns an ORIENTATION and an ACCEL
    sample (in g) per completed frame, on `channel`.

    Resynchronises after lost bytes: a candidate frame whose checksum fails is counted
    and the search for AA AA resumes one byte further on.
    """

    def __init__(self, source: str = "bno08x", channel: str = "imu",
                 angle_order: tuple[str, str, str] = ORDER_ARDUINO, yaw_sign: int = 1,
                 calibration=None):
        if sorted(angle_order) != ["pitch", "roll", "yaw"]:
            raise ValueError(f"angle_order must name yaw, pitch and roll once each, not {angle_order}")
        self.source = source
        self.channel = channel
        self.angle_order = tuple(angle_order)
        self.yaw_sign = 1 if yaw_sign >= 0 else -1
        # An mdv1.HeadingCalibration (or anything with apply(channel, q, t)): heading reset hook.
        self.calibration = calibration
        self.stats = RvcStats()
        self._buffer = bytearray()
        self._last_index: int | None = None

    def reset(self) -> None:
        self._buffer.clear()
        self._last_index = None

    def feed(self, chunk: bytes, t_host_ns: int) -> list[Sample]:
        buffer = self._buffer
        buffer += chunk
        samples: list[Sample] = []
        position = 0
        while True:
            start = buffer.find(HEADER, position)
            if start < 0:
                # Keep a trailing AA: it may be the first half of the next header.
                keep_from = len(buffer) - 1 if buffer.endswith(b"\xaa") else len(buffer)
                keep_from = max(keep_from, position)
                self.stats.skipped_bytes += keep_from - position
                del buffer[:keep_from]
                return samples
            self.stats.skipped_bytes += start - position
            if len(buffer) - start < FRAME_SIZE:
                del buffer[:start]
                return samples
            frame = bytes(buffer[start:start + FRAME_SIZE])
            try:
                reading = decode_frame(frame, self.angle_order)
            except Bno08xError as exc:
                if frame[2] == 0xAA:
                    # AA AA AA: a stray AA before the real header, not a broken frame.
                    self.stats.skipped_bytes += 1
                else:
                    self.stats.malformed += 1
                    self.stats.last_error = str(exc)
                    log.debug("%s: dropped an RVC frame: %s", self.source, exc)
                position = start + 1
                continue
            samples += self.samples_of(reading, t_host_ns)
            position = start + FRAME_SIZE

    def samples_of(self, reading: RvcReading, t_host_ns: int) -> list[Sample]:
        self.stats.frames += 1
        if self._last_index is not None:
            self.stats.seq_gaps += sequence_gap(self._last_index, reading.index, 256)
        self._last_index = reading.index
        q = euler_zyx_to_quaternion(math.radians(reading.yaw_deg) * self.yaw_sign,
                                    math.radians(reading.pitch_deg), math.radians(reading.roll_deg))
        if self.calibration is not None:
            q = self.calibration.apply(self.channel, q, None)
        accel = tuple(v / 1000.0 for v in reading.accel_mg)
        return [
            Sample(self.source, self.channel, t_host_ns, None, reading.index, Kind.ORIENTATION, q),
            Sample(self.source, self.channel, t_host_ns, None, reading.index, Kind.ACCEL, accel),
        ]
