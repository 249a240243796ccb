"""Serial sources over REAL pseudo-terminal pairs opened by pyserial.

The test holds the master end and plays the device; unplugging is closing the master,
re-plugging is a new pty that the port's symlink (or callable) now resolves to.
"""

from __future__ import annotations

import os
import select
import threading
import time
import tty

import pytest

from demoblend_addon.devices import bno08x, glove, mdv1
from demoblend_addon.devices.sample import FLAG_STALE, Kind
from demoblend_addon.devices.serial_sources import (
    Bno08xRvcSource, CsvGloveSource, FiveDtGloveSource, VestSource,
)
from demoblend_addon.devices.source import SourceState

CONNECTED = (SourceState.STALE, SourceState.STREAMING)


def open_fds() -> set[str]:
    found = set()
    for name in os.listdir("/proc/self/fd"):
        try:
            found.add(f"{name}->{os.readlink(os.path.join('/proc/self/fd', name))}")
        except OSError:
            pass
    return found


@pytest.fixture(autouse=True)
def no_leftover_fds():
    before = open_fds()
    yield
    deadline = time.monotonic() + 2
    while open_fds() - before and time.monotonic() < deadline:
        time.sleep(0.02)
    leftover = {fd for fd in open_fds() - before if "/dev/pts" in fd or "ptmx" in fd}
    assert not leftover, f"file descriptors left open: {leftover}"


class Pty:
    """One pseudo-terminal pair; the test is the device on the master side."""

    def __init__(self):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo, no CR/LF translation even before pyserial opens it
        self.path = os.ttyname(self.slave)
        self.closed = False

    def write(self, data: bytes) -> None:
        os.write(self.master, data)

    def read(self, timeout_s: float) -> bytes:
        ready, _, _ = select.select([self.master], [], [], timeout_s)
        if not ready:
            return b""
        try:
            return os.read(self.master, 4096)
        except OSError:
            return b""

    def unplug(self) -> None:
        if not self.closed:
            self.closed = True
            os.close(self.master)
            os.close(self.slave)


@pytest.fixture
def ptys():
    made: list[Pty] = []

    def make() -> Pty:
        made.append(Pty())
        return made[-1]

    yield make
    for pty in made:
        pty.unplug()


@pytest.fixture
def port_link(tmp_path):
    """A stable port name, like /dev/serial/by-id/..., re-pointed at each new pty."""
    link = tmp_path / "ttyVEST"

    def point(pty: Pty) -> str:
        tmp = tmp_path / "ttyVEST.new"
        if tmp.is_symlink():
            tmp.unlink()
        tmp.symlink_to(pty.path)
        os.replace(tmp, link)
        return str(link)

    return point


def collect(source, predicate, timeout_s=3.0, newest_only=False):
    """Drain until `predicate(samples)` holds; returns all drained samples."""
    samples = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        samples += source.drain(newest_only=newest_only)
        if predicate(samples):
            return samples
        time.sleep(0.01)
    return samples


def fast(source):
    source.backoff_initial_s = 0.05
    source.backoff_max_s = 0.2
    return source


def bundle(seq, count=5, t_dev_us=None):
    return mdv1.encode(mdv1.ImuBundle(seq, seq * 10_000 if t_dev_us is None else t_dev_us,
                                      tuple(mdv1.SensorReading(i, (1.0, 0.0, 0.0, 0.0)) for i in range(count))))


# ----- vest ------------------------------------------------------------------------------

