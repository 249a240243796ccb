"""Serial-port sources (pyserial): the MDV1 IMU vest, a BNO08x in UART-RVC mode, and data
gloves (5DT Data Glove 5 or CSV flex sensors).

Each source opens its port in the reader thread, runs the device's initialisation on every
(re)connect, reads with a timeout and hands the bytes to its parser. A lost port
(SerialException / OSError, e.g. the USB adapter unplugged or a pty's master closed) makes
the base class back off (0.5 s -> 5 s) and reconnect; the port name is resolved again each
time, so `port` may be a callable or a stable symlink (`/dev/serial/by-id/...`) that a
re-plugged adapter re-points.
"""

from __future__ import annotations

import logging
import time
from typing import Any, Callable, Mapping, Sequence

from . import bno08x, glove, mdv1
from .device_clock import DeviceClock
from .source import FatalSourceError, ThreadedSource, TransportLost

log = logging.getLogger(__name__)

PortSpec = str | Callable[[], str]


def _import_serial():
    try:
        import serial  # pyserial
    except ImportError as exc:  # a clear message instead of a reconnect loop
        raise FatalSourceError("pyserial is not installed; serial devices are unavailable") from exc
    return serial


class SerialSource(ThreadedSource):
    """Base of the serial sources: port handling, reading, writing, stats bookkeeping.

    Subclasses set `source_type`, build `self.parser` (with `feed(chunk, t_host_ns)`,
    `reset()` and a `stats` with `frames`, `malformed` and optionally `seq_gaps`) and may
    override `_initialise()` for their handshake.
    """

    source_type = "serial"
    default_baudrate = 115200
    read_chunk = 4096

    def __init__(self, name: str, port: PortSpec, baudrate: int | None = None, **serial_options: Any) -> None:
        super().__init__(name)
        self.port = port
        self.baudrate = baudrate or self.default_baudrate
        self.serial_options = serial_options
        self._serial = None
        self._serial_timeout: float | None = None
        self._seen_malformed = 0
        self._seen_gaps = 0
        self._seen_frames = 0
        self.port_name: str | None = None  # the name last opened
        self.parser: Any = None

    # ----- settings --------------------------------------------------------------------
    def resolve_port(self) -> str:
        port = self.port() if callable(self.port) else self.port
        if not port:
            raise TransportLost(f"{self.name}: no serial port configured")
        return str(port)

    def settings(self) -> dict[str, Any]:
        port = self.port if isinstance(self.port, str) else self.port_name
        return {"port": port, "baudrate": self.baudrate}

    # ----- ThreadedSource hooks --------------------------------------------------------
    def _connect(self) -> None:
        serial = _import_serial()
        port = self.resolve_port()
        self.port_name = port
        self._serial_timeout = self.read_timeout_s
        try:
            self._serial = serial.serial_for_url(port, baudrate=self.baudrate, timeout=self.read_timeout_s,
                                                 write_timeout=1.0, **self.serial_options)
        except ValueError as exc:  # bad baud rate / option: retrying cannot help
            raise FatalSourceError(f"{self.name}: cannot open {port}: {exc}") from exc
        log.info("%s: opened %s at %d baud", self.name, port, self.baudrate)
        # Bytes queued before we opened are from an unknown point in the stream.
        self._serial.reset_input_buffer()
        self._reset_parser()
        self._initialise()

    def _reset_parser(self) -> None:
        self.parser.reset()
        self._sync_stats()

    def _initialise(self) -> None:
        """Device handshake after every (re)connect; nothing by default."""

    def _read_bytes(self, timeout_s: float) -> bytes:
        port = self._serial
        if port is None:
            raise TransportLost(f"{self.name}: port is not open")
        if timeout_s != self._serial_timeout:
            port.timeout = timeout_s
            self._serial_timeout = timeout_s
        data = port.read(port.in_waiting or 1)
        if data:
            waiting = port.in_waiting
            if waiting:
                data += port.read(min(waiting, self.read_chunk))
        return data

    def _read(self, timeout_s: float) -> list:
        data = self._read_bytes(timeout_s)
        if not data:
            return []
        samples = self.parser.feed(data, time.monotonic_ns())
        self._sync_stats()
        return samples

    def _sync_stats(self) -> None:
        """Carry the parser's counters into the source's stats (they only grow)."""
        parser_stats = self.parser.stats
        self.stats.malformed += parser_stats.malformed - self._seen_malformed
        self._seen_malformed = parser_stats.malformed
        gaps = getattr(parser_stats, "seq_gaps", 0)
        self.stats.gaps += gaps - self._seen_gaps
        self._seen_gaps = gaps
        self.stats.packets += parser_stats.frames - self._seen_frames
        self._seen_frames = parser_stats.frames

    def _write(self, command: Any) -> None:
        if isinstance(command, str):
            command = command.encode("ascii")
        if not isinstance(command, (bytes, bytearray, memoryview)):
            raise TypeError(f"{self.name}: serial commands are bytes, not {type(command).__name__}")
        self._write_now(bytes(command))

    def _write_now(self, data: bytes) -> None:
        port = self._serial
        if port is None:
            raise TransportLost(f"{self.name}: port is not open")
        port.write(data)
        port.flush()

    def _disconnect(self) -> None:
        port, self._serial = self._serial, None
        if port is not None:
            try:
                port.close()
            except Exception:  # closing a port whose device vanished may fail; it is gone anyway
                log.debug("%s: error closing %s", self.name, self.port_name, exc_info=True)

    # ----- handshake helpers -----------------------------------------------------------
    def _read_until(self, predicate: Callable[[bytes], int], timeout_s: float, what: str) -> bytes:
        """Read until `predicate(buffer)` returns the length of a complete answer (> 0);
        return the buffer up to it and hand any bytes after it to the parser."""
        deadline = time.monotonic() + timeout_s
        buffer = b""
        while time.monotonic() < deadline and not self._stop_event.is_set():
            buffer += self._read_bytes(min(self.read_timeout_s, max(0.001, deadline - time.monotonic())))
            end = predicate(buffer)
            if end > 0:
                rest = buffer[end:]
                if rest:
                    self._publish(self.parser.feed(rest, time.monotonic_ns()))
                    self._sync_stats()
                return buffer[:end]
        raise TransportLost(f"{self.name}: no {what} from {self.port_name} within {timeout_s:.1f} s")


