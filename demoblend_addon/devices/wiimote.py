"""The WiiMote (RVL-CNT-01 and -TR) protocol: report layouts, parsers and encoders, reports -> samples.

Protocol facts are from devices.md §1 and §5. Reports are as hidapi sees them: the first
byte is the report id (no Bluetooth transaction byte). The source that runs the protocol
over HID is :class:`~.wiimote_source.WiiMoteSource`.

Samples: `buttons` (BUTTONS: state, pressed, released bits; emitted on every change, never
dropped), `accel` (ACCEL in g, in the controller's own axes: +X towards the left side
when the buttons face up, +Y towards the IR camera, +Z out of the button face), `ir`
(SCALARS: 4 x (x/1023, y/767, size/15), -1 for an empty slot) and `battery` (SCALARS:
level 0..1 with 0xC8 as full, low-battery flag).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Iterable, Sequence

from .sample import FLAG_UNCALIBRATED, Kind, Sample

log = logging.getLogger(__name__)

VENDOR_ID = 0x057E
PRODUCT_ID_WIIMOTE = 0x0306        # RVL-CNT-01
PRODUCT_ID_WIIMOTE_PLUS = 0x0330   # RVL-CNT-01-TR (MotionPlus inside)
PRODUCT_IDS = (PRODUCT_ID_WIIMOTE, PRODUCT_ID_WIIMOTE_PLUS)
ACCEPTED_PRODUCT = "RVL-CNT-01"
REJECTED_PRODUCTS = ("RVL-WBC-01", "-UC")  # Balance Board, Wii U Pro Controller

# Output reports.
OUT_RUMBLE = 0x10
OUT_LEDS = 0x11
OUT_REPORTING_MODE = 0x12
OUT_STATUS_REQUEST = 0x15
OUT_WRITE_MEMORY = 0x16
OUT_READ_MEMORY = 0x17

LED1, LED2, LED3, LED4 = 0x10, 0x20, 0x40, 0x80
MODE_CONTINUOUS = 0x04

# Input reports.
IN_STATUS = 0x20
IN_READ_REPLY = 0x21
IN_ACK = 0x22
IN_BUTTONS = 0x30
IN_BUTTONS_ACCEL = 0x31
IN_BUTTONS_ACCEL_IR = 0x33

REPORT_LENGTHS = {IN_STATUS: 7, IN_READ_REPLY: 22, IN_ACK: 5, IN_BUTTONS: 3,
                  IN_BUTTONS_ACCEL: 6, 0x32: 11, IN_BUTTONS_ACCEL_IR: 18, 0x34: 22,
                  0x35: 22, 0x36: 22, 0x37: 22, 0x3D: 22}

# Buttons: B0B1 as a big-endian u16 (B0 is the high byte).
BUTTON_MASK = 0x1F9F
BUTTON_BITS = {
    "left": 0x0100, "right": 0x0200, "down": 0x0400, "up": 0x0800, "plus": 0x1000,
    "two": 0x0001, "one": 0x0002, "b": 0x0004, "a": 0x0008, "minus": 0x0010, "home": 0x0080,
}
# Held sideways (d-pad on the left), the d-pad's physical directions turn by 90 degrees.
SIDEWAYS_DPAD = {"up": "left", "down": "right", "left": "down", "right": "up"}

CALIBRATION_ADDRESS = 0x0016
CALIBRATION_BACKUP_ADDRESS = 0x0020
CALIBRATION_SIZE = 10
BATTERY_FULL = 0xC8

# About 0x200 at rest and ~104 counts per g (WiiBrew dumps: zero ~521, +1 g ~627).
DEFAULT_ZERO = (512, 512, 512)
DEFAULT_ONE_G = (616, 616, 616)


class WiimoteError(ValueError):
    """A report that cannot be parsed; the message names the report id and byte offset."""


# ---------------------------------------------------------------------------------------
# Buttons.

def buttons_of(b0: int, b1: int) -> int:
    return ((b0 << 8) | b1) & BUTTON_MASK


def button_bits(*names: str, sideways: bool = False) -> int:
    """State bits of the named buttons (`button_bits("a", "b")`), for encoders and tests."""
    bits = 0
    reverse = {v: k for k, v in SIDEWAYS_DPAD.items()} if sideways else {}
    for name in names:
        name = reverse.get(name.lower(), name.lower())
        try:
            bits |= BUTTON_BITS[name]
        except KeyError:
            raise WiimoteError(f"unknown WiiMote button {name!r}") from None
    return bits


def button_names(state: int, sideways: bool = False) -> tuple[str, ...]:
    names = [name for name, bit in BUTTON_BITS.items() if state & bit]
    if sideways:
        names = [SIDEWAYS_DPAD.get(name, name) for name in names]
    return tuple(names)


def button_edges(previous: int, current: int) -> tuple[int, int]:
    """(pressed, released) bits between two consecutive states."""
    return current & ~previous, previous & ~current


# ---------------------------------------------------------------------------------------
# Accelerometer calibration.

@dataclass(frozen=True, slots=True)
class AccelCalibration:
    zero: tuple[int, int, int] = DEFAULT_ZERO
    one_g: tuple[int, int, int] = DEFAULT_ONE_G
    from_device: bool = False

    def to_g(self, raw: Sequence[int]) -> tuple[float, float, float]:
        return tuple((r - z) / ((o - z) or 1) for r, z, o in zip(raw, self.zero, self.one_g))


def calibration_checksum(block: bytes) -> int:
    return (sum(block[:9]) + 0x55) & 0xFF


def parse_calibration(block: bytes) -> AccelCalibration:
    """The 10-byte EEPROM calibration block. Raises WiimoteError on a bad checksum."""
    if len(block) < CALIBRATION_SIZE:
        raise WiimoteError(f"calibration block truncated: {len(block)} of {CALIBRATION_SIZE} bytes")
    expected = calibration_checksum(block)
    if block[9] != expected:
        raise WiimoteError(f"calibration checksum mismatch at byte offset 9: block says {block[9]:02X}, "
                           f"bytes give {expected:02X}")
    low_zero, low_one = block[3], block[7]
    zero = (block[0] << 2 | (low_zero >> 4) & 3, block[1] << 2 | (low_zero >> 2) & 3, block[2] << 2 | low_zero & 3)
    one = (block[4] << 2 | (low_one >> 4) & 3, block[5] << 2 | (low_one >> 2) & 3, block[6] << 2 | low_one & 3)
    if any(o == z for o, z in zip(one, zero)):
        raise WiimoteError("calibration block has equal zero and +1 g points")
    return AccelCalibration(zero, one, True)


def encode_calibration(zero: Sequence[int], one_g: Sequence[int]) -> bytes:
    """A calibration block with its checksum (tests, simulators)."""
    def split(values):
        high = [v >> 2 for v in values]
        low = (values[0] & 3) << 4 | (values[1] & 3) << 2 | values[2] & 3
        return high + [low]
    block = bytes(split(zero) + split(one_g) + [0x40])
    return block + bytes([calibration_checksum(block)])


# ---------------------------------------------------------------------------------------
# Input reports.

@dataclass(frozen=True, slots=True)
class StatusReport:
    buttons: int
    flags: int
    battery: int

    @property
    def battery_low(self) -> bool:
        return bool(self.flags & 0x01)

    @property
    def extension(self) -> bool:
        return bool(self.flags & 0x02)

    @property
    def speaker(self) -> bool:
        return bool(self.flags & 0x04)

    @property
    def ir(self) -> bool:
        return bool(self.flags & 0x08)

    @property
    def leds(self) -> int:
        return self.flags & 0xF0

    @property
    def battery_level(self) -> float:
        return min(1.0, self.battery / BATTERY_FULL)


@dataclass(frozen=True, slots=True)
class ReadReply:
    buttons: int
    size: int
    error: int
    address: int  # low 16 bits
    data: bytes


@dataclass(frozen=True, slots=True)
class Ack:
    buttons: int
    report: int
    error: int


@dataclass(frozen=True, slots=True)
class DataReport:
    report_id: int
    buttons: int
    accel_raw: tuple[int, int, int] | None = None
    ir: tuple[tuple[int, int, int] | None, ...] | None = None


def accel_of(report: bytes) -> tuple[int, int, int]:
    """10-bit accelerometer values of a 0x31/0x33 report (LSBs ride in the button bytes)."""
    b0, b1 = report[1], report[2]
    return (report[3] << 2 | (b0 >> 5) & 3, report[4] << 2 | (b1 >> 4) & 2, report[5] << 2 | (b1 >> 5) & 2)


def ir_object(raw: bytes) -> tuple[int, int, int] | None:
    """(x, y, size) of one extended-mode IR object, None for an empty slot (FF FF FF)."""
    if raw[0] == 0xFF and raw[1] == 0xFF and raw[2] == 0xFF:
        return None
    return raw[0] | (raw[2] & 0x30) << 4, raw[1] | (raw[2] & 0xC0) << 2, raw[2] & 0x0F


def decode_report(report: bytes) -> StatusReport | ReadReply | Ack | DataReport:
    """Parse one input report. Raises WiimoteError for short or unknown reports."""
    if not report:
        raise WiimoteError("empty report")
    report_id = report[0]
    needed = REPORT_LENGTHS.get(report_id)
    if needed is None:
        raise WiimoteError(f"unknown input report 0x{report_id:02X}")
    if len(report) < needed:
        raise WiimoteError(f"report 0x{report_id:02X} truncated at byte offset {len(report)} (needs {needed})")
    if report_id == 0x3D:  # extension bytes only, no buttons
        return DataReport(report_id, 0)
    buttons = buttons_of(report[1], report[2])
    if report_id == IN_STATUS:
        return StatusReport(buttons, report[3], report[6])
    if report_id == IN_READ_REPLY:
        size, error = (report[3] >> 4) + 1, report[3] & 0x0F
        return ReadReply(buttons, size, error, report[4] << 8 | report[5], bytes(report[6:6 + size]))
    if report_id == IN_ACK:
        return Ack(buttons, report[3], report[4])
    if report_id in (IN_BUTTONS_ACCEL, 0x35, IN_BUTTONS_ACCEL_IR, 0x37):
        accel = accel_of(report)
        ir = None
        if report_id == IN_BUTTONS_ACCEL_IR:
            ir = tuple(ir_object(report[6 + 3 * i:9 + 3 * i]) for i in range(4))
        return DataReport(report_id, buttons, accel, ir)
    return DataReport(report_id, buttons)


def encode_buttons(state: int) -> bytes:
    """B0 B1 of a button state (the accelerometer LSB bits left zero)."""
    state &= BUTTON_MASK
    return bytes([state >> 8, state & 0xFF])


def encode_accel_report(buttons: int, accel_raw: Sequence[int]) -> bytes:
    """A 0x31 report (tests, synthetic streams); the y/z LSB of 1 cannot be represented."""
    x, y, z = accel_raw
    b0, b1 = encode_buttons(buttons)
    b0 |= (x & 3) << 5
    b1 |= (y & 2) << 4 | (z & 2) << 5
    return bytes([IN_BUTTONS_ACCEL, b0, b1, x >> 2, y >> 2, z >> 2])


# ---------------------------------------------------------------------------------------
# Output reports.

def leds_report(leds: int) -> bytes:
    return bytes([OUT_LEDS, leds & 0xF0])


def reporting_mode_report(mode: int = IN_BUTTONS_ACCEL, continuous: bool = True) -> bytes:
    return bytes([OUT_REPORTING_MODE, MODE_CONTINUOUS if continuous else 0x00, mode])


def read_memory_report(address: int, size: int, registers: bool = False) -> bytes:
    return bytes([OUT_READ_MEMORY, 0x04 if registers else 0x00]) + address.to_bytes(3, "big") + size.to_bytes(2, "big")


def with_rumble(report: bytes, rumble: bool) -> bytes:
    """The report with bit 0 of its first payload byte set to the rumble flag."""
    if len(report) < 2:
        return bytes(report)
    first = (report[1] & 0xFE) | (1 if rumble else 0)
    return bytes([report[0], first]) + bytes(report[2:])


# ---------------------------------------------------------------------------------------
# Report -> samples.

class WiimoteParser:
    """Turns input reports into samples; remembers the button state for edges and the
    accelerometer calibration. The protocol reactions (mode re-send, calibration reads)
    are the source's job; `parse` returns the decoded report so it can react."""

    def __init__(self, source: str = "wiimote", sideways: bool = False):
        self.source = source
        self.sideways = sideways
        self.calibration = AccelCalibration()
        self.buttons = 0
        self.reports = 0
        self.malformed = 0
        self.last_error: str | None = None

    def reset(self) -> None:
        self.buttons = 0

    def _button_samples(self, state: int, t_host_ns: int) -> list[Sample]:
        if state == self.buttons:
            return []
        pressed, released = button_edges(self.buttons, state)
        self.buttons = state
        return [Sample(self.source, "buttons", t_host_ns, None, None, Kind.BUTTONS, (state, pressed, released))]

    def release_all(self, t_host_ns: int) -> list[Sample]:
        """Release edges for every held button (the controller went away)."""
        return self._button_samples(0, t_host_ns)

    def parse(self, report: bytes, t_host_ns: int):
        """(decoded report or None, samples). Bad reports are counted, never raised."""
        try:
            decoded = decode_report(bytes(report))
        except WiimoteError as exc:
            self.malformed += 1
            self.last_error = str(exc)
            log.debug("%s: dropped a report: %s", self.source, exc)
            return None, []
        self.reports += 1
        samples = []
        if not (isinstance(decoded, DataReport) and decoded.report_id == 0x3D):
            samples += self._button_samples(decoded.buttons, t_host_ns)
        if isinstance(decoded, DataReport):
            if decoded.accel_raw is not None:
                calibration = self.calibration
                samples.append(Sample(self.source, "accel", t_host_ns, None, None, Kind.ACCEL,
                                      calibration.to_g(decoded.accel_raw),
                                      0 if calibration.from_device else FLAG_UNCALIBRATED))
            if decoded.ir is not None:
                data = []
                for obj in decoded.ir:
                    data += (-1.0, -1.0, -1.0) if obj is None else (obj[0] / 1023.0, obj[1] / 767.0, obj[2] / 15.0)
                samples.append(Sample(self.source, "ir", t_host_ns, None, None, Kind.SCALARS, tuple(data)))
        elif isinstance(decoded, StatusReport):
            samples.append(Sample(self.source, "battery", t_host_ns, None, None, Kind.SCALARS,
                                  (decoded.battery_level, 1.0 if decoded.battery_low else 0.0)))
        return decoded, samples


def samples_for_button_changes(source: str, states: Iterable[tuple[int, int]]) -> list[Sample]:
    """BUTTONS samples, with edges, for a sequence of (t_host_ns, state) pairs: what a
    WiiMote would produce (for synthetic performers writing takes)."""
    parser = WiimoteParser(source)
    samples: list[Sample] = []
    for t_host_ns, state in states:
        samples += parser._button_samples(state & BUTTON_MASK, t_host_ns)
    return samples