def test_vest_streams_counts_and_survives_unplug(ptys, port_link):
    first = ptys()
    source = fast(VestSource(port=port_link(first)))
    source.start()
    try:
        assert source.wait_state(CONNECTED, 3), source.state_reason
        arrival = time.monotonic_ns()
        first.write(b"".join(bundle(s) for s in range(1, 4)))
        samples = collect(source, lambda s: len([x for x in s if x.flags == 0]) >= 15)
        live = [s for s in samples if s.flags == 0]
        assert len(live) == 15 and {s.channel for s in live} >= {"spine", "head", "forearm.L"}
        assert all(s.kind is Kind.ORIENTATION and s.t_device is not None for s in live)
        assert all(arrival <= s.t_host_ns <= time.monotonic_ns() for s in live)
        # a corrupted frame and a gap of two bundles
        damaged = bytearray(bundle(4))
        damaged[12] = 0x41 if damaged[12] != 0x41 else 0x42  # never 0x00: that would split it in two
        first.write(bytes(damaged) + bundle(7))
        assert collect(source, lambda s: any(x.seq == 7 for x in s))
        assert source.stats.malformed == 1 and source.stats.gaps == 3
        assert source.stats.packets == 4

        first.unplug()
        assert source.wait_state([SourceState.ERROR], 3)
        assert "lost" in source.state_reason or "cannot connect" in source.state_reason
        second = ptys()
        port_link(second)
        assert source.wait_state(CONNECTED, 5), source.state_reason
        assert source.stats.reconnects == 1
        second.write(bundle(100))
        assert collect(source, lambda s: any(x.seq == 100 for x in s))
        assert source.state is SourceState.STREAMING or source.state is SourceState.STALE
        # output goes to the device
        source.send(b"\x01go")
        assert second.read(2.0) == b"\x01go"
    finally:
        source.close()
    assert not source.running and source.state is SourceState.DISCONNECTED


def test_vest_init_commands_and_heading_reset(ptys):
    pty = ptys()
    source = fast(VestSource(port=pty.path, init_commands=[b"S"]))
    with source:
        assert source.wait_state(CONNECTED, 3)
        assert pty.read(2.0) == b"S"
        with pytest.raises(LookupError):
            source.reset_heading()
        turned = (0.8191520442889918, 0.0, 0.0, 0.573576436351046)  # 70 deg about Z
        pty.write(mdv1.encode(mdv1.ImuBundle(1, 0, (mdv1.SensorReading(0, turned),))))
        assert collect(source, lambda s: any(x.channel == "spine" for x in s))
        assert source.reset_heading() == pytest.approx(-1.2217, abs=1e-3)
        pty.write(mdv1.encode(mdv1.ImuBundle(2, 10_000, (mdv1.SensorReading(0, turned),))))
        samples = collect(source, lambda s: any(x.channel == "spine" and x.seq == 2 for x in s))
        spine = [s for s in samples if s.channel == "spine" and s.seq == 2][0]
        assert mdv1.heading_of(spine.data) == pytest.approx(0.0, abs=1e-3)
    assert source.describe()["settings"]["port"] == pty.path


def test_missing_port_retries_with_backoff(tmp_path):
    source = fast(VestSource(port=str(tmp_path / "nothing-here")))
    with source:
        assert source.wait_state([SourceState.ERROR], 3)
        time.sleep(0.3)
        assert source.stats.connect_failures >= 2
        assert "nothing-here" in source.state_reason


# ----- BNO08x ------------------------------------------------------------------------------

VECTOR = bytes.fromhex("AAAA 2A 2823 3EFE CE04 0F00 ECFF E803 000000 68".replace(" ", ""))


def rvc(index):
    return bno08x.encode_frame(bno08x.RvcReading(index, 90.0, -4.5, 12.3, (15, -20, 1000)))


