"""Raw take files: every sample of every source of a session, append-only, crash-safe.

Format (version 1.0)
====================

A take file is a 12-byte preamble followed by *records*. All integers are little-endian.

Preamble::

    offset 0   8 bytes  magic  b"DMBTAKE\\x00"
    offset 8   u16      major version (1) -- a reader refuses a newer major version
    offset 10  u16      minor version (0) -- newer minors only add record tags/fields

Record (repeated to the end of the file)::

    u8   tag            b"H" header, b"S" stream, b"D" sample, b"J" event, b"E" end
    u32  body length    in bytes
    ...  body
    u32  CRC-32         (zlib.crc32) of tag + length + body

The first record is always ``H``. Records:

``H`` header -- UTF-8 JSON object::

    {"format": "demoblend-take", "version": [1, 0],
     "created_utc": "2026-12-12T11:00:00Z",   # wall clock at creation
     "t_host_ns_at_creation": 123456789,      # time.monotonic_ns() at the same moment
     "units": "m", "axes": "blender: right-handed, Z up; quaternions w,x,y,z",
     "sources": [{"name": "vmc", "type": "vmc", "settings": {...},
                  "units": "m", "axes": "..."}, ...],
     "metadata": {...}}                        # free-form (app version, performer, ...)

``S`` stream definition -- maps a stream id to a (source, channel) pair, written once,
before the first sample of that pair::

    u16 stream_id | u16 n | n bytes UTF-8 source name | u16 m | m bytes UTF-8 channel

``D`` sample::

    u16 stream_id
    u8  kind        0 pose, 1 orientation, 2 scalars, 3 buttons, 4 accel
    u8  present     bit0: t_device follows, bit1: seq follows
    u16 flags       Sample.flags (FLAG_STALE 1, FLAG_UNTRACKED 2, FLAG_UNCALIBRATED 4)
    i64 t_host_ns   time.monotonic_ns() of the recording host
    f64 t_device    seconds, only if present bit0
    i64 seq         only if present bit1
    u8  count       number of data values
    count x f64     Sample.data (buttons are integers stored exactly as f64)

``J`` event -- UTF-8 JSON object: a source added after the header (``{"event":
"source", "source": {...}}``), a note, a calibration snapshot. Readers keep them in order.

``E`` end -- ``u64`` number of samples written; written by ``close()``. A file without it
was not closed cleanly (crash, unplug, power loss) and the reader says so.

Robustness: the writer only appends, and flushes (and ``fsync``\\ s) at least every
``flush_interval_s`` (0.5 s) from a background thread even when no new samples arrive, so a
crash loses at most that much. A reader stops at the first record that is incomplete or
whose CRC fails, warns with the byte offset, and returns every record before it. Unknown
record tags with a valid CRC are skipped (forward compatibility). No pickle, no eval: JSON
and fixed binary layouts only.
"""

from __future__ import annotations

import datetime
import json
import logging
import math
import os
import struct
import threading
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable

from .sample import Kind, Sample

log = logging.getLogger(__name__)

#: the suggested file name suffix of take files
TAKE_SUFFIX = ".dbtake"
MAGIC = b"DMBTAKE\x00"
VERSION_MAJOR = 1
VERSION_MINOR = 0
PREAMBLE = struct.Struct("<8sHH")
RECORD_HEAD = struct.Struct("<cI")
CRC = struct.Struct("<I")
STREAM_HEAD = struct.Struct("<HH")
SAMPLE_HEAD = struct.Struct("<HBBHq")
F64 = struct.Struct("<d")
I64 = struct.Struct("<q")
U8 = struct.Struct("<B")
END_BODY = struct.Struct("<Q")

TAG_HEADER = b"H"
TAG_STREAM = b"S"
TAG_SAMPLE = b"D"
TAG_EVENT = b"J"
TAG_END = b"E"

KIND_CODES = {Kind.POSE: 0, Kind.ORIENTATION: 1, Kind.SCALARS: 2, Kind.BUTTONS: 3, Kind.ACCEL: 4}
CODE_KINDS = {code: kind for kind, code in KIND_CODES.items()}
PRESENT_T_DEVICE = 1
PRESENT_SEQ = 2
MAX_DATA_VALUES = 255
_DATA_STRUCTS = [struct.Struct(f"<{n}d") for n in range(MAX_DATA_VALUES + 1)]

AXES = "blender: right-handed, Z up; quaternions w,x,y,z"


class TakeFormatError(ValueError):
    """The file is not a take file (or has a newer, unreadable major version)."""


