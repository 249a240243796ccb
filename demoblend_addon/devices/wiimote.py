"""The WiiMote (RVL-CNT-01 and -TR) over HID: report parsers and `WiiMoteSource`.

Protocol facts are from devices.md §1 and §5. Reports are as hidapi sees them: the first
byte is the report id (no Bluetooth transaction byte).

The source discovers the controller by vendor/product id *and* product string (the
Balance Board and the Wii U Pro Controller reuse the product ids), sets the LEDs (which
stops the blinking), asks for buttons + accelerometer at ~100 Hz (`12 04 31`), reads the
accelerometer calibration from EEPROM (`17 00 000016 000A`, the backup block at 0x20 when
the checksum fails, then defaults), and sends the reporting mode again after *every*
status report (0x20), because the controller stops data reports until it gets one.

Rumble: bit 0 of the first payload byte of every output report drives the motor, so the
rumble flag is ORed into every report; otherwise, for example, an LED write would stop a
rumble. Output reports are spaced at least 10 ms apart; rumble is switched off on close.

Both hidapi bindings that import as `hid` are accepted (PyPI `hidapi`, cython:
`hid.device()`; PyPI `hid`, ctypes: `hid.Device(path=...)`) behind `HidAdapter`.

Samples: `buttons` (BUTTONS: state, pressed, released bits; emitted on every change, never
dropped), `accel` (ACCEL in g, in the controller's own axes: +X towards the left side
when the buttons face up, +Y towards the IR camera, +Z out of the button face), `ir`
(SCALARS: 4 x (x/1023, y/767, size/15), -1 for an empty slot) and `battery` (SCALARS:
level 0..1 with 0xC8 as full, low-battery flag).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any, Iterable, Sequence

from .sample import FLAG_UNCALIBRATED, Kind, Sample
from .source import FatalSourceError, ThreadedSource, TransportLost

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


# ---------------------------------------------------------------------------------------
# hidapi bindings.

class HidAdapter:
    """One small interface over both `hid` bindings: `read(size, timeout_ms) -> bytes`
    (b"" on timeout), `write(bytes)`, `close()`. Errors become TransportLost."""

    def __init__(self, module: Any, path: bytes):
        self.module = module
        self.path = path
        self._errors = tuple(e for e in (getattr(module, "HIDException", None), OSError, ValueError)
                             if isinstance(e, type))
        if hasattr(module, "device"):        # PyPI "hidapi" (cython)
            self.binding = "hidapi"
            device = module.device()
            try:
                device.open_path(path)
                # This binding's read(n, 0) is hid_read(), which blocks forever on a
                # blocking handle; non-blocking makes a zero timeout mean "poll".
                device.set_nonblocking(1)
            except self._errors as exc:
                raise TransportLost(f"cannot open HID device {path!r}: {exc}") from exc
        elif hasattr(module, "Device"):      # PyPI "hid" (ctypes)
            self.binding = "hid"
            try:
                device = module.Device(path=path)
            except self._errors as exc:
                raise TransportLost(f"cannot open HID device {path!r}: {exc}") from exc
        else:
            raise FatalSourceError(f"module {getattr(module, '__name__', module)!r} is not a hidapi binding")
        self._device = device

    def read(self, size: int, timeout_ms: int) -> bytes:
        try:
            if self.binding == "hidapi":
                data = self._device.read(size, timeout_ms)
            else:
                data = self._device.read(size, timeout=timeout_ms)
        except self._errors as exc:
            raise TransportLost(f"HID read from {self.path!r} failed: {exc}") from exc
        if data is None:
            return b""
        return bytes(data)

    def write(self, data: bytes) -> None:
        try:
            written = self._device.write(bytes(data))
        except self._errors as exc:
            raise TransportLost(f"HID write to {self.path!r} failed: {exc}") from exc
        if written is not None and written < 0:
            raise TransportLost(f"HID write to {self.path!r} failed (result {written})")

    def close(self) -> None:
        try:
            self._device.close()
        except Exception:  # the device may already be gone; closing is best effort
            log.debug("error closing HID device %r", self.path, exc_info=True)


def import_hid():
    try:
        import hid
    except ImportError as exc:
        raise FatalSourceError("no hidapi binding installed (PyPI 'hidapi' or 'hid', which needs the system "
                               f"libhidapi); the WiiMote is unavailable ({exc})") from exc
    return hid


def is_wiimote(info: dict) -> bool:
    """A hidapi enumerate() entry that is a WiiMote (not a Balance Board / Wii U Pro)."""
    if info.get("vendor_id") != VENDOR_ID or info.get("product_id") not in PRODUCT_IDS:
        return False
    product = info.get("product_string") or ""
    if any(marker in product for marker in REJECTED_PRODUCTS):
        return False
    if not product:
        # Some platforms report no string; the ids are all we have.
        log.debug("HID device %r has no product string; taking it for a WiiMote by its ids", info.get("path"))
        return True
    return ACCEPTED_PRODUCT in product


def find_wiimotes(hid_module: Any = None) -> list[dict]:
    """enumerate() entries of the connected WiiMotes."""
    module = hid_module or import_hid()
    found = []
    for info in module.enumerate(VENDOR_ID, 0):
        if is_wiimote(info):
            found.append(info)
    return found


# ---------------------------------------------------------------------------------------
# Output commands accepted by WiiMoteSource.send().

# State commands (LEDs, rumble on/off) declare a `coalesce_key`: a newer one replaces a
# queued one, so a backlog (the controller was away) never replays stale states. A pulse
# expires when it is still queued after its own length: late haptic feedback is wrong.

@dataclass(frozen=True, slots=True)
class SetLeds:
    leds: int  # LED1..LED4 bits (0x10..0x80), or 1..4 for a single LED

    coalesce_key = "leds"

    def mask(self) -> int:
        return (0x10 << (self.leds - 1)) if 1 <= self.leds <= 4 else self.leds & 0xF0


@dataclass(frozen=True, slots=True)
class Rumble:
    on: bool

    coalesce_key = "rumble"


@dataclass(frozen=True, slots=True)
class RumblePulse:
    duration_s: float | None = None  # None: the source's pulse_s

    @property
    def expires_after_s(self) -> float | None:
        return self.duration_s  # None: the source's pulse_s (WiiMoteSource._command_expiry_s)


@dataclass(frozen=True, slots=True)
class RequestStatus:
    coalesce_key = "status"


class WiiMoteSource(ThreadedSource):
    """A WiiMote through hidapi; see the module docstring for the protocol it runs."""

    source_type = "hid.wiimote"
    expected_period_s = 0.01   # continuous reporting: ~100 reports/s
    watchdog_s: float | None = 3.0
    min_write_interval_s = 0.010
    records_own_writes = True  # `_output` stamps every report (init, rumble, mode re-sends)
    read_size = 64
    max_reports_per_read = 32
    #: silent this long (e.g. Linux hid-wiimote pushed its own buttons-only mode): send the
    #: reporting mode and a status request again before the watchdog reconnects
    mode_refresh_s = 1.0

    def __init__(self, name: str = "wiimote", path: bytes | None = None, serial_number: str | None = None,
                 leds: int = LED1, reporting_mode: int = IN_BUTTONS_ACCEL, sideways: bool = False,
                 pulse_s: float = 0.15, min_pulse_gap_s: float = 0.15, hid_module: Any = None) -> None:
        super().__init__(name)
        self.path = path
        self.serial_number = serial_number
        self.leds = leds & 0xF0
        self.reporting_mode = reporting_mode
        self.pulse_s = pulse_s
        self.min_pulse_gap_s = min_pulse_gap_s
        self.hid_module = hid_module
        self.parser = WiimoteParser(name, sideways)
        self.device_info: dict | None = None
        self.pulses_suppressed = 0
        self._adapter: HidAdapter | None = None
        self._rumble_hold = False
        self._pulse_until = 0.0
        self._last_pulse_end = -1e9
        self._rumble_sent = False
        self._seen_malformed = 0
        self._last_report = 0.0

    # ----- public helpers (thread-safe: they go through the outbox) --------------------
    def set_leds(self, leds: int) -> None:
        self.send(SetLeds(leds))

    def rumble(self, on: bool) -> None:
        self.send(Rumble(on))

    def pulse(self, duration_s: float | None = None) -> None:
        self.send(RumblePulse(duration_s))

    @property
    def rumbling(self) -> bool:
        return self._rumble_sent

    def _command_expiry_s(self, command: Any) -> float | None:
        if isinstance(command, RumblePulse):
            return command.duration_s if command.duration_s is not None else self.pulse_s
        return super()._command_expiry_s(command)

    def settings(self) -> dict[str, Any]:
        info = self.device_info or {}
        return {"product": info.get("product_string"), "serial": info.get("serial_number") or self.serial_number,
                "reporting_mode": self.reporting_mode, "sideways": self.parser.sideways,
                "calibration": {"zero": list(self.parser.calibration.zero),
                                "one_g": list(self.parser.calibration.one_g),
                                "from_device": self.parser.calibration.from_device}}

    # ----- connection --------------------------------------------------------------------
    def _discover(self, module: Any) -> dict:
        candidates = find_wiimotes(module)
        if self.path is not None:
            # A path the user chose is opened even if enumerate() does not list it.
            matching = [c for c in candidates if c.get("path") == self.path]
            return matching[0] if matching else {"path": self.path}
        if self.serial_number:
            candidates = [c for c in candidates if c.get("serial_number") == self.serial_number]
        if not candidates:
            raise TransportLost("no WiiMote found (pair it and press 1+2)")
        return candidates[0]

    def _connect(self) -> None:
        module = self.hid_module or import_hid()
        self.device_info = self._discover(module)
        self._adapter = HidAdapter(module, self.device_info["path"])
        log.info("%s: opened %s (%s binding)", self.name,
                 self.device_info.get("product_string") or self.device_info["path"], self._adapter.binding)
        self.parser.reset()
        self._pulse_until = 0.0
        self._rumble_sent = self._rumble_hold
        self._output(leds_report(self.leds))
        self._send_reporting_mode()
        self._output(read_memory_report(CALIBRATION_ADDRESS, CALIBRATION_SIZE))
        self._last_report = time.monotonic()

    def _disconnect(self) -> None:
        adapter, self._adapter = self._adapter, None
        if adapter is None:
            return
        try:
            # Safe state: the motor must not keep running once we let go of the device.
            self._rumble_sent = False
            self._pulse_until = 0.0
            self._output(bytes([OUT_RUMBLE, 0x00]), adapter)
        except Exception:
            log.debug("%s: could not switch rumble off", self.name, exc_info=True)
        adapter.close()
        self._publish(self.parser.release_all(time.monotonic_ns()))

    # ----- output ------------------------------------------------------------------------
    def _output(self, report: bytes, adapter: HidAdapter | None = None) -> None:
        """Write one output report, rumble bit ORed in, at least 10 ms after the last one
        (on the source's clock; every write is stamped in `write_log`)."""
        adapter = adapter or self._adapter
        if adapter is None:
            raise TransportLost(f"{self.name}: device is not open")
        while (wait := self._last_write + self.min_write_interval_s - self.clock()) > 0:
            time.sleep(wait)
        report = with_rumble(report, self._rumble_sent)
        adapter.write(report)
        self._record_write(report)

    def _send_reporting_mode(self) -> None:
        self._output(reporting_mode_report(self.reporting_mode, continuous=True))

    def _update_rumble(self, now: float) -> bool:
        """Switch the motor to what the hold and the pulse want; True when it wrote."""
        wanted = self._rumble_hold or now < self._pulse_until
        if wanted == self._rumble_sent:
            return False
        self._rumble_sent = wanted
        self._output(bytes([OUT_RUMBLE, 0x01 if wanted else 0x00]))
        if not wanted:
            self._last_pulse_end = self._last_write  # the gap counts from when the motor stopped
        return True

    def _write(self, command: Any) -> None:
        now = self.clock()
        if isinstance(command, SetLeds):
            self.leds = command.mask()
            self._output(leds_report(self.leds))
        elif isinstance(command, Rumble):
            self._rumble_hold = bool(command.on)
            self._update_rumble(now)
        elif isinstance(command, RumblePulse):
            if now < self._pulse_until or now - self._last_pulse_end < self.min_pulse_gap_s:
                self.pulses_suppressed += 1  # too soon after the last one: feedback would blur
                return
            duration = command.duration_s if command.duration_s is not None else self.pulse_s
            self._pulse_until = now + duration
            if self._update_rumble(now):
                self._pulse_until = self._last_write + duration  # the pulse lasts from when the motor started
        elif isinstance(command, RequestStatus):
            self._output(bytes([OUT_STATUS_REQUEST, 0x00]))
        elif isinstance(command, (bytes, bytearray)):
            self._output(bytes(command))
        else:
            raise TypeError(f"{self.name}: unknown WiiMote command {command!r}")

    # ----- input -------------------------------------------------------------------------
    def _read(self, timeout_s: float) -> list[Sample]:
        adapter = self._adapter
        if adapter is None:
            raise TransportLost(f"{self.name}: device is not open")
        now = self.clock()
        if self._pulse_until and now >= self._pulse_until:
            self._pulse_until = 0.0
            self._update_rumble(now)
        if self._pulse_until:  # wake up in time to end the pulse
            timeout_s = max(0.0, min(timeout_s, self._pulse_until - now))
        samples: list[Sample] = []
        timeout_ms = max(0, int(timeout_s * 1000))
        for _ in range(self.max_reports_per_read):
            report = adapter.read(self.read_size, timeout_ms)
            if not report:
                break
            self._last_report = time.monotonic()
            samples += self._handle(report, time.monotonic_ns())
            timeout_ms = 0  # take what is already queued, then return
        if time.monotonic() - self._last_report > self.mode_refresh_s:
            log.debug("%s: no reports for %.1f s; sending the reporting mode again", self.name, self.mode_refresh_s)
            self._last_report = time.monotonic()
            self._send_reporting_mode()
            self._output(bytes([OUT_STATUS_REQUEST, 0x00]))
        self.stats.malformed += self.parser.malformed - self._seen_malformed
        self._seen_malformed = self.parser.malformed
        return samples

    def _handle(self, report: bytes, t_host_ns: int) -> list[Sample]:
        self.stats.packets += 1
        decoded, samples = self.parser.parse(report, t_host_ns)
        if isinstance(decoded, StatusReport):
            # A status report halts data reports until the mode is set again.
            self._send_reporting_mode()
        elif isinstance(decoded, ReadReply):
            self._handle_read_reply(decoded)
        elif isinstance(decoded, Ack) and decoded.error:
            log.debug("%s: output report 0x%02X answered error %d", self.name, decoded.report, decoded.error)
        return samples

    def _handle_read_reply(self, reply: ReadReply) -> None:
        if reply.address not in (CALIBRATION_ADDRESS, CALIBRATION_BACKUP_ADDRESS):
            return
        try:
            if reply.error:
                raise WiimoteError(f"EEPROM read at 0x{reply.address:04X} failed with error {reply.error}")
            self.parser.calibration = parse_calibration(reply.data)
            log.info("%s: accelerometer calibration zero %s, +1 g %s", self.name,
                     self.parser.calibration.zero, self.parser.calibration.one_g)
        except WiimoteError as exc:
            if reply.address == CALIBRATION_ADDRESS:
                log.warning("%s: %s; reading the backup block", self.name, exc)
                self._output(read_memory_report(CALIBRATION_BACKUP_ADDRESS, CALIBRATION_SIZE))
            else:
                log.warning("%s: %s; using default accelerometer calibration", self.name, exc)
                self.parser.calibration = AccelCalibration()


def samples_for_button_changes(source: str, states: Iterable[tuple[int, int]]) -> list[Sample]:
    """BUTTONS samples, with edges, for a sequence of (t_host_ns, state) pairs: what a
    WiiMote would produce (for synthetic performers writing takes)."""
    parser = WiimoteParser(source)
    samples: list[Sample] = []
    for t_host_ns, state in states:
        samples += parser._button_samples(state & BUTTON_MASK, t_host_ns)
    return samples
