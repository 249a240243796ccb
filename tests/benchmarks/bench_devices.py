"""Device-layer benchmark: parser throughput, UDP-to-queue latency, idle stream CPU share.

Run `python tests/benchmarks/bench_devices.py` (about 10 s). Measures, on one core:

* parse throughput (samples/s) of every case in ``PARSER_CASES`` (VMC, VRPN, the take-file
  reader, and whatever serial protocols colleagues append),
* end-to-end latency from sending a VMC datagram on loopback to its sample being in the
  source's queue (a sink records the moment it is queued): median and p99,
* the CPU share of this process while a separate sender process streams VMC at 120 Hz with
  4 trackers per bundle and the main thread drains at 60 Hz like the Blender pump,
* the peak memory of reading a 1 GiB take with ``stream_take``, each in a fresh process: the
  peak RSS and its growth while reading a generated take of real records, the same at
  128 MiB (the peak must not depend on the size), a sparse 1 GiB file (a crash that left a
  preallocated hole) read with ``read_take``, and the tracemalloc peak of the reader's own
  allocations on 16 MiB and 64 MiB takes (tracemalloc is too slow for 1 GiB).

Prints a table and writes out/bench/devices.json. Timings are reported, never asserted.
"""

from __future__ import annotations

import json
import pathlib
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from typing import Callable, Sequence

ROOT = pathlib.Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from demoblend_addon.devices import osc, vrpn  # noqa: E402
from demoblend_addon.devices.sample import FLAG_STALE, Kind, Sample  # noqa: E402
from demoblend_addon.devices.takefile import TakeWriter, parse_take  # noqa: E402
from demoblend_addon.devices.vmc import VMCSource, VmcDecoder  # noqa: E402

OUT = ROOT / "out" / "bench"
PARSE_SECONDS = 0.4      # time spent on each parser case
LATENCY_PACKETS = 600
IDLE_STREAM_SECONDS = 3.0
TAKE_MEMORY_RUNS = [  # (key, file size, how to read, sparse?, tracemalloc?)
    ("take_stream_1gib", 1 << 30, "stream", False, False),
    ("take_stream_128mib", 128 << 20, "stream", False, False),
    ("take_sparse_1gib", 1 << 30, "read", True, False),
    ("take_stream_16mib_traced", 16 << 20, "stream", False, True),
    ("take_stream_64mib_traced", 64 << 20, "stream", False, True),
]


@dataclass
class ParserCase:
    name: str                           # key in parse_samples_per_s
    payload: bytes                      # one input as it arrives from the transport
    parse: Callable[[bytes], Sequence]  # bytes -> samples (may keep state between calls)
    samples_per_payload: int            # samples one call must return


# ----- payload builders --------------------------------------------------------------------
def vmc_tracker_bundle(trackers: int = 4, t: float = 1.0) -> bytes:
    elements = [osc.encode_message("/VMC/Ext/Tra/Pos", f"LHR-{i:08X}", 0.1 * i, 1.0, 0.2, 0.0, 0.0, 0.0, 1.0)
                for i in range(trackers)]
    elements.append(osc.encode_message("/VMC/Ext/T", t))
    return osc.encode_bundle(elements)


VMC_BONES = ["Hips", "Spine", "Chest", "UpperChest", "Neck", "Head", "LeftShoulder", "LeftUpperArm",
             "LeftLowerArm", "LeftHand", "RightShoulder", "RightUpperArm", "RightLowerArm", "RightHand",
             "LeftUpperLeg", "LeftLowerLeg", "LeftFoot", "RightUpperLeg", "RightLowerLeg", "RightFoot"]


