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
crash loses at most that much. JSON records (``H``, ``J``) are at most 16 MiB.

Reading (:func:`read_take`, :func:`stream_take`, :func:`parse_take`) never gives up on
damage: every record before it is returned, then the reader resynchronises -- it scans for
the next ``S``/``D``/``J``/``E`` record whose length is possible for its tag and whose CRC
validates -- and goes on. The result is structured (:class:`Take`): ``damage`` lists each
:class:`TakeDamage` (byte offset, :class:`DamageKind`, bytes skipped, where reading
resumed), ``complete`` says an end record was read; ``warnings`` says the same in words,
for people only. The file is streamed in 1 MiB chunks (memory: the longest record plus a
chunk, and the samples kept) and the holes of a sparse file are skipped (``SEEK_DATA``).
A directory, FIFO or device is refused before it is opened for reading; a header field of
the wrong type is refused naming the file and the field. Unknown record tags with a valid
CRC are skipped (forward compatibility). No pickle, no eval: JSON and fixed binary layouts
only.

The format lives in three rooms -- :mod:`.take_format` (constants, record framing, the
sample layout), :mod:`.take_writer` (:class:`TakeWriter`) and :mod:`.take_reader` (the
reader, its damage and resync); this module is their public entry point.
"""

from __future__ import annotations

from .take_format import (
    AXES, CRC, MAGIC, MAX_JSON_RECORD, PREAMBLE, RECORD_HEAD, SAMPLE_HEAD, STREAM_HEAD, TAG_END, TAG_EVENT,
    TAG_HEADER, TAG_SAMPLE, TAG_STREAM, TAKE_SUFFIX, VERSION_MAJOR, VERSION_MINOR, TakeFileTypeError,
    TakeFormatError,
)
from .take_reader import DamageKind, Take, TakeDamage, parse_take, read_take, stream_take
from .take_writer import TakeWriter

__all__ = [
    "AXES", "CRC", "MAGIC", "MAX_JSON_RECORD", "PREAMBLE", "RECORD_HEAD", "SAMPLE_HEAD", "STREAM_HEAD",
    "TAG_END", "TAG_EVENT", "TAG_HEADER", "TAG_SAMPLE", "TAG_STREAM", "TAKE_SUFFIX", "VERSION_MAJOR",
    "VERSION_MINOR", "DamageKind", "Take", "TakeDamage", "TakeFileTypeError", "TakeFormatError", "TakeWriter",
    "parse_take", "read_take", "stream_take",
]
