"""`WiiMoteSource`: a WiiMote found and run over HID -- discovery, LEDs, rumble, reporting mode, calibration read.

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
`hid.device()`; PyPI `hid`, ctypes: `hid.Device(path=...)`) behind
:class:`~.hid_transport.HidAdapter`. The reports themselves are parsed in :mod:`.wiimote`.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from typing import Any

from .hid_transport import HidAdapter, import_hid
from .sample import Sample
from .source import ThreadedSource, TransportLost
from .wiimote import (
    ACCEPTED_PRODUCT, CALIBRATION_ADDRESS, CALIBRATION_BACKUP_ADDRESS, CALIBRATION_SIZE, IN_BUTTONS_ACCEL,
    LED1, OUT_RUMBLE, OUT_STATUS_REQUEST, PRODUCT_IDS, REJECTED_PRODUCTS, VENDOR_ID, AccelCalibration, Ack,
    ReadReply, StatusReport, WiimoteError, WiimoteParser, leds_report, parse_calibration, read_memory_report,
    reporting_mode_report, with_rumble,
)

log = logging.getLogger(__name__)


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
