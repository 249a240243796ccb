"""Reading take files: `read_take` / `stream_take` / `parse_take`, the `Take` they return, and damage and resync.

Damage never costs what is intact: the reader records each damaged place (`TakeDamage`)
and resynchronises on the next record whose length fits its tag and whose CRC validates."""

from __future__ import annotations

import enum
import errno
import json
import logging
import os
import stat
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO, Callable

from .sample import Sample
from .take_format import (
    BODY_LIMITS, CRC, END_BODY, MAGIC, PREAMBLE, RECORD_HEAD, RECORD_OVERHEAD, SAMPLE_HEAD, STREAM_HEAD,
    TAG_END, TAG_EVENT, TAG_HEADER, TAG_SAMPLE, TAG_STREAM, UNKNOWN_TAG_LIMITS, VERSION_MAJOR,
    TakeFileTypeError, TakeFormatError, decode_sample,
)

log = logging.getLogger(__name__)

#: bytes read from the file at a time; with the largest record allowed this bounds memory
READ_CHUNK = 1 << 20
#: the most damage entries a Take keeps (a file of noise must not make a list as long as itself)
MAX_DAMAGE_ENTRIES = 256
# records a resynchronising scan looks for (a second header is never valid)
_RESYNC_TAGS = (TAG_SAMPLE, TAG_STREAM, TAG_EVENT, TAG_END)


class DamageKind(str, enum.Enum):
    """What is wrong at a damaged offset of a take file (decide on these, not on text)."""

    TRUNCATED = "truncated"            # the file ends inside a record (crash, power loss, cut copy)
    CRC_MISMATCH = "crc_mismatch"      # a record's bytes changed (flipped bits, overwritten)
    BAD_LENGTH = "bad_length"          # a record length impossible for its tag, or past the end
    UNREADABLE = "unreadable"          # CRC valid, body undecodable (a crafted file)
    NO_HEADER = "no_header"            # the first record is not a header
    UNKNOWN_STREAM = "unknown_stream"  # samples of a stream whose definition was lost
    COUNT_MISMATCH = "count_mismatch"  # the end record counts other samples than were read
    TRAILING_DATA = "trailing_data"    # bytes after the end record


@dataclass(frozen=True)
class TakeDamage:
    """One damaged place of a take file.

    ``offset`` is where the bad record starts; ``skipped_bytes`` how many bytes from there
    were not used (to ``resumed_at``, the next good record, or to the end of the file when
    ``resumed_at`` is None); ``samples_before`` how many samples were read before it."""

    offset: int
    kind: DamageKind
    detail: str
    skipped_bytes: int
    samples_before: int
    resumed_at: int | None

    def describe(self) -> str:
        after = (f"resumed at byte {self.resumed_at}" if self.resumed_at is not None
                 else "nothing readable after it")
        return (f"{self.detail} at byte {self.offset}; kept the {self.samples_before} samples before it, "
                f"skipped {self.skipped_bytes} bytes, {after}")


@dataclass
class Take:
    """A take read back: its header, every sample in file order, events, and the damage.

    Decide on the structured fields: ``complete`` (an end record was read), ``damage``
    (list of :class:`TakeDamage`, at most ``MAX_DAMAGE_ENTRIES``; ``damage_count`` counts
    all), ``has_header``. ``warnings`` holds the same facts as sentences for people."""

    path: str
    header: dict[str, Any]
    samples: list[Sample] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    complete: bool = False     # an end record was found (closed cleanly)
    valid_bytes: int = 0       # bytes up to the last good record before the first damage
    has_header: bool = False   # the header record was read
    damage: list[TakeDamage] = field(default_factory=list)
    damage_count: int = 0
    first_damage_offset: int | None = None
    samples_read: int = 0      # samples decoded (kept in ``samples`` or handed to a sink)
    samples_unattributed: int = 0  # samples dropped because their stream definition was lost

    @property
    def damaged(self) -> bool:
        return self.damage_count > 0

    @property
    def interrupted(self) -> bool:
        """No end record: the recording stopped without closing the file (not damage)."""
        return not self.complete

    @property
    def sources(self) -> list[dict[str, Any]]:
        found = list(self.header.get("sources", []))
        found += [e["source"] for e in self.events
                  if e.get("event") == "source" and isinstance(e.get("source"), dict)]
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