class VestSource(SerialSource):
    """An MDV1 IMU vest (devices.md §3): COBS + CRC-16 bundles of sensor quaternions.

    `body_parts` maps sensor ids to channels (default `mdv1.DEFAULT_BODY_PARTS`);
    `calibration` is the heading-reset / yaw-drift hook (`mdv1.HeadingCalibration`).
    The vest's microsecond clock is mapped to host time with a windowed minimum.
    `init_commands` are written after every connect (e.g. a firmware's "start" byte).
    """

    source_type = "serial.mdv1"
    default_baudrate = 115200
    expected_period_s = 0.01

    def __init__(self, name: str = "vest", port: PortSpec = "", baudrate: int | None = None,
                 body_parts: Mapping[int, str] | None = None,
                 calibration: mdv1.HeadingCalibration | None = None,
                 init_commands: Sequence[bytes] = (), **serial_options: Any) -> None:
        super().__init__(name, port, baudrate, **serial_options)
        self.clock = DeviceClock(window_s=5.0, wrap_s=2 ** 32 / 1e6)
        self.parser = mdv1.Mdv1Parser(name, body_parts, calibration, clock=self.clock)
        self.init_commands = tuple(init_commands)

    @property
    def calibration(self) -> mdv1.HeadingCalibration:
        return self.parser.calibration

    def reset_heading(self, reference_channel: str = "spine", forward_yaw: float = 0.0) -> float:
        """Yaw reset from the newest orientation of `reference_channel` (any thread; bind it
        to a controller button). Raises LookupError when that channel has sent nothing."""
        sample = self.last_pose(reference_channel)
        if sample is None:
            raise LookupError(f"{self.name}: no orientation from {reference_channel!r} yet")
        return self.calibration.reset_heading(sample.data, forward_yaw, already_corrected=True)

    def settings(self) -> dict[str, Any]:
        return {**super().settings(), "protocol": "MDV1", "yaw_offset": self.calibration.yaw_offset,
                "body_parts": {str(k): v for k, v in self.parser.body_parts.items()}}

    def _initialise(self) -> None:
        for command in self.init_commands:
            self._write_now(command)


class Bno08xRvcSource(SerialSource):
    """A BNO08x IMU in UART-RVC mode: 100 Hz orientation + acceleration on one channel."""

    source_type = "serial.bno08x_rvc"
    default_baudrate = bno08x.BAUD_RATE
    expected_period_s = bno08x.FRAME_PERIOD_S

    def __init__(self, name: str = "bno08x", port: PortSpec = "", channel: str = "imu",
                 angle_order: tuple[str, str, str] = bno08x.ORDER_ARDUINO, yaw_sign: int = 1,
                 calibration: mdv1.HeadingCalibration | None = None,
                 baudrate: int | None = None, **serial_options: Any) -> None:
        super().__init__(name, port, baudrate, **serial_options)
        self.parser = bno08x.Bno08xRvcParser(name, channel, angle_order, yaw_sign, calibration)

    def settings(self) -> dict[str, Any]:
        return {**super().settings(), "protocol": "BNO08x UART-RVC", "channel": self.parser.channel,
                "angle_order": list(self.parser.angle_order), "yaw_sign": self.parser.yaw_sign}


