"""WiiMote: report parsers against devices.md vectors, and WiiMoteSource through fake HID
devices of both hidapi bindings that replay reports and record every write."""

from __future__ import annotations

import queue
import threading
import time

import pytest
from hypothesis import given, settings, strategies as st

from demoblend_addon.devices import hid_transport, wiimote, wiimote_source
from demoblend_addon.devices.sample import FLAG_UNCALIBRATED, Kind
from demoblend_addon.devices.source import SourceState

H = bytes.fromhex
CAL_BLOCK = H("828282 15 9C9C9E 38 40 3E")
STATUS = H("20 0000 02 0000 95")


# ----- parsers ----------------------------------------------------------------------------

@pytest.mark.parametrize("report, names", [("300008", ("a",)), ("301000", ("plus",)), ("300080", ("home",)),
                                           ("301F9F", ("left", "right", "down", "up", "plus",
                                                        "two", "one", "b", "a", "minus", "home"))])
def test_button_vectors(report, names):
    decoded = wiimote.decode_report(H(report))
    assert wiimote.button_names(decoded.buttons) == names


def test_accelerometer_lsbs_are_masked_out_of_buttons():
    decoded = wiimote.decode_report(H("31 4020 868AA5"))
    assert decoded.buttons == 0
    assert decoded.accel_raw == (538, 554, 660)


def test_calibration_block_and_g():
    assert wiimote.calibration_checksum(CAL_BLOCK) == 0x3E
    calibration = wiimote.parse_calibration(CAL_BLOCK)
    assert calibration.zero == (521, 521, 521) and calibration.one_g == (627, 626, 632)
    assert calibration.to_g((538, 554, 660)) == pytest.approx((0.160, 0.314, 1.252), abs=1e-3)
    assert wiimote.encode_calibration(calibration.zero, calibration.one_g) == CAL_BLOCK


def test_calibration_bad_checksum():
    with pytest.raises(wiimote.WiimoteError, match="offset 9"):
        wiimote.parse_calibration(CAL_BLOCK[:9] + b"\x3F")
    with pytest.raises(wiimote.WiimoteError, match="truncated"):
        wiimote.parse_calibration(CAL_BLOCK[:8])


def test_read_reply_vector():
    report = H("21 0000 90 0016") + CAL_BLOCK + bytes(6)
    assert len(report) == 22
    reply = wiimote.decode_report(report)
    assert (reply.size, reply.error, reply.address, reply.data) == (10, 0, 0x0016, CAL_BLOCK)


def test_status_vector():
    status = wiimote.decode_report(STATUS)
    assert status.extension and not status.battery_low and not status.ir
    assert status.battery == 0x95 and status.battery_level == pytest.approx(0x95 / 0xC8)


def test_ack_vector():
    ack = wiimote.decode_report(H("22 0000 16 00"))
    assert (ack.report, ack.error) == (0x16, 0)


def test_ir_vectors():
    assert wiimote.ir_object(H("008065")) == (512, 384, 5)
    assert wiimote.ir_object(H("FFFFFF")) is None
    report = H("33 0000 808099 008065") + b"\xff" * 9
    assert len(report) == 18
    decoded = wiimote.decode_report(report)
    assert decoded.accel_raw == (512, 512, 612)
    assert decoded.ir == ((512, 384, 5), None, None, None)
    _, samples = wiimote.WiimoteParser().parse(report, 0)
    ir = [s for s in samples if s.channel == "ir"][0]
    assert ir.data[:3] == pytest.approx((512 / 1023, 384 / 767, 5 / 15)) and ir.data[3:] == (-1.0,) * 9


@pytest.mark.parametrize("bad", ["", "31 0000 8080", "20 0000", "99 0102", "21 0000 90 0016 828282"])
def test_bad_reports_are_counted(bad):
    parser = wiimote.WiimoteParser()
    decoded, samples = parser.parse(H(bad), 0)
    assert decoded is None and samples == [] and parser.malformed == 1