def test_bno08x_over_pty_with_port_callable(ptys):
    current = [ptys()]
    source = fast(Bno08xRvcSource(port=lambda: current[0].path, channel="head"))
    with source:
        assert source.wait_state(CONNECTED, 3)
        current[0].write(b"\x55\xaa" + VECTOR[:9])
        current[0].write(VECTOR[9:] + rvc(43))
        samples = collect(source, lambda s: len([x for x in s if x.kind is Kind.ACCEL and not x.flags]) >= 2)
        accel = [s for s in samples if s.kind is Kind.ACCEL and not s.flags]
        assert accel[0].data == pytest.approx((0.015, -0.02, 1.0)) and accel[0].channel == "head"
        assert [s.seq for s in samples if s.kind is Kind.ORIENTATION and not s.flags] == [42, 43]
        current[0].unplug()
        assert source.wait_state([SourceState.ERROR], 3)
        current[0] = ptys()
        assert source.wait_state(CONNECTED, 5), source.state_reason
        current[0].write(rvc(50))
        assert collect(source, lambda s: any(x.seq == 50 for x in s))
        assert source.stats.reconnects == 1 and source.stats.malformed == 0


def test_bno08x_newest_only_drain_keeps_orientation_and_accel(ptys):
    # one channel, two kinds per frame: a newest-only drain must keep the newest of each
    pty = ptys()
    source = fast(Bno08xRvcSource(port=pty.path, channel="head"))
    source.expected_period_s = None  # no STALE hold: only the frames themselves are queued
    with source:
        assert source.wait_state(CONNECTED, 3)
        pty.write(b"".join(rvc(i) for i in range(5)))
        deadline = time.monotonic() + 3
        while source.stats.received < 10 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert source.stats.received == 10
        got = source.drain(newest_only=True)
    assert sorted((s.kind.value, s.seq) for s in got) == [("accel", 4), ("orientation", 4)]
    assert source.stats.coalesced == 8
    assert source.last_pose("head").kind is Kind.ORIENTATION
    assert source.last_pose("head", kind=Kind.ACCEL).data == pytest.approx((0.015, -0.02, 1.0))


def test_bno08x_stale_hold_republishes_orientation_and_accel(ptys):
    pty = ptys()
    source = fast(Bno08xRvcSource(port=pty.path, channel="head"))
    with source:
        assert source.wait_state(CONNECTED, 3)
        pty.write(rvc(7))
        assert source.wait_state([SourceState.STREAMING], 3)
        assert source.wait_state([SourceState.STALE], 3)
        samples = collect(source, lambda s: len([x for x in s if x.flags & FLAG_STALE]) >= 2)
    live = {s.kind: s for s in samples if not s.flags & FLAG_STALE}
    held = [s for s in samples if s.flags & FLAG_STALE]
    assert sorted(s.kind.value for s in held) == ["accel", "orientation"]
    for sample in held:  # the last value of each kind, not the accel twice
        assert sample.data == live[sample.kind].data and sample.seq == 7


# ----- 5DT glove -----------------------------------------------------------------------------

class FiveDtSimulator:
    """A 5DT Data Glove 5 on the master side of a pty: answers A, G, C; streams after D."""

    def __init__(self, pty: Pty, right_hand=False, fingers=(10, 60, 110, 160, 210), answer=True):
        self.pty = pty
        self.right_hand = right_hand
        self.fingers = list(fingers)
        self.answer = answer
        self.commands: list[bytes] = []
        self.streaming = False
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="fake-5dt", daemon=True)
        self._thread.start()

    def record(self) -> bytes:
        return glove.encode_record(self.fingers, trailer=0x40) + b"\x55"

    def _run(self):
        next_record = time.monotonic()
        while not self._stop.is_set() and not self.pty.closed:
            data = self.pty.read(0.005)
            for byte in data:
                command = bytes([byte])
                self.commands.append(command)
                if not self.answer:
                    continue
                if command == glove.CMD_RESET:
                    self.streaming = False
                    self.pty.write(bytes([glove.RESET_ACK]))
                elif command == glove.CMD_INFO:
                    self.pty.write(glove.encode_info(self.right_hand))
                elif command == glove.CMD_POLL:
                    self.pty.write(self.record())
                elif command == glove.CMD_STREAM:
                    self.streaming = True
            if self.streaming and time.monotonic() >= next_record:
                next_record = time.monotonic() + 0.01
                try:
                    self.pty.write(self.record())
                except OSError:
                    return

    def stop(self):
        self._stop.set()
        self._thread.join(2)