def _next_tag(buf, pos: int) -> int:
    """Index of the first resync tag byte at or after ``pos`` in ``buf``, or -1.

    One ``find`` per tag (memchr speed: a hole of zeros is crossed at GB/s), each bounded
    by the best so far."""
    best = len(buf)
    for tag in _RESYNC_TAGS:
        found = buf.find(tag, pos, best)
        if found >= 0:
            best = found
    return best if best < len(buf) else -1


def _open_regular(path: Path) -> BinaryIO:
    """Open a take file for reading; refuse anything that is not a regular file at once.

    A FIFO would block the open (or the read) forever and a device never ends, so the
    type is checked before opening and again on the open descriptor (no race)."""
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError:
        raise FileNotFoundError(errno.ENOENT, f"take file {path} does not exist") from None
    what = not_regular(mode)
    if what:
        raise TakeFileTypeError(f"{path} is {what}, not a take file")
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0))
    try:
        what = not_regular(os.fstat(fd).st_mode)
        if what:
            raise TakeFileTypeError(f"{path} is {what}, not a take file")
        return os.fdopen(fd, "rb", buffering=0)
    except BaseException:
        os.close(fd)
        raise


def not_regular(mode: int) -> str:
    if stat.S_ISREG(mode):
        return ""
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a named pipe (FIFO)"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


class _Window:
    """A sliding window over a file (or over bytes already in memory): ``need(offset, n)``
    makes ``buf[offset - base : offset - base + n]`` available, dropping what lies before
    ``offset``, so memory stays bounded by the longest record plus one chunk."""

    __slots__ = ("_file", "buf", "base", "eof", "size")

    def __init__(self, source: BinaryIO | bytes) -> None:
        if isinstance(source, (bytes, bytearray, memoryview)):
            self._file = None
            self.buf = source
            self.eof = True
            self.size = len(source)
        else:
            self._file = source
            self.buf = bytearray()
            self.eof = False
            self.size = os.fstat(source.fileno()).st_size  # for messages; reading goes by EOF
        self.base = 0

    @property
    def end(self) -> int:
        """File offset one past the last byte read so far (the file size once ``eof``)."""
        return self.base + len(self.buf)

    def need(self, offset: int, size: int) -> bool:
        """True when ``size`` bytes from ``offset`` are in the window (False: the file ends first)."""
        if offset + size <= self.base + len(self.buf):
            return True
        if self.eof:
            return False
        buf = self.buf
        end = self.base + len(buf)
        if offset >= end:  # everything in the window is consumed (or skipped): start afresh
            buf.clear()
            if offset > end:
                self._file.seek(offset)
            self.base = offset
        elif offset > self.base:
            del buf[:offset - self.base]
            self.base = offset
        read = self._file.read
        while self.base + len(buf) < offset + size:
            chunk = read(max(READ_CHUNK, offset + size - self.base - len(buf)))
            if not chunk:
                self.eof = True
                return False
            buf += chunk
        return True

    def skip_holes(self, offset: int) -> int:
        """Where the next data at or after ``offset`` begins, past the holes of a sparse file
        (``SEEK_DATA``): a hole reads as zeros, which hold no record, so a resynchronising
        scan may jump it. ``offset`` itself where the system cannot tell."""
        if self._file is None or self.eof or offset < self.base + len(self.buf) or not hasattr(os, "SEEK_DATA"):
            return offset
        try:
            data = os.lseek(self._file.fileno(), offset, os.SEEK_DATA)
        except OSError as exc:
            if exc.errno == errno.ENXIO:  # only a hole up to the end of the file
                data = max(offset, os.fstat(self._file.fileno()).st_size)
            else:
                return offset
        self._file.seek(self.base + len(self.buf))  # lseek moved the shared position
        return max(offset, data)

    def release(self, offset: int) -> None:
        """Forget the bytes before ``offset`` (called as records are consumed)."""
        if self._file is not None and offset - self.base >= READ_CHUNK:
            del self.buf[:offset - self.base]
            self.base = offset


def read_take(path: str | os.PathLike[str]) -> Take:
    """Read a take file, streaming it: memory is bounded by one record plus a 1 MiB chunk
    (and the samples returned). Damage does not end the read: every intact record before
    it is returned, the reader resynchronises on the next record whose CRC validates, and
    each damage is in ``Take.damage`` (offset, :class:`DamageKind`, bytes skipped). Raises
    :class:`TakeFormatError` if the file is not a take file (wrong magic, newer major
    version, a header field of the wrong type -- the message names file and field),
    :class:`TakeFileTypeError` (a TakeFormatError) at once for a directory, FIFO or device,
    and ``OSError`` if it cannot be read (``FileNotFoundError`` when it does not exist)."""
    return _read_file(path, None)