@dataclass
class Take:
    """A take read back: its header, every sample in file order, events and warnings."""

    path: str
    header: dict[str, Any]
    samples: list[Sample] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    complete: bool = False     # an end record was found (closed cleanly)
    valid_bytes: int = 0       # bytes up to the last good record

    @property
    def sources(self) -> list[dict[str, Any]]:
        found = list(self.header.get("sources", []))
        found += [e["source"] for e in self.events if e.get("event") == "source" and "source" in e]
        return found

    @property
    def duration_s(self) -> float:
        if len(self.samples) < 2:
            return 0.0
        return (self.samples[-1].t_host_ns - self.samples[0].t_host_ns) / 1e9

    def channels(self) -> list[tuple[str, str]]:
        seen: dict[tuple[str, str], None] = {}
        for s in self.samples:
            seen.setdefault((s.source, s.channel), None)
        return list(seen)


def _record(tag: bytes, body: bytes) -> bytes:
    head = RECORD_HEAD.pack(tag, len(body))
    return head + body + CRC.pack(zlib.crc32(body, zlib.crc32(head)))


def _encode_text(text: str) -> bytes:
    raw = text.encode("utf-8")
    if len(raw) > 0xFFFF:
        raise ValueError(f"name too long for a take file: {text[:40]!r}...")
    return raw


def encode_sample(sample: Sample, stream_id: int) -> bytes:
    """The body of a ``D`` record."""
    present = 0
    parts = []
    if sample.t_device is not None:
        present |= PRESENT_T_DEVICE
        parts.append(F64.pack(sample.t_device))
    if sample.seq is not None:
        present |= PRESENT_SEQ
        parts.append(I64.pack(sample.seq))
    data = sample.data
    if len(data) > MAX_DATA_VALUES:
        raise ValueError(f"sample on {sample.source}/{sample.channel} has {len(data)} values "
                         f"(a take file stores at most {MAX_DATA_VALUES})")
    head = SAMPLE_HEAD.pack(stream_id, KIND_CODES[Kind(sample.kind)], present, sample.flags & 0xFFFF,
                            sample.t_host_ns)
    return b"".join((head, *parts, U8.pack(len(data)), _DATA_STRUCTS[len(data)].pack(*data)))


