"""Data-glove parsers: the 5DT Data Glove 5 serial protocol, a plain CSV flex-sensor mode,
and the per-finger open-hand / fist calibration that turns raw bends into 0..1.

5DT Data Glove 5 (devices.md §2; VRPN `vrpn_Analog_5dt.C`), 19200 8N1 (9600 for the
send-only wireless kit). Commands are single ASCII bytes: `A` resets (answered by 0x55),
`G` returns 32 info bytes starting "BR" (byte 4 bit 0: right hand; byte 5 bit 4: pitch
and roll sensors fitted), `C` polls one record, `D` starts streaming. A record is
0x80, five finger bytes (thumb..pinky), pitch, roll, then a trailer 0x40 or 0x01; some
units send a tenth byte, 0x55, which is skipped. Raw bytes are scaled by 1/255.

CSV mode: a microcontroller printing `v0,v1,...\\n` per reading (commas, semicolons, tabs
or spaces; CR ignored; blank lines skipped; a line that is not all numbers is counted as
malformed and skipped).

Samples: SCALARS on `glove.R` / `glove.L` with (thumb, index, middle, ring, pinky):
0 = open, 1 = fist once calibrated (FLAG_UNCALIBRATED until then: raw/255 for 5DT, raw
numbers for CSV). The 5DT tilt sensors, when fitted, go to `<channel>.tilt` as
(pitch, roll) in raw/255.
"""

from __future__ import annotations

import collections
import logging
import re
import threading
from dataclasses import dataclass
from typing import Iterable, Sequence

from .checks import MAX_ABS_SCALAR, values_problem
from .sample import FLAG_UNCALIBRATED, Kind, Sample

log = logging.getLogger(__name__)

FINGERS = ("thumb", "index", "middle", "ring", "pinky")

# 5DT Data Glove 5 serial protocol.
BAUD_WIRED = 19200
BAUD_WIRELESS = 9600
CMD_RESET = b"A"
CMD_INFO = b"G"
CMD_POLL = b"C"
CMD_STREAM = b"D"
RESET_ACK = 0x55
INFO_SIZE = 32
RECORD_START = 0x80
RECORD_SIZE = 9
RECORD_TRAILERS = (0x40, 0x01)
EXTRA_TRAILER = 0x55

MAX_CSV_LINE = 256


class GloveError(ValueError):
    """Bad glove data; the message names the byte offset or line."""


@dataclass(frozen=True, slots=True)
class GloveInfo:
    right_hand: bool
    has_tilt: bool
    raw: bytes

    @property
    def channel(self) -> str:
        return "glove.R" if self.right_hand else "glove.L"


def parse_info(info: bytes) -> GloveInfo:
    """The 32-byte answer to `G`."""
    if len(info) < INFO_SIZE:
        raise GloveError(f"5DT info block truncated: {len(info)} of {INFO_SIZE} bytes")
    if info[:2] != b"BR":
        raise GloveError(f"5DT info block does not start with 'BR' (byte offset 0: {info[:2].hex()})")
    return GloveInfo(bool(info[4] & 0x01), bool(info[5] & 0x10), bytes(info[:INFO_SIZE]))


def encode_info(right_hand: bool, has_tilt: bool = False) -> bytes:
    """An info block as a glove would send it (tests, simulators)."""
    info = bytearray(INFO_SIZE)
    info[0:2] = b"BR"
    info[4] = 0x01 if right_hand else 0x00
    info[5] = 0x10 if has_tilt else 0x00
    return bytes(info)


def encode_record(fingers: Sequence[int], pitch: int = 0, roll: int = 0, trailer: int = 0x40) -> bytes:
    """The 9 bytes of one 5DT record (fingers are raw bytes 0..255)."""
    if len(fingers) != 5:
        raise GloveError(f"a 5DT record has 5 finger values, not {len(fingers)}")
    return bytes([RECORD_START, *fingers, pitch, roll, trailer])


@dataclass(frozen=True, slots=True)
class FiveDtRecord:
    fingers: tuple[int, int, int, int, int]
    pitch: int
    roll: int


def decode_record(record: bytes) -> FiveDtRecord:
    if len(record) < RECORD_SIZE:
        raise GloveError(f"5DT record truncated: {len(record)} of {RECORD_SIZE} bytes")
    if record[0] != RECORD_START:
        raise GloveError(f"5DT record does not start with 0x80 (byte offset 0: {record[0]:02X})")
    if record[8] not in RECORD_TRAILERS:
        raise GloveError(f"5DT record trailer {record[8]:02X} at byte offset 8 is neither 40 nor 01")
    return FiveDtRecord(tuple(record[1:6]), record[6], record[7])