def stream_take(path: str | os.PathLike[str], sink: Callable[[Sample], Any]) -> Take:
    """:func:`read_take` handing each sample to ``sink`` instead of keeping it, so memory
    stays bounded whatever the file's size. The Take returned has no samples
    (``samples_read`` says how many went to the sink)."""
    return _read_file(path, sink)


def _read_file(path: str | os.PathLike[str], sink: Callable[[Sample], Any] | None) -> Take:
    path = Path(path)
    with _open_regular(path) as handle:
        take = Take(path=str(path), header={})
        reader = _TakeReader(_Window(handle), str(path), take)
        if reader.start():
            reader.run(take.samples.append if sink is None else sink)
    return take


def parse_take(data: bytes, name: str = "<bytes>") -> Take:
    """:func:`read_take` on bytes already in memory (``name`` is used in messages)."""
    take = Take(path=name, header={})
    reader = _TakeReader(_Window(data), name, take)
    if reader.start():
        reader.run(take.samples.append)
    return take


class _TakeReader:
    """The record loop shared by :func:`read_take`, :func:`stream_take` and :func:`parse_take`."""

    def __init__(self, window: _Window, name: str, take: Take) -> None:
        self.window = window
        self.name = name
        self.take = take
        self.streams: dict[int, tuple[str, str]] = {}
        self.unknown_streams: set[int] = set()

    # ----- damage bookkeeping --------------------------------------------------------------
    def damage(self, offset: int, kind: DamageKind, detail: str, resumed_at: int | None, end: int) -> None:
        take = self.take
        skipped = (resumed_at if resumed_at is not None else end) - offset
        entry = TakeDamage(offset, kind, detail, max(0, skipped), take.samples_read, resumed_at)
        take.damage_count += 1
        if len(take.damage) < MAX_DAMAGE_ENTRIES:
            take.damage.append(entry)
            take.warnings.append(f"{self.name}: {entry.describe()}")
            log.warning("%s: %s", self.name, entry.describe())
        if take.first_damage_offset is None:
            take.first_damage_offset = offset

    def start(self) -> bool:
        """Read the preamble; False when there is nothing more to read."""
        window, name, take = self.window, self.name, self.take
        if not window.need(0, PREAMBLE.size):
            head = bytes(window.buf[:len(MAGIC)])
            if MAGIC.startswith(head):
                size = window.end
                self.damage(size, DamageKind.TRUNCATED,
                            f"truncated inside the {PREAMBLE.size}-byte preamble; no samples", None, size)
                return False
            raise TakeFormatError(f"{name} is not a DemoBlend take file (it does not start with {MAGIC!r})")
        magic, major, minor = PREAMBLE.unpack_from(window.buf, 0)
        if magic != MAGIC:
            raise TakeFormatError(f"{name} is not a DemoBlend take file (it does not start with {MAGIC!r})")
        if major > VERSION_MAJOR:
            raise TakeFormatError(f"{name} is take format {major}.{minor}; this version reads up to "
                                  f"{VERSION_MAJOR}.x -- update DemoBlend")
        take.valid_bytes = PREAMBLE.size
        return True

    def run(self, sink: Callable[[Sample], Any]) -> None:
        window, name, take = self.window, self.name, self.take
        offset = PREAMBLE.size
        first = True
        unpack_head = RECORD_HEAD.unpack_from
        unpack_crc = CRC.unpack_from
        crc32 = zlib.crc32
        limits = BODY_LIMITS
        streams = self.streams
        sample_low, sample_high = limits[TAG_SAMPLE]
        while True:
            # fast path: an intact sample record already in the window (almost every record)
            buf = window.buf
            pos = offset - window.base
            if not first and len(buf) - pos >= RECORD_OVERHEAD:
                tag, length = unpack_head(buf, pos)
                body_end = pos + RECORD_HEAD.size + length
                if (tag == TAG_SAMPLE and sample_low <= length <= sample_high and body_end + CRC.size <= len(buf)
                        and crc32(buf[pos:body_end]) == unpack_crc(buf, body_end)[0]):
                    try:
                        sample = decode_sample(buf, pos + RECORD_HEAD.size, body_end, streams)
                    except (KeyError, ValueError, struct.error, IndexError):
                        pass  # the general path below names the problem
                    else:
                        take.samples_read += 1
                        sink(sample)
                        offset += RECORD_OVERHEAD + length
                        if take.first_damage_offset is None:
                            take.valid_bytes = offset
                        if pos >= READ_CHUNK:
                            window.release(offset)
                        continue
            if not window.need(offset, RECORD_OVERHEAD):
                end = window.end
                if end > offset:
                    self.damage(offset, DamageKind.TRUNCATED,
                                f"truncated record ({end - offset} bytes left)", None, end)
                break
            buf = window.buf
            pos = offset - window.base
            tag, length = unpack_head(buf, pos)
            low, high = limits.get(tag, UNKNOWN_TAG_LIMITS)
            record_end = offset + RECORD_HEAD.size + length
            if not low <= length <= high:
                resumed = self.resync(offset + 1)
                self.damage(offset, DamageKind.BAD_LENGTH,
                            f"record {tag!r} with an impossible length of {length} bytes", resumed, window.end)
            elif not window.need(offset, RECORD_HEAD.size + length + CRC.size):
                end = window.end
                resumed = self.resync(offset + 1)
                if resumed is None:
                    self.damage(offset, DamageKind.TRUNCATED,
                                f"truncated record {tag!r} (needs {length} bytes, {max(0, end - offset - RECORD_OVERHEAD)} "
                                "left)", None, end)
                else:
                    self.damage(offset, DamageKind.BAD_LENGTH,
                                f"record {tag!r} whose length ({length} bytes) runs past the end of the file", resumed,
                                end)
            else:
                buf = window.buf
                pos = offset - window.base
                body_end = pos + RECORD_HEAD.size + length
                if crc32(buf[pos:body_end]) != unpack_crc(buf, body_end)[0]:
                    resumed = self.resync(offset + 1)
                    self.damage(offset, DamageKind.CRC_MISMATCH, f"corrupt record {tag!r} (CRC mismatch)", resumed,
                                window.end)
                else:
                    resumed = record_end + CRC.size
                    body_start = pos + RECORD_HEAD.size
                    if first and tag != TAG_HEADER and not take.damage_count:
                        self.damage(PREAMBLE.size, DamageKind.NO_HEADER,
                                    "the first record is not a header", offset, offset)
                    if tag == TAG_SAMPLE:
                        try:
                            sample = decode_sample(buf, body_start, body_end, streams)
                        except KeyError:
                            stream_id = SAMPLE_HEAD.unpack_from(buf, body_start)[0]
                            take.samples_unattributed += 1
                            if stream_id not in self.unknown_streams and len(self.unknown_streams) < 0x10000:
                                self.unknown_streams.add(stream_id)
                                self.damage(offset, DamageKind.UNKNOWN_STREAM,
                                            f"sample of stream {stream_id}, whose definition was lost",
                                            resumed, resumed)
                        except (ValueError, struct.error, IndexError) as exc:
                            self.damage(offset, DamageKind.UNREADABLE, f"unreadable record {tag!r} ({exc})",
                                        resumed, resumed)
                        else:
                            take.samples_read += 1
                            sink(sample)
                    else:
                        self.other_record(tag, buf, body_start, body_end, offset, first, resumed)
                    first = False
                    if take.complete:
                        if take.first_damage_offset is None:
                            take.valid_bytes = resumed
                        if window.need(resumed, 1):
                            size = max(window.size, window.end)
                            self.damage(resumed, DamageKind.TRAILING_DATA,
                                        f"{size - resumed} bytes after the end record ignored", None, size)
                        break
                if take.first_damage_offset is None:
                    take.valid_bytes = resumed
            if resumed is None:
                break
            window.release(resumed)
            offset = resumed
        if not take.complete:
            take.warnings.append(f"{name}: ends at byte {window.end} without an end record (the recording was "
                                 f"interrupted); kept {take.samples_read} samples")
            log.info("%s", take.warnings[-1])

    def other_record(self, tag: bytes, buf, start: int, end: int, offset: int, first: bool, resumed: int) -> None:
        """A header, stream, event, end or unknown record whose CRC is valid."""
        take = self.take
        try:
            if tag == TAG_STREAM:
                stream_id, n = STREAM_HEAD.unpack_from(buf, start)
                pos = start + STREAM_HEAD.size
                source = bytes(buf[pos:pos + n]).decode("utf-8")
                pos += n
                (m,) = struct.unpack_from("<H", buf, pos)
                pos += 2
                channel = bytes(buf[pos:pos + m]).decode("utf-8")
                if pos + m != end:
                    raise ValueError("stream record length mismatch")
                self.streams[stream_id] = (source, channel)
            elif tag == TAG_HEADER:
                if not first:
                    raise ValueError("a second header record")
                take.header = _checked_header(_json(buf, start, end), self.name)
                take.has_header = True
            elif tag == TAG_EVENT:
                event = _json(buf, start, end)
                take.events.append(event if isinstance(event, dict) else {"value": event})
            elif tag == TAG_END:
                (count,) = END_BODY.unpack_from(buf, start)
                take.complete = True
                if count != take.samples_read and take.first_damage_offset is None:
                    self.damage(offset, DamageKind.COUNT_MISMATCH,
                                f"end record says {count} samples, read {take.samples_read}", resumed, resumed)
            else:
                take.warnings.append(f"{self.name}: skipped unknown record {tag!r} at byte {offset}")
        except TakeFormatError:
            raise
        except (ValueError, KeyError, struct.error, UnicodeDecodeError, IndexError, RecursionError) as exc:
            # RecursionError: JSON nested deeper than the interpreter's stack (a crafted file)
            self.damage(offset, DamageKind.UNREADABLE, f"unreadable record {tag!r} ({type(exc).__name__})",
                        resumed, resumed)

    def resync(self, start: int) -> int | None:
        """The offset of the next record at or after ``start`` whose length is possible for
        its tag and whose CRC validates, or None when the file ends first. Reads on through
        the file one chunk at a time (only candidate tag bytes are examined)."""
        window = self.window
        crc32 = zlib.crc32
        candidate = start
        while window.need(candidate, RECORD_OVERHEAD):
            found = _next_tag(window.buf, candidate - window.base)
            if found < 0:  # no tag byte in what was read: go on after it (and after any hole)
                candidate = window.skip_holes(window.end)
                continue
            candidate = window.base + found
            if not window.need(candidate, RECORD_OVERHEAD):
                return None
            tag, length = RECORD_HEAD.unpack_from(window.buf, candidate - window.base)
            low, high = BODY_LIMITS[tag]
            if low <= length <= high and window.need(candidate, RECORD_OVERHEAD + length):
                buf = window.buf
                pos = candidate - window.base
                body_end = pos + RECORD_HEAD.size + length
                if crc32(buf[pos:body_end]) == CRC.unpack_from(buf, body_end)[0]:
                    return candidate
            candidate += 1
        return None