@given(st.binary(max_size=40))
@settings(max_examples=300, deadline=None)
def test_random_reports_never_raise(report):
    parser = wiimote.WiimoteParser()
    parser.parse(report, 0)
    assert parser.reports + parser.malformed == 1


def test_parser_edges_and_accel_calibration_flags():
    parser = wiimote.WiimoteParser("w")
    _, first = parser.parse(wiimote.encode_accel_report(wiimote.button_bits("a"), (512, 512, 616)), 1)
    buttons, accel = first
    assert buttons.kind is Kind.BUTTONS and buttons.data == (0x0008, 0x0008, 0)
    assert accel.flags & FLAG_UNCALIBRATED and accel.data == pytest.approx((0, 0, 1.0))
    parser.calibration = wiimote.parse_calibration(CAL_BLOCK)
    _, second = parser.parse(wiimote.encode_accel_report(wiimote.button_bits("b"), (521, 521, 632)), 2)
    buttons, accel = second
    assert buttons.data == (0x0004, 0x0004, 0x0008)
    assert accel.flags == 0 and accel.data == pytest.approx((0, 0, 1.0), abs=0.01)  # y keeps only bit 1 of its LSBs
    _, third = parser.parse(wiimote.encode_accel_report(wiimote.button_bits("b"), (521, 521, 632)), 3)
    assert [s.kind for s in third] == [Kind.ACCEL]  # no change, no button sample


def test_sideways_names():
    assert wiimote.button_names(wiimote.button_bits("up"), sideways=True) == ("left",)
    assert wiimote.button_bits("left", sideways=True) == wiimote.BUTTON_BITS["up"]
    with pytest.raises(wiimote.WiimoteError):
        wiimote.button_bits("start")


def test_encode_accel_report_round_trip():
    report = wiimote.encode_accel_report(wiimote.button_bits("home", "two"), (539, 554, 662))
    decoded = wiimote.decode_report(report)
    assert decoded.buttons == wiimote.button_bits("home", "two") and decoded.accel_raw == (539, 554, 662)


def test_samples_for_button_changes():
    samples = wiimote.samples_for_button_changes("w", [(1, 8), (2, 8), (3, 0), (4, 0x1000)])
    assert [s.data for s in samples] == [(8, 8, 0), (0, 0, 8), (0x1000, 0x1000, 0)]


def test_with_rumble():
    assert wiimote.with_rumble(H("1110"), True) == H("1111")
    assert wiimote.with_rumble(H("1111"), False) == H("1110")
    assert wiimote.with_rumble(H("120431"), True) == H("120531")


# ----- fake HID devices -------------------------------------------------------------------

WIIMOTE_PATH = b"/dev/hidraw7"
ENUMERATION = [
    {"path": b"/dev/hidraw1", "vendor_id": 0x046D, "product_id": 0xC077, "product_string": "USB Mouse"},
    {"path": b"/dev/hidraw2", "vendor_id": 0x057E, "product_id": 0x0306, "product_string": "Nintendo RVL-WBC-01"},
    {"path": b"/dev/hidraw3", "vendor_id": 0x057E, "product_id": 0x0330, "product_string": "Nintendo RVL-CNT-01-UC"},
    {"path": WIIMOTE_PATH, "vendor_id": 0x057E, "product_id": 0x0330, "product_string": "Nintendo RVL-CNT-01-TR",
     "serial_number": "00:19:1d:aa:bb:cc"},
]