# ---------------------------------------------------------------------------------------
# Calibration.

class FingerCalibration:
    """Per-finger linear map from a captured open hand (0) to a captured fist (1), clamped.

    Values are in whatever unit the parser feeds it (raw/255 for 5DT, ADC counts for CSV
    and MDV1 gloves), as long as the captures were taken in the same unit. The maps are
    swapped atomically, so a capture on the main thread is safe while the reader
    thread normalises.
    """

    MIN_SPAN = 1e-6

    def __init__(self, open_values: Sequence[float] | None = None, fist_values: Sequence[float] | None = None):
        self._lock = threading.Lock()
        self._open = tuple(open_values) if open_values is not None else None
        self._fist = tuple(fist_values) if fist_values is not None else None

    @property
    def complete(self) -> bool:
        return self._open is not None and self._fist is not None

    @property
    def open_values(self):
        return self._open

    @property
    def fist_values(self):
        return self._fist

    @staticmethod
    def _mean(frames: Iterable[Sequence[float]]) -> tuple[float, ...]:
        frames = [tuple(f) for f in frames]
        if not frames:
            raise GloveError("a calibration capture needs at least one reading")
        width = min(len(f) for f in frames)
        return tuple(sum(f[i] for f in frames) / len(frames) for i in range(width))

    def capture_open(self, frames: Iterable[Sequence[float]]) -> tuple[float, ...]:
        """Average raw readings of an open, relaxed hand."""
        values = self._mean(frames)
        with self._lock:
            self._open = values
        return values

    def capture_fist(self, frames: Iterable[Sequence[float]]) -> tuple[float, ...]:
        """Average raw readings of a closed fist."""
        values = self._mean(frames)
        with self._lock:
            self._fist = values
        return values

    def normalise(self, values: Sequence[float]) -> list[float]:
        """Map raw values to 0 (open) .. 1 (fist). Fingers without a usable calibration
        (not captured, or open == fist) give 0.0."""
        open_values, fist_values = self._open, self._fist
        if open_values is None or fist_values is None:
            raise GloveError("finger calibration is incomplete: capture an open hand and a fist")
        result = []
        for index, value in enumerate(values):
            if index >= len(open_values) or index >= len(fist_values):
                result.append(0.0)
                continue
            span = fist_values[index] - open_values[index]
            if abs(span) < self.MIN_SPAN:
                result.append(0.0)
                continue
            result.append(min(1.0, max(0.0, (value - open_values[index]) / span)))
        return result

    def to_dict(self) -> dict:
        return {"open": list(self._open or ()), "fist": list(self._fist or ())}

    @classmethod
    def from_dict(cls, data: dict) -> "FingerCalibration":
        return cls(data.get("open") or None, data.get("fist") or None)


def normalised_fingers(calibration, raw: Sequence[float]) -> tuple[tuple[float, ...], int]:
    """(values, flags) of one reading: 0..1 through a complete calibration, else the raw
    values flagged FLAG_UNCALIBRATED. Never raises on an incomplete or unusable
    calibration (the parsers that call it must not raise on data)."""
    if calibration is not None and getattr(calibration, "complete", True):
        try:
            return tuple(calibration.normalise(raw)), 0
        except GloveError as exc:  # e.g. a capture replaced between the check and the use
            log.debug("finger calibration not applied: %s", exc)
    return tuple(float(v) for v in raw), FLAG_UNCALIBRATED


# ---------------------------------------------------------------------------------------
# Streaming parsers.

@dataclass
class GloveStats:
    frames: int = 0
    malformed: int = 0
    skipped_bytes: int = 0
    last_error: str | None = None


class _GloveParserBase:
    def __init__(self, source: str, channel: str, calibration: FingerCalibration | None, history: int):
        self.source = source
        self.channel = channel
        self.calibration = calibration
        self.stats = GloveStats()
        # Recent raw readings, for open/fist captures (`calibration.capture_open(parser.recent_raw())`).
        self._raw_history: collections.deque[tuple[float, ...]] = collections.deque(maxlen=history)
        self._history_lock = threading.Lock()  # captures read it from the main thread

    def recent_raw(self, count: int | None = None) -> list[tuple[float, ...]]:
        """The newest raw readings (all kept, or the last `count`), oldest first."""
        with self._history_lock:
            history = list(self._raw_history)
        return history if count is None else history[-count:]

    def _fingers_sample(self, raw: tuple[float, ...], t_host_ns: int) -> Sample:
        with self._history_lock:
            self._raw_history.append(raw)
        data, flags = normalised_fingers(self.calibration, raw)
        return Sample(self.source, self.channel, t_host_ns, None, None, Kind.SCALARS, data, flags)

    def _bad(self, reason: str) -> None:
        self.stats.malformed += 1
        self.stats.last_error = reason
        log.debug("%s: dropped glove data: %s", self.source, reason)