def _json(buf, start: int, end: int) -> Any:
    return json.loads(bytes(buf[start:end]).decode("utf-8"))


#: header fields a reader relies on, and the JSON type each must have
_HEADER_FIELDS: dict[str, tuple[type | tuple[type, ...], str]] = {
    "format": (str, "a string"),
    "version": (list, "a list [major, minor] of integers"),
    "created_utc": (str, "a string"),
    "t_host_ns_at_creation": (int, "an integer"),
    "units": (str, "a string"),
    "axes": (str, "a string"),
    "sources": (list, "a list of objects"),
    "metadata": (dict, "an object"),
}


def _checked_header(header: Any, name: str) -> dict[str, Any]:
    """The header, or TakeFormatError naming the file and the first field of a wrong type."""
    if not isinstance(header, dict):
        raise TakeFormatError(f"{name}: the take header is {_json_type(header)}, not a JSON object")
    for field_name, (wanted, described) in _HEADER_FIELDS.items():
        if field_name not in header:
            continue
        value = header[field_name]
        ok = isinstance(value, wanted) and not isinstance(value, bool)
        if ok and field_name == "version":
            ok = len(value) >= 1 and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
        if ok and field_name == "sources":
            ok = all(isinstance(item, dict) for item in value)
            for index, item in enumerate(value if ok else ()):
                for key in ("name", "type"):
                    if key in item and not isinstance(item[key], str):
                        raise TakeFormatError(f"{name}: take header field 'sources[{index}].{key}' must be a "
                                              f"string, not {_json_type(item[key])}")
        if not ok:
            raise TakeFormatError(f"{name}: take header field {field_name!r} must be {described}, "
                                  f"not {_json_type(value)} ({_short(value)})")
    return header


def _json_type(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    return {str: "a string", int: "an integer", float: "a number", list: "a list", dict: "an object"}.get(
        type(value), type(value).__name__)


def _short(value: Any) -> str:
    text = json.dumps(value, ensure_ascii=False, default=str)
    return text if len(text) <= 40 else text[:37] + "..."