class FakeWiimote:
    """The controller behind both fake bindings: answers calibration reads, replays
    injected reports, records every write with its time."""

    def __init__(self, block=CAL_BLOCK, backup=CAL_BLOCK):
        self.memory = {wiimote.CALIBRATION_ADDRESS: block, wiimote.CALIBRATION_BACKUP_ADDRESS: backup}
        self.incoming: queue.Queue[bytes] = queue.Queue()
        self.writes: list[tuple[float, bytes]] = []
        self.opened = 0
        self.closed = 0
        self.blocking_reads = 0
        self.unplugged = threading.Event()
        self.lock = threading.Lock()

    def inject(self, *reports: bytes) -> None:
        for report in reports:
            self.incoming.put(bytes(report))

    def write(self, data: bytes) -> int:
        if self.unplugged.is_set():
            return -1
        data = bytes(data)
        with self.lock:
            self.writes.append((time.monotonic(), data))
        if data[0] == wiimote.OUT_READ_MEMORY:
            address = int.from_bytes(data[2:5], "big")
            size = int.from_bytes(data[5:7], "big")
            block = self.memory.get(address, bytes(size))
            self.inject(bytes([0x21, 0, 0, (size - 1) << 4, address >> 8 & 0xFF, address & 0xFF])
                        + block + bytes(16 - len(block)))
        return len(data)

    def read(self, timeout_ms: int) -> bytes | None:
        if self.unplugged.is_set():
            return None
        try:
            return self.incoming.get(timeout=timeout_ms / 1000 if timeout_ms else 0.0001)
        except queue.Empty:
            return b""

    def written(self) -> list[bytes]:
        with self.lock:
            return [w for _, w in self.writes]

    def times(self) -> list[float]:
        with self.lock:
            return [t for t, _ in self.writes]


class CythonHidModule:
    """Looks like PyPI `hidapi`: hid.device(), open_path, read(n, timeout_ms) -> list[int]."""

    def __init__(self, controllers: list[FakeWiimote]):
        self.controllers = controllers  # one per (re)connection
        module = self

        class device:  # noqa: N801 - the binding's own name
            def __init__(self):
                self.controller = None
                self.nonblocking = False

            def open_path(self, path):
                if path != WIIMOTE_PATH or not module.controllers:
                    raise OSError("open failed")
                self.controller = module.controllers[0]
                self.controller.opened += 1

            def set_nonblocking(self, value):
                self.nonblocking = bool(value)
                return 0

            def read(self, max_length, timeout_ms=0):
                if timeout_ms <= 0 and not self.nonblocking:
                    # the real binding calls hid_read(): blocks until a report comes
                    self.controller.blocking_reads += 1
                    data = self.controller.read(2000)
                else:
                    data = self.controller.read(timeout_ms)
                if data is None:
                    raise OSError("read error")
                return list(data[:max_length])

            def write(self, buff):
                return self.controller.write(bytes(buff))

            def close(self):
                if self.controller is not None:
                    self.controller.closed += 1

        self.device = device

    def enumerate(self, vendor_id=0, product_id=0):
        return [dict(e) for e in ENUMERATION if not vendor_id or e["vendor_id"] == vendor_id] if self.controllers else []


class CtypesHidModule:
    """Looks like PyPI `hid`: hid.Device(path=...), read(n, timeout=ms) -> bytes, HIDException."""

    class HIDException(Exception):
        pass

    def __init__(self, controllers: list[FakeWiimote]):
        self.controllers = controllers
        module = self

        class Device:
            def __init__(self, vid=None, pid=None, serial=None, path=None):
                if path != WIIMOTE_PATH or not module.controllers:
                    raise module.HIDException("unable to open device")
                self.controller = module.controllers[0]
                self.controller.opened += 1

            def read(self, size, timeout=None):
                data = self.controller.read(timeout or 0)
                if data is None:
                    raise module.HIDException("read error")
                return data[:size]

            def write(self, data):
                written = self.controller.write(data)
                if written < 0:
                    raise module.HIDException("write error")
                return written

            def close(self):
                self.controller.closed += 1

        self.Device = Device

    def enumerate(self, vid=0, pid=0):
        return [dict(e) for e in ENUMERATION if not vid or e["vendor_id"] == vid] if self.controllers else []


BINDINGS = [CythonHidModule, CtypesHidModule]
INIT = [H("1110"), H("120431"), H("17 00 000016 000A")]