class FiveDtParser(_GloveParserBase):
    """5DT Data Glove 5 records -> SCALARS samples, resynchronising on 0x80 + trailer."""

    def __init__(self, source: str = "glove", channel: str = "glove.R",
                 calibration: FingerCalibration | None = None, has_tilt: bool = False, history: int = 64):
        super().__init__(source, channel, calibration, history)
        self.has_tilt = has_tilt
        self._buffer = bytearray()

    def reset(self) -> None:
        self._buffer.clear()

    @property
    def pending_bytes(self) -> int:
        """Bytes of an incomplete record waiting for the rest."""
        return len(self._buffer)

    def feed(self, chunk: bytes, t_host_ns: int) -> list[Sample]:
        buffer = self._buffer
        buffer += chunk
        samples: list[Sample] = []
        position = 0
        while True:
            start = buffer.find(RECORD_START, position)
            end = len(buffer) if start < 0 else start
            # Bytes between records: the optional 0x55 tenth byte, or line noise.
            self.stats.skipped_bytes += sum(1 for b in buffer[position:end] if b != EXTRA_TRAILER)
            if start < 0:
                buffer.clear()
                return samples
            if len(buffer) - start < RECORD_SIZE:
                del buffer[:start]
                return samples
            try:
                record = decode_record(buffer[start:start + RECORD_SIZE])
            except GloveError as exc:
                self._bad(str(exc))
                position = start + 1
                continue
            self.stats.frames += 1
            samples += self.samples_of(record, t_host_ns)
            position = start + RECORD_SIZE

    def samples_of(self, record: FiveDtRecord, t_host_ns: int) -> list[Sample]:
        raw = tuple(v / 255.0 for v in record.fingers)
        samples = [self._fingers_sample(raw, t_host_ns)]
        if self.has_tilt:
            samples.append(Sample(self.source, f"{self.channel}.tilt", t_host_ns, None, None, Kind.SCALARS,
                                  (record.pitch / 255.0, record.roll / 255.0), FLAG_UNCALIBRATED))
        return samples


_CSV_SEPARATORS = re.compile(r"[,;\t ]+")


class CsvFlexParser(_GloveParserBase):
    """`v0,v1,...\\n` lines of flex-sensor readings -> SCALARS samples (lenient)."""

    def __init__(self, source: str = "glove", channel: str = "glove.R",
                 calibration: FingerCalibration | None = None, max_values: int = 10, history: int = 64):
        super().__init__(source, channel, calibration, history)
        self.max_values = max_values
        self._buffer = bytearray()
        self._discarding = False  # inside an overlong line, skipping to its newline
        self.line_number = 0

    def reset(self) -> None:
        self._buffer.clear()
        self._discarding = False

    def skip_partial_line(self) -> None:
        """Ignore everything up to the next newline (joining a stream mid-line)."""
        self._buffer.clear()
        self._discarding = True

    def feed(self, chunk: bytes, t_host_ns: int) -> list[Sample]:
        samples: list[Sample] = []
        start = 0
        while True:
            end = chunk.find(b"\n", start)
            piece = chunk[start:] if end < 0 else chunk[start:end]
            if not self._discarding:
                self._buffer += piece
                if len(self._buffer) > MAX_CSV_LINE:
                    self._bad(f"line {self.line_number + 1} longer than {MAX_CSV_LINE} bytes")
                    self._buffer.clear()
                    self._discarding = True
            if end < 0:
                return samples
            self.line_number += 1
            if self._discarding:
                self._discarding = False
            else:
                line = bytes(self._buffer)
                self._buffer.clear()
                sample = self.parse_line(line, t_host_ns)
                if sample is not None:
                    samples.append(sample)
            start = end + 1

    def parse_line(self, line: bytes, t_host_ns: int) -> Sample | None:
        text = line.decode("ascii", errors="replace").strip()
        if not text:
            return None
        tokens = [t for t in _CSV_SEPARATORS.split(text) if t]
        try:
            values = tuple(float(t) for t in tokens)
        except ValueError:
            self._bad(f"line {self.line_number}: not a list of numbers: {text[:40]!r}")
            return None
        if not values or len(values) > self.max_values or values_problem(values, MAX_ABS_SCALAR) is not None:
            self._bad(f"line {self.line_number}: {len(values)} values (1..{self.max_values} finite numbers expected)")
            return None
        self.stats.frames += 1
        return self._fingers_sample(values, t_host_ns)