@pytest.fixture
def simulators():
    made = []

    def make(*args, **kwargs):
        made.append(FiveDtSimulator(*args, **kwargs))
        return made[-1]

    yield make
    for simulator in made:
        simulator.stop()


def test_5dt_handshake_stream_calibrate_and_reconnect(ptys, port_link, simulators):
    first = ptys()
    glove_device = simulators(first, right_hand=False)
    source = fast(FiveDtGloveSource(port=port_link(first)))
    with source:
        samples = collect(source, lambda s: len(s) >= 3)
        assert glove_device.commands[:3] == [b"A", b"G", b"D"]
        assert source.info is not None and not source.info.right_hand
        assert samples[0].channel == "glove.L" and samples[0].kind is Kind.SCALARS
        assert samples[0].data == pytest.approx(tuple(v / 255 for v in (10, 60, 110, 160, 210)))
        # open hand now; then a fist
        source.calibration.capture_open(source.parser.recent_raw(3))
        glove_device.fingers = [200, 250, 250, 250, 250]
        time.sleep(0.1)
        source.calibration.capture_fist(source.parser.recent_raw(3))
        glove_device.fingers = [105, 60, 250, 255, 0]

        def is_new_pose(sample):
            return sample.flags == 0 and sample.data[4] == 0.0

        calibrated = [s for s in collect(source, lambda s: any(map(is_new_pose, s))) if is_new_pose(s)][-1]
        assert calibrated.data == pytest.approx((0.5, 0.0, 1.0, 1.0, 0.0))
        assert source.stats.malformed == 0

        glove_device.stop()
        first.unplug()
        assert source.wait_state([SourceState.ERROR], 3)
        second = ptys()
        replug = simulators(second, right_hand=False, fingers=(0, 0, 0, 0, 0))
        port_link(second)
        assert source.wait_state(CONNECTED, 5), source.state_reason
        assert replug.commands[:3] == [b"A", b"G", b"D"]
        assert collect(source, lambda s: any(x.data == (0.0,) * 5 for x in s))  # calibration kept
        assert source.stats.reconnects == 1


def test_5dt_poll_mode_and_forced_hand(ptys, simulators):
    pty = ptys()
    simulator = simulators(pty, right_hand=False)
    source = fast(FiveDtGloveSource(port=pty.path, mode="poll", hand="R"))
    with source:
        samples = collect(source, lambda s: len(s) >= 5)
        assert len(samples) >= 5 and all(s.channel == "glove.R" for s in samples)
        assert simulator.commands[:3] == [b"A", b"G", b"C"] and simulator.commands.count(b"C") >= 5
        assert not simulator.streaming


def test_5dt_that_never_answers_is_an_error_not_a_hang(ptys, simulators):
    pty = ptys()
    simulators(pty, answer=False)
    source = fast(FiveDtGloveSource(port=pty.path))
    source.handshake_timeout_s = 0.2
    with source:
        assert source.wait_state([SourceState.ERROR], 3)
        assert "reset answer" in source.state_reason


# ----- CSV glove ---------------------------------------------------------------------------

def test_csv_glove_over_pty(ptys):
    pty = ptys()
    source = fast(CsvGloveSource(port=pty.path, channel="glove.L"))
    with source:
        assert source.wait_state(CONNECTED, 3)
        pty.write(b"512,300\n")  # tail of a line sent before we listened: skipped
        pty.write(b"100,200,300,400,500\r\n")
        pty.write(b"oops\n7,8,9,10,11\n")
        samples = collect(source, lambda s: len(s) >= 2)
        assert [s.data for s in samples[:2]] == [(100, 200, 300, 400, 500), (7, 8, 9, 10, 11)]
        assert samples[0].channel == "glove.L"
        assert source.stats.malformed == 1