def make_source(module, **options):
    source = wiimote_source.WiiMoteSource(hid_module=module, **options)
    source.backoff_initial_s = 0.05
    source.watchdog_s = None
    source.mode_refresh_s = 60.0  # the fakes send nothing unless told; keep write logs exact
    return source


def mode_reports(writes):
    return [w for w in writes if w[0] == wiimote.OUT_REPORTING_MODE]


@pytest.mark.parametrize("binding", BINDINGS)
def test_adapter_zero_timeout_polls_without_blocking(binding):
    controller = FakeWiimote()
    adapter = hid_transport.HidAdapter(binding([controller]), WIIMOTE_PATH)
    assert adapter.read(64, 0) == b""
    controller.inject(H("300008"))
    assert adapter.read(64, 0) == H("300008")
    assert adapter.read(64, 20) == b""
    assert controller.blocking_reads == 0  # a zero timeout polled: never the blocking hid_read()
    adapter.write(H("1110"))
    adapter.close()
    assert controller.written() == [H("1110")] and controller.closed == 1


def test_discovery_filters_by_name_with_both_bindings():
    for binding in BINDINGS:
        found = wiimote_source.find_wiimotes(binding([FakeWiimote()]))
        assert [f["path"] for f in found] == [WIIMOTE_PATH]
    is_wiimote = wiimote_source.is_wiimote
    assert is_wiimote({"vendor_id": 0x057E, "product_id": 0x0306, "product_string": "Nintendo RVL-CNT-01"})
    assert not is_wiimote({"vendor_id": 0x057E, "product_id": 0x0307, "product_string": "Nintendo RVL-CNT-01"})


@pytest.mark.parametrize("binding", BINDINGS)
def test_init_sequence_calibration_and_spacing(binding, wait_until):
    controller = FakeWiimote()
    with make_source(binding([controller])) as source:
        assert wait_until(lambda: source.parser.calibration.from_device, 3)
        assert controller.written()[:3] == INIT
        controller.inject(H("31 4020 868AA5"))
        assert wait_until(lambda: any(s.channel == "accel" for s in source.drain()), 3)
    # the source's own write schedule (its clock, stamped as each report went out) covers
    # every report the device received, and spaces them by the protocol's 10 ms
    schedule = list(source.write_log)
    assert [report for _, report in schedule] == controller.written()
    times = [t for t, _ in schedule]
    assert all(b - a >= wiimote_source.WiiMoteSource.min_write_interval_s for a, b in zip(times, times[1:])), \
        "output reports closer than 10 ms"
    assert controller.written()[-1] == H("1000")  # rumble off on close
    assert controller.closed == 1
    assert source.state is SourceState.DISCONNECTED


@pytest.mark.parametrize("binding", BINDINGS)
def test_reporting_mode_follows_every_status_report(binding, wait_until):
    controller = FakeWiimote()
    with make_source(binding([controller])) as source:
        assert wait_until(lambda: source.parser.calibration.from_device, 3)
        for _ in range(3):
            controller.inject(STATUS, H("300000"))
        battery = []
        assert wait_until(lambda: battery.extend(s for s in source.drain() if s.channel == "battery")
                          or len(battery) == 3, 3)
        assert battery[0].data[0] == pytest.approx(0x95 / 0xC8)
        assert wait_until(lambda: len(mode_reports(controller.written())) == 4, 3)
    writes = controller.written()
    for index, report in enumerate(writes):
        if report[0] == wiimote.OUT_REPORTING_MODE:
            assert report == H("120431")
    assert len(mode_reports(writes)) == 1 + 3