class FiveDtGloveSource(SerialSource):
    """A 5DT Data Glove 5 on a serial port.

    On every connect: `A` (reset, expects 0x55), `G` (info: hand, tilt sensors), then `D`
    (streaming) or, with `mode="poll"`, one `C` per record. `send_only=True` is the
    wireless kit (9600 baud, it streams and cannot be commanded). `hand` ("R"/"L")
    overrides the hand the glove reports.
    """

    source_type = "serial.5dt"
    default_baudrate = glove.BAUD_WIRED
    expected_period_s = None  # a polled or slow glove must not flap to STALE
    handshake_timeout_s = 1.0

    def __init__(self, name: str = "glove", port: PortSpec = "", hand: str | None = None,
                 mode: str = "stream", send_only: bool = False,
                 calibration: glove.FingerCalibration | None = None,
                 baudrate: int | None = None, **serial_options: Any) -> None:
        if mode not in ("stream", "poll"):
            raise ValueError(f"5DT glove mode must be 'stream' or 'poll', not {mode!r}")
        if hand not in (None, "R", "L"):
            raise ValueError(f"hand must be 'R', 'L' or None, not {hand!r}")
        if send_only and baudrate is None:
            baudrate = glove.BAUD_WIRELESS
        super().__init__(name, port, baudrate, **serial_options)
        self.hand = hand
        self.mode = "stream" if send_only else mode
        self.send_only = send_only
        self.info: glove.GloveInfo | None = None
        channel = f"glove.{hand or 'R'}"
        self.parser = glove.FiveDtParser(name, channel, calibration or glove.FingerCalibration())

    @property
    def calibration(self) -> glove.FingerCalibration:
        return self.parser.calibration

    def settings(self) -> dict[str, Any]:
        return {**super().settings(), "protocol": "5DT Data Glove 5", "mode": self.mode,
                "send_only": self.send_only, "channel": self.parser.channel,
                "calibration": self.parser.calibration.to_dict()}

    def _initialise(self) -> None:
        if self.send_only:
            return
        self._write_now(glove.CMD_RESET)
        self._read_until(lambda b: b.find(bytes([glove.RESET_ACK])) + 1, self.handshake_timeout_s, "reset answer (0x55)")

        def info_end(buffer: bytes) -> int:
            start = buffer.find(b"BR")
            return start + glove.INFO_SIZE if start >= 0 and len(buffer) >= start + glove.INFO_SIZE else 0

        self._write_now(glove.CMD_INFO)
        answer = self._read_until(info_end, self.handshake_timeout_s, "info block")
        self.info = glove.parse_info(answer[answer.find(b"BR"):])
        self.parser.has_tilt = self.info.has_tilt
        if self.hand is None:
            self.parser.channel = self.info.channel
        log.info("%s: 5DT glove, %s hand%s", self.name, "right" if self.info.right_hand else "left",
                 ", tilt sensors" if self.info.has_tilt else "")
        self.parser.reset()
        self._write_now(glove.CMD_STREAM if self.mode == "stream" else glove.CMD_POLL)

    def _read(self, timeout_s: float) -> list:
        samples = super()._read(timeout_s)
        if self.mode == "poll" and (samples or not self.parser.pending_bytes):
            # Ask for the next record once the previous one arrived (or nothing is pending).
            self._write_now(glove.CMD_POLL)
        return samples


class CsvGloveSource(SerialSource):
    """A DIY flex-sensor glove printing `v0,v1,...` lines."""

    source_type = "serial.csv_glove"
    default_baudrate = 115200
    expected_period_s = None

    def __init__(self, name: str = "glove", port: PortSpec = "", channel: str = "glove.R",
                 calibration: glove.FingerCalibration | None = None, max_values: int = 10,
                 baudrate: int | None = None, **serial_options: Any) -> None:
        super().__init__(name, port, baudrate, **serial_options)
        self.parser = glove.CsvFlexParser(name, channel, calibration or glove.FingerCalibration(), max_values)

    @property
    def calibration(self) -> glove.FingerCalibration:
        return self.parser.calibration

    def settings(self) -> dict[str, Any]:
        return {**super().settings(), "protocol": "CSV", "channel": self.parser.channel,
                "calibration": self.parser.calibration.to_dict()}

    def _reset_parser(self) -> None:
        super()._reset_parser()
        # The first line after opening may be the tail of one sent before: skip to its end.
        self.parser.skip_partial_line()