class TakeWriter:
    """Appends samples to a new take file; thread-safe; usable as a source sink.

    ``writer(sample)`` and ``writer.append(sample)`` are the same. A background thread
    flushes (and fsyncs) at least every ``flush_interval_s`` so a crash loses at most that.
    As a sink: ``source.add_sink(writer)`` to start, ``source.remove_sink(writer)`` and then
    ``writer.close()`` to stop (appending to a closed writer raises ``ValueError``). The file
    is created exclusively unless ``overwrite=True``: a take is never silently replaced.

    At most ``max_streams`` (source, channel) streams are defined: a sender cycling names
    (a hostile or broken VMC client) must not exhaust the 65,536 stream ids and make the
    sink raise. Samples of streams beyond the cap are refused -- counted in
    ``samples_refused`` / ``streams_refused_warnings``, logged once and noted in the file as a
    ``{"event": "streams_refused"}`` record -- while the known streams keep recording.
    """

    max_streams = 4096

    def __init__(self, path: str | os.PathLike[str], sources: Iterable[Any] = (),
                 metadata: dict[str, Any] | None = None, *, overwrite: bool = False,
                 flush_interval_s: float = 0.5, fsync: bool = True) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._streams: dict[tuple[str, str], int] = {}
        self._fsync = fsync
        self._flush_interval_s = flush_interval_s
        self._dirty = False
        self._closed = False
        self.samples_written = 0
        self.samples_refused = 0  # samples of new streams refused past max_streams
        descriptions = [s.describe() if hasattr(s, "describe") else dict(s) for s in sources]
        header = {
            "format": "demoblend-take",
            "version": [VERSION_MAJOR, VERSION_MINOR],
            "created_utc": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ"),
            "t_host_ns_at_creation": time.monotonic_ns(),
            "units": "m",
            "axes": AXES,
            "sources": descriptions,
            "metadata": dict(metadata or {}),
        }
        self.header = header
        body = json.dumps(header, ensure_ascii=False, allow_nan=False).encode("utf-8")
        try:
            self._file = open(self.path, "wb" if overwrite else "xb")
        except FileExistsError:
            raise FileExistsError(f"take file {self.path} already exists (pass overwrite=True to replace it)") from None
        self._file.write(PREAMBLE.pack(MAGIC, VERSION_MAJOR, VERSION_MINOR) + _record(TAG_HEADER, body))
        self._sync()
        self._wake = threading.Event()
        self._flusher = threading.Thread(target=self._flush_loop, name=f"demoblend-take-flush-{self.path.name}",
                                         daemon=True)
        self._flusher.start()

    # ----- appending -------------------------------------------------------------------
    def append(self, sample: Sample) -> None:
        key = (sample.source, sample.channel)
        with self._lock:
            if self._closed:
                raise ValueError(f"take file {self.path} is closed")
            stream_id = self._streams.get(key)
            chunks = []
            if stream_id is None:
                stream_id = len(self._streams)
                if stream_id >= min(self.max_streams, 0x10000):
                    self._refuse(sample)
                    return
                self._streams[key] = stream_id
                src, chan = _encode_text(sample.source), _encode_text(sample.channel)
                chunks.append(_record(TAG_STREAM, b"".join(
                    (STREAM_HEAD.pack(stream_id, len(src)), src, struct.pack("<H", len(chan)), chan))))
            chunks.append(_record(TAG_SAMPLE, encode_sample(sample, stream_id)))
            self._file.write(b"".join(chunks))
            self.samples_written += 1
            self._dirty = True

    __call__ = append

    def _refuse(self, sample: Sample) -> None:
        """A sample of one stream too many (the lock is held)."""
        self.samples_refused += 1
        if self.samples_refused == 1:
            log.warning("take file %s: more than %d channels (the newest, %s/%s, is not recorded; "
                        "further refusals are counted in samples_refused)", self.path, len(self._streams),
                        sample.source, sample.channel)
            note = {"event": "streams_refused", "max_streams": len(self._streams),
                    "first": [sample.source, sample.channel]}
            self._file.write(_record(TAG_EVENT, json.dumps(note, ensure_ascii=False).encode("utf-8")))
            self._dirty = True

    def extend(self, samples: Iterable[Sample]) -> None:
        for sample in samples:
            self.append(sample)

    def add_event(self, event: dict[str, Any]) -> None:
        """Append a JSON event (a note, a calibration snapshot, ...)."""
        body = json.dumps(event, ensure_ascii=False, allow_nan=False).encode("utf-8")
        with self._lock:
            if self._closed:
                raise ValueError(f"take file {self.path} is closed")
            self._file.write(_record(TAG_EVENT, body))
            self._dirty = True

    def add_source(self, source: Any) -> None:
        """Declare a source that joined after the header was written."""
        description = source.describe() if hasattr(source, "describe") else dict(source)
        self.add_event({"event": "source", "source": description})

    # ----- flushing and closing --------------------------------------------------------
    def _sync(self) -> None:
        self._file.flush()
        if self._fsync:
            try:
                os.fsync(self._file.fileno())
            except OSError as exc:  # e.g. a pipe or a filesystem without fsync
                log.debug("fsync of %s failed: %s", self.path, exc)

    def flush(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._file.flush()
            self._dirty = False
        if self._fsync:
            try:
                os.fsync(self._file.fileno())
            except (OSError, ValueError):
                pass

    def _flush_loop(self) -> None:
        while not self._wake.wait(self._flush_interval_s):
            if self._dirty:
                try:
                    self.flush()
                except (OSError, ValueError) as exc:
                    log.error("cannot flush take file %s: %s", self.path, exc)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._file.write(_record(TAG_END, END_BODY.pack(self.samples_written)))
                self._sync()
            finally:
                self._file.close()
        self._wake.set()
        if self._flusher is not threading.current_thread():
            self._flusher.join(5.0)

    @property
    def closed(self) -> bool:
        return self._closed

    def __enter__(self) -> "TakeWriter":
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()


# ----- reading -----------------------------------------------------------------------------
def read_take(path: str | os.PathLike[str]) -> Take:
    """Read a take file. Damage (truncation, corruption) ends the read with a warning naming
    the byte offset; everything before it is returned. Raises :class:`TakeFormatError` if the
    file is not a take file, ``OSError`` if it cannot be read."""
    path = Path(path)
    data = path.read_bytes()
    return parse_take(data, str(path))


def parse_take(data: bytes, name: str = "<bytes>") -> Take:
    """:func:`read_take` on bytes already in memory (``name`` is used in messages)."""
    take = Take(path=name, header={})
    size = len(data)
    if size < PREAMBLE.size:
        if MAGIC.startswith(data[:len(MAGIC)]):
            take.warnings.append(f"{name}: truncated at byte {size}, inside the {PREAMBLE.size}-byte preamble; "
                                 "no samples")
            return take
        raise TakeFormatError(f"{name} is not a DemoBlend take file (it does not start with {MAGIC!r})")
    magic, major, minor = PREAMBLE.unpack_from(data, 0)
    if magic != MAGIC:
        raise TakeFormatError(f"{name} is not a DemoBlend take file (it does not start with {MAGIC!r})")
    if major > VERSION_MAJOR:
        raise TakeFormatError(f"{name} is take format {major}.{minor}; this version reads up to "
                              f"{VERSION_MAJOR}.x -- update DemoBlend")
    streams: dict[int, tuple[str, str]] = {}
    samples = take.samples
    offset = PREAMBLE.size
    take.valid_bytes = offset
    first = True
    unpack_head = RECORD_HEAD.unpack_from
    unpack_crc = CRC.unpack_from
    crc32 = zlib.crc32
    while offset < size:
        if size - offset < RECORD_HEAD.size + CRC.size:
            take.warnings.append(f"{name}: truncated record at byte {offset} "
                                 f"({size - offset} bytes left); kept {len(samples)} samples before it")
            break
        tag, length = unpack_head(data, offset)
        end = offset + RECORD_HEAD.size + length
        if end + CRC.size > size:
            take.warnings.append(f"{name}: truncated or corrupt record at byte {offset} (needs {length} bytes, "
                                 f"{size - offset - RECORD_HEAD.size - CRC.size} left); kept {len(samples)} samples "
                                 "before it")
            break
        if crc32(data[offset:end]) != unpack_crc(data, end)[0]:
            take.warnings.append(f"{name}: corrupt record at byte {offset} (CRC mismatch); "
                                 f"kept {len(samples)} samples before it")
            break
        body_start = offset + RECORD_HEAD.size
        try:
            if first and tag != TAG_HEADER:
                take.warnings.append(f"{name}: first record at byte {offset} is not a header; no samples")
                break
            if tag == TAG_SAMPLE:
                samples.append(_decode_sample(data, body_start, end, streams))
            elif tag == TAG_STREAM:
                stream_id, n = STREAM_HEAD.unpack_from(data, body_start)
                pos = body_start + STREAM_HEAD.size
                source = data[pos:pos + n].decode("utf-8")
                pos += n
                (m,) = struct.unpack_from("<H", data, pos)
                pos += 2
                channel = data[pos:pos + m].decode("utf-8")
                if pos + m != end:
                    raise ValueError("stream record length mismatch")
                streams[stream_id] = (source, channel)
            elif tag == TAG_HEADER:
                if not first:
                    raise ValueError("a second header record")
                header = json.loads(data[body_start:end].decode("utf-8"))
                if not isinstance(header, dict):
                    raise ValueError("header is not a JSON object")
                take.header = header
            elif tag == TAG_EVENT:
                event = json.loads(data[body_start:end].decode("utf-8"))
                take.events.append(event if isinstance(event, dict) else {"value": event})
            elif tag == TAG_END:
                (count,) = END_BODY.unpack_from(data, body_start)
                take.complete = True
                if count != len(samples):
                    take.warnings.append(f"{name}: end record at byte {offset} says {count} samples, "
                                         f"read {len(samples)}")
            else:
                take.warnings.append(f"{name}: skipped unknown record {tag!r} at byte {offset}")
        except (ValueError, KeyError, struct.error, UnicodeDecodeError, IndexError, RecursionError) as exc:
            # RecursionError: JSON nested deeper than the interpreter's stack (a crafted file)
            take.warnings.append(f"{name}: unreadable record {tag!r} at byte {offset} ({exc}); "
                                 f"kept {len(samples)} samples before it")
            break
        first = False
        offset = end + CRC.size
        take.valid_bytes = offset
        if take.complete:
            if offset < size:
                take.warnings.append(f"{name}: {size - offset} bytes after the end record at byte {offset} ignored")
            break
    else:
        if not take.complete:
            take.warnings.append(f"{name}: ends at byte {offset} without an end record (the recording was "
                                 f"interrupted); kept {len(samples)} samples")
    for warning in take.warnings:
        log.warning("%s", warning)
    return take


def _decode_sample(data: bytes, start: int, end: int, streams: dict[int, tuple[str, str]]) -> Sample:
    stream_id, kind_code, present, flags, t_host_ns = SAMPLE_HEAD.unpack_from(data, start)
    pos = start + SAMPLE_HEAD.size
    t_device = None
    seq = None
    if present & PRESENT_T_DEVICE:
        (t_device,) = F64.unpack_from(data, pos)
        pos += 8
    if present & PRESENT_SEQ:
        (seq,) = I64.unpack_from(data, pos)
        pos += 8
    count = data[pos]
    pos += 1
    if pos + 8 * count != end:
        raise ValueError("sample record length mismatch")
    values = _DATA_STRUCTS[count].unpack_from(data, pos)
    kind = CODE_KINDS[kind_code]
    if kind is Kind.BUTTONS:
        values = tuple(int(v) if math.isfinite(v) else 0 for v in values)
    source, channel = streams[stream_id]
    return Sample(source, channel, t_host_ns, t_device, seq, kind, values, flags)