@pytest.mark.parametrize("binding", BINDINGS)
def test_rumble_rides_on_every_report(binding, wait_until):
    controller = FakeWiimote()
    with make_source(binding([controller])) as source:
        assert wait_until(lambda: len(controller.written()) >= 3, 3)
        source.rumble(True)
        source.set_leds(wiimote.LED2 | wiimote.LED3)
        # (LED states queued together coalesce to the newest: let the first go out)
        assert wait_until(lambda: H("1161") in controller.written(), 3)
        source.set_leds(1)
        assert wait_until(lambda: H("1111") in controller.written(), 3)
        controller.inject(STATUS)
        assert wait_until(lambda: H("120531") in controller.written(), 3)
        start = len(controller.written())
        source.rumble(False)
        source.set_leds(1)
        assert wait_until(lambda: controller.written()[-1:] == [H("1110")], 3)
    writes = controller.written()
    on = writes.index(H("1001"))
    off = writes.index(H("1000"), on)
    assert writes[on + 1:off] == [H("1161"), H("1111"), H("120531")]
    assert all(w[1] & 1 for w in writes[on:off])
    assert writes[start:] == [H("1000"), H("1110"), H("1000")]


@pytest.mark.parametrize("binding", BINDINGS)
def test_rumble_off_on_close_while_rumbling(binding, wait_until):
    controller = FakeWiimote()
    source = make_source(binding([controller]))
    source.start()
    try:
        assert wait_until(lambda: len(controller.written()) >= 3, 3)
        source.rumble(True)
        assert wait_until(lambda: H("1001") in controller.written(), 3)
    finally:
        source.close()
    assert controller.written()[-1] == H("1000")
    assert not source.running


def test_pulses_are_timed_and_spaced(wait_until):
    controller = FakeWiimote()
    with make_source(CythonHidModule([controller]), pulse_s=0.15, min_pulse_gap_s=0.2) as source:
        assert wait_until(lambda: len(controller.written()) >= 3, 3)
        source.pulse()
        source.pulse()  # while the first is running: suppressed
        assert wait_until(lambda: H("1000") in controller.written(), 3)
        source.pulse()  # inside the minimum gap: suppressed
        assert wait_until(lambda: source.pulses_suppressed == 2, 3)
        time.sleep(0.25)
        source.pulse()
        assert wait_until(lambda: controller.written().count(H("1000")) == 2, 3)
    schedule = list(source.write_log)  # the source's clock, stamped as each report went out
    assert [report for _, report in schedule] == controller.written()
    ons = [t for t, w in schedule if w == H("1001")]
    offs = [t for t, w in schedule if w == H("1000")]
    assert len(ons) == 2
    assert offs[0] - ons[0] >= 0.15  # the pulse lasts pulse_s from when the motor started
    assert ons[1] - offs[0] >= 0.2   # and the next waits min_pulse_gap_s after it stopped


@pytest.mark.parametrize("binding", BINDINGS)
def test_commands_queued_while_away_keep_only_the_newest_state_and_drop_stale_pulses(binding, wait_until):
    controller = FakeWiimote()
    module = binding([])  # no controller yet: the source keeps failing to connect
    source = make_source(module, pulse_s=0.05)
    source.start()
    try:
        assert source.wait_state([SourceState.ERROR], 3)
        source.rumble(True)
        source.set_leds(2)
        source.pulse()
        source.rumble(False)  # must win over the rumble(True) queued before it
        source.set_leds(3)
        time.sleep(0.1)       # longer than the pulse: it would come far too late now
        module.controllers[:] = [controller]
        assert wait_until(lambda: source.state in (SourceState.STALE, SourceState.STREAMING), 5)
        assert wait_until(lambda: H("1140") in controller.written(), 3)
        assert wait_until(lambda: source.stats.send_expired == 1, 3)
    finally:
        source.close()
    writes = controller.written()
    assert writes[:3] == INIT
    assert writes[3:] == [H("1140"), H("1000")]  # LED 3 only; no rumble on, no late pulse; off on close
    assert source.stats.send_coalesced == 2 and source.stats.send_dropped == 0


def test_a_full_outbox_never_drops_a_rumble_off():
    source = wiimote_source.WiiMoteSource(hid_module=CythonHidModule([]))
    source.rumble(True)
    source.rumble(False)
    for _ in range(source.outbox_maxlen + 10):
        source.send(H("1500"))
    commands = []
    while (command := source._pop_command()) is not None:
        commands.append(command)
    assert wiimote_source.Rumble(False) in commands and wiimote_source.Rumble(True) not in commands
    assert len(commands) == source.outbox_maxlen