def vmc_bone_bundle() -> bytes:
    elements = [osc.encode_message("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)]
    elements += [osc.encode_message("/VMC/Ext/Bone/Pos", name, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 1.0)
                 for name in VMC_BONES]
    return osc.encode_bundle(elements)


def vrpn_case() -> ParserCase:
    parser = vrpn.VrpnStreamParser()
    decoder = vrpn.VrpnTrackerDecoder("Tracker0", "vrpn:Tracker0")
    decoder.decode(parser.feed(vrpn.encode_description(1, vrpn.SENDER_DESCRIPTION, "Tracker0")
                               + vrpn.encode_description(4, vrpn.TYPE_DESCRIPTION, "vrpn_Tracker Pos_Quat")), 0)
    payload = b"".join(vrpn.encode_message(1, 4, vrpn.encode_pos_quat(s, (0.1, 0.2, 1.0), (0.0, 0.0, 0.0, 1.0)),
                                           sec=1700000000, usec=1000 * s) for s in range(8))
    return ParserCase("vrpn", payload, lambda data: decoder.decode(parser.feed(data), 0), 8)


def take_case(samples: int = 2000) -> ParserCase:
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "bench.dbtake"
        with TakeWriter(path, fsync=False) as writer:
            for i in range(samples):
                writer.append(Sample("vmc", ("hand.L", "hand.R", "head", "spine")[i % 4], i * 2_083_333, i / 480,
                                     None, Kind.POSE, (0.1, 0.2, 1.0, 1.0, 0.0, 0.0, 0.0)))
        payload = path.read_bytes()
    return ParserCase("take_file", payload, lambda data: parse_take(data, "bench").samples, samples)


_vmc_tracker_decoder = VmcDecoder(bone_space="local")
_vmc_bone_decoder = VmcDecoder(bone_space="world")

# ===========================================================================================
# PARSER CASES -- colleagues: append serial-protocol cases here (MDV1 vest, BNO08x, 5DT glove,
# WiiMote), e.g. ParserCase("mdv1", frame_bytes, lambda b: parser.feed(b, 0), 5). ``parse``
# gets one payload per call and must return that many samples (checked once before timing).
# ===========================================================================================
PARSER_CASES: list[ParserCase] = [
    ParserCase("vmc", vmc_tracker_bundle(), lambda data: _vmc_tracker_decoder.decode(data, 0), 4),
    ParserCase("vmc_bones_world", vmc_bone_bundle(), lambda data: _vmc_bone_decoder.decode(data, 0),
               1 + len(VMC_BONES)),
    vrpn_case(),
    take_case(),
    # serial / HID protocols: an MDV1 bundle of 5 sensors, a BNO08x UART-RVC frame, a 5DT
    # Data Glove 5 record, a WiiMote 0x31 report (buttons unchanged: the accel sample only)
    ParserCase("mdv1", (_mdv1 := __import__("demoblend_addon.devices.mdv1", fromlist=["mdv1"])).encode(
        _mdv1.ImuBundle(1, 10_000, tuple(_mdv1.SensorReading(i, (0.5, 0.5, 0.5, 0.5), 0) for i in range(5)))),
        lambda data, parser=_mdv1.Mdv1Parser("vest"): parser.feed(data, 0), 5),
    ParserCase("bno08x_rvc", bytes.fromhex("AAAA 2A 2823 3EFE CE04 0F00 ECFF E803 000000 68"),
               lambda data, parser=__import__("demoblend_addon.devices.bno08x", fromlist=["bno08x"]).Bno08xRvcParser():
               parser.feed(data, 0), 2),
    ParserCase("glove_5dt", bytes([0x80, 10, 60, 110, 160, 210, 0, 0, 0x40]),
               lambda data, parser=__import__("demoblend_addon.devices.glove", fromlist=["glove"]).FiveDtParser():
               parser.feed(data, 0), 1),
    ParserCase("wiimote_0x31", bytes.fromhex("31 4020 868AA5"),
               lambda data, parser=__import__("demoblend_addon.devices.wiimote", fromlist=["wiimote"]).WiimoteParser():
               parser.parse(data, 0)[1], 1),
]
# ===========================================================================================


def measure_parser(case: ParserCase, seconds: float = PARSE_SECONDS) -> float:
    got = len(case.parse(case.payload))
    if got != case.samples_per_payload:
        raise AssertionError(f"parser case {case.name!r}: one payload gave {got} samples, "
                             f"expected {case.samples_per_payload}")
    calls = 0
    payload, parse = case.payload, case.parse
    start = time.perf_counter()
    deadline = start + seconds
    while True:
        for _ in range(16):
            parse(payload)
        calls += 16
        now = time.perf_counter()
        if now >= deadline:
            break
    return calls * case.samples_per_payload / (now - start)


def percentile(values: list[float], fraction: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(round(fraction * (len(ordered) - 1))))]


def measure_udp_latency(packets: int = LATENCY_PACKETS) -> tuple[float, float]:
    """ms from sendto() of a VMC datagram to its sample being queued (median, p99)."""
    import socket
    source = VMCSource("bench-vmc", port=0, use_device_clock=False)
    sent_at: dict[str, int] = {}
    latencies: list[float] = []
    done = threading.Event()

    def sink(sample: Sample) -> None:
        t = time.monotonic_ns()
        if sample.flags & FLAG_STALE:  # a channel held after it fell silent: no datagram
            return
        key = sample.channel.split(":", 1)[1]
        if key in sent_at:
            latencies.append((t - sent_at[key]) / 1e6)
            if len(latencies) >= packets:
                done.set()

    source.add_sink(sink)
    with source:
        deadline = time.monotonic() + 3.0
        while source.bound_port is None and time.monotonic() < deadline:
            time.sleep(0.005)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            address = ("127.0.0.1", source.bound_port)
            for i in range(packets):
                key = f"p{i}"
                packet = osc.encode_message("/VMC/Ext/Tra/Pos", key, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
                sent_at[key] = time.monotonic_ns()
                sock.sendto(packet, address)
                time.sleep(0.002)  # ~500 packets/s, each one on its own
            done.wait(3.0)
    return statistics.median(latencies), percentile(latencies, 0.99)


SENDER_SCRIPT = r"""
import socket, sys, time
port, hz, seconds, packet = int(sys.argv[1]), float(sys.argv[2]), float(sys.argv[3]), bytes.fromhex(sys.argv[4])
sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
period = 1.0 / hz
next_t = time.monotonic()
end = next_t + seconds
while next_t < end:
    sock.sendto(packet, ("127.0.0.1", port))
    next_t += period
    delay = next_t - time.monotonic()
    if delay > 0:
        time.sleep(delay)
sock.close()
"""


def measure_idle_stream_cpu(seconds: float = IDLE_STREAM_SECONDS, hz: float = 120.0) -> tuple[float, int]:
    """Process CPU time / wall time while another process streams VMC (4 trackers, 120 Hz)."""
    source = VMCSource("bench-idle", port=0)
    received = 0
    with source:
        deadline = time.monotonic() + 3.0
        while source.bound_port is None and time.monotonic() < deadline:
            time.sleep(0.005)
        sender = subprocess.Popen([sys.executable, "-c", SENDER_SCRIPT, str(source.bound_port), str(hz),
                                   str(seconds + 0.5), vmc_tracker_bundle().hex()])
        try:
            time.sleep(0.3)  # let the stream settle
            source.drain()
            cpu0, wall0 = time.process_time(), time.monotonic()
            while time.monotonic() - wall0 < seconds:
                received += len(source.drain(newest_only=True))  # the 60 Hz pump
                time.sleep(1 / 60)
            cpu1, wall1 = time.process_time(), time.monotonic()
        finally:
            sender.wait(timeout=10)
    return 100.0 * (cpu1 - cpu0) / (wall1 - wall0), source.stats.received


TAKE_MEMORY_SCRIPT = r"""
import json, resource, sys, time, tracemalloc
sys.path.insert(0, sys.argv[1])
from demoblend_addon.devices.takefile import read_take, stream_take
traced = sys.argv[4] == "1"
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
count = [0]
def sink(sample):
    count[0] += 1
if traced:
    tracemalloc.start()
start = time.perf_counter()
take = stream_take(sys.argv[2], sink) if sys.argv[3] == "stream" else read_take(sys.argv[2])
seconds = time.perf_counter() - start
peak = tracemalloc.get_traced_memory()[1] if traced else None
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
print(json.dumps({"samples": count[0] + len(take.samples), "seconds": seconds, "peak_rss_kib": after,
                  "peak_rss_growth_kib": after - before, "traced_peak_bytes": peak,
                  "damage": [d.kind.value for d in take.damage]}))
"""


def write_big_take(path: pathlib.Path, size: int) -> None:
    """A take of about ``size`` bytes: real records (a 255-value sample block repeated)."""
    with TakeWriter(path, fsync=False) as writer:
        writer.append(Sample("bench", "big", 0, None, None, Kind.SCALARS, tuple(float(v) for v in range(255))))
    data = path.read_bytes()
    header_end = len(data) - 17  # before the end record: the header, a stream record, one sample
    sample_record = data[header_end - (5 + 14 + 1 + 255 * 8 + 4):header_end]
    block = sample_record * max(1, (4 << 20) // len(sample_record))
    with open(path, "r+b") as handle:
        handle.seek(header_end)
        written = header_end
        while written < size:
            handle.write(block)
            written += len(block)
        handle.truncate()  # no end record: that keeps the reader honest about the count


def measure_take_memory() -> dict:
    """Peak RSS growth (KiB) and time of reading takes in a fresh process each."""
    results: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = pathlib.Path(tmp) / "big.dbtake"
        for key, size, how, sparse, traced in TAKE_MEMORY_RUNS:
            if sparse:
                with TakeWriter(path, overwrite=True, fsync=False) as writer:
                    writer.append(Sample("bench", "x", 0, None, None, Kind.POSE, (0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0)))
                data = path.read_bytes()[:-17]
                path.write_bytes(data)
                with open(path, "r+b") as handle:
                    handle.truncate(len(data) + size)
            else:
                write_big_take(path, size)
            out = subprocess.run([sys.executable, "-c", TAKE_MEMORY_SCRIPT, str(ROOT), str(path), how,
                                  "1" if traced else "0"],
                                 check=True, capture_output=True, text=True).stdout
            results[key] = json.loads(out.strip().splitlines()[-1]) | {"file_bytes": path.stat().st_size}
            path.unlink()
    return results


def main() -> dict:
    results: dict = {"parse_samples_per_s": {}}
    rows = []
    for case in PARSER_CASES:
        rate = measure_parser(case)
        results["parse_samples_per_s"][case.name] = round(rate)
        rows.append((f"parse {case.name}", f"{rate:,.0f} samples/s"))
    median, p99 = measure_udp_latency()
    results["udp_latency_ms_median"] = round(median, 4)
    results["udp_latency_ms_p99"] = round(p99, 4)
    rows.append(("UDP send -> queued, median", f"{median:.3f} ms"))
    rows.append(("UDP send -> queued, p99", f"{p99:.3f} ms"))
    cpu, received = measure_idle_stream_cpu()
    results["idle_stream_cpu_percent"] = round(cpu, 2)
    results["idle_stream_samples_received"] = received
    rows.append(("idle VMC 120 Hz x 4 trackers, CPU", f"{cpu:.2f} % of one core"))
    memory = measure_take_memory()
    for key, run in memory.items():
        size = f"{run['file_bytes'] / 2**20:,.0f} MiB file, {run['samples']:,} samples, {run['seconds']:.2f} s"
        results[f"{key}_seconds"] = round(run["seconds"], 3)
        if run["traced_peak_bytes"] is not None:
            results[f"{key}_peak_mib"] = round(run["traced_peak_bytes"] / 2**20, 2)
            rows.append((f"{key}: tracemalloc peak", f"{run['traced_peak_bytes'] / 2**20:.2f} MiB ({size})"))
            continue
        results[f"{key}_peak_rss_mib"] = round(run["peak_rss_kib"] / 1024, 1)
        results[f"{key}_peak_rss_growth_mib"] = round(run["peak_rss_growth_kib"] / 1024, 2)
        rows.append((f"{key}: peak RSS (growth)", f"{run['peak_rss_kib'] / 1024:.1f} MiB "
                     f"(+{run['peak_rss_growth_kib'] / 1024:.1f} MiB while reading; {size})"))
    results["python"] = sys.version.split()[0]

    width = max(len(name) for name, _ in rows)
    print("Device layer benchmark")
    for name, value in rows:
        print(f"  {name:<{width}}  {value}")
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "devices.json").write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {OUT / 'devices.json'}")
    return results


if __name__ == "__main__":
    main()