def test_calibration_backup_then_defaults(wait_until):
    bad = CAL_BLOCK[:9] + b"\x00"
    backup = wiimote.encode_calibration((500, 510, 520), (600, 610, 620))
    controller = FakeWiimote(block=bad, backup=backup)
    with make_source(CythonHidModule([controller])) as source:
        assert wait_until(lambda: source.parser.calibration.from_device, 3)
        assert source.parser.calibration.zero == (500, 510, 520)
        assert H("17 00 000020 000A") in controller.written()
    controller = FakeWiimote(block=bad, backup=bad)
    with make_source(CythonHidModule([controller])) as source:
        assert wait_until(lambda: H("17 00 000020 000A") in controller.written(), 3)
        time.sleep(0.1)
        assert source.parser.calibration == wiimote.AccelCalibration()


@pytest.mark.parametrize("binding", BINDINGS)
def test_button_edges_are_never_dropped(binding, wait_until):
    controller = FakeWiimote()
    states = [wiimote.button_bits(*names) for names in
              (["a"], [], ["b"], ["a", "b"], ["home"], [], ["one"], ["one", "two"], [])] * 20
    with make_source(binding([controller])) as source:
        assert wait_until(lambda: source.parser.calibration.from_device, 3)
        source.drain()
        for state in states:
            controller.inject(wiimote.encode_accel_report(state, (512, 512, 616)))
        edges = []
        assert wait_until(lambda: edges.extend(s for s in source.drain(newest_only=True)
                                              if s.kind is Kind.BUTTONS) or len(edges) >= len(states), 5)
    previous = 0
    for sample, state in zip(edges, states):
        assert sample.data == (state, state & ~previous, previous & ~state)
        previous = state


@pytest.mark.parametrize("binding", BINDINGS)
def test_unplug_reconnects_reruns_init_and_releases_buttons(binding, wait_until):
    first, second = FakeWiimote(), FakeWiimote()
    module = binding([first])
    with make_source(module) as source:
        assert wait_until(lambda: source.parser.calibration.from_device, 3)
        first.inject(H("300008"))
        assert wait_until(lambda: source.parser.buttons == 0x0008, 3)
        source.rumble(True)
        assert wait_until(lambda: H("1001") in first.written(), 3)
        first.unplugged.set()
        module.controllers[:] = []
        assert wait_until(lambda: source.state is SourceState.ERROR, 3)
        module.controllers[:] = [second]
        assert wait_until(lambda: source.stats.reconnects == 1 and len(second.written()) >= 3, 5)
        # the rumble flag survives the reconnect and rides on the init reports
        assert second.written()[:3] == [H("1111"), H("120531"), H("17 01 000016 000A")]
        buttons = [s for s in source.drain() if s.kind is Kind.BUTTONS]
        assert [b.data for b in buttons] == [(8, 8, 0), (0, 0, 8)]
    assert second.written()[-1] == H("1000")
    assert first.closed == 1 and second.closed == 1


def test_no_binding_installed_is_a_clear_error(monkeypatch):
    import builtins
    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "hid":
            raise ImportError("No module named 'hid'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    source = wiimote_source.WiiMoteSource()
    source.start()
    try:
        assert source.wait_state([SourceState.ERROR], 3)
        assert "hidapi" in source.state_reason
    finally:
        source.close()


def test_silence_resends_mode_then_watchdog_reconnects(wait_until):
    controller = FakeWiimote()
    source = make_source(CythonHidModule([controller]))
    source.mode_refresh_s = 0.15
    source.watchdog_s = 0.5
    with source:
        assert wait_until(lambda: H("1500") in controller.written(), 3)
        assert mode_reports(controller.written())[:2] == [H("120431")] * 2
        assert wait_until(lambda: source.stats.reconnects >= 1, 5)
        assert controller.written().count(H("1110")) >= 2  # init ran again
