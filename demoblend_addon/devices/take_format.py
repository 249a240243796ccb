"""The take file format's constants and record framing: preamble, tags, record CRC, the sample record's layout.

The format itself is specified in the docstring of :mod:`.takefile`."""

from __future__ import annotations

import json
import math
import struct
import zlib
from typing import Any

from .sample import Kind, Sample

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
DATA_STRUCTS = [struct.Struct(f"<{n}d") for n in range(MAX_DATA_VALUES + 1)]

AXES = "blender: right-handed, Z up; quaternions w,x,y,z"

#: the longest JSON record (header, event) a reader accepts, and a writer writes
MAX_JSON_RECORD = 16 << 20
_MIN_SAMPLE_BODY = SAMPLE_HEAD.size + 1
_MAX_SAMPLE_BODY = SAMPLE_HEAD.size + 16 + 1 + 8 * MAX_DATA_VALUES
#: (shortest, longest) body of each known tag: a length outside it is damage, not a record
BODY_LIMITS = {
    TAG_HEADER: (2, MAX_JSON_RECORD),
    TAG_STREAM: (STREAM_HEAD.size + 2, STREAM_HEAD.size + 2 + 2 * 0xFFFF),
    TAG_SAMPLE: (_MIN_SAMPLE_BODY, _MAX_SAMPLE_BODY),
    TAG_EVENT: (2, MAX_JSON_RECORD),
    TAG_END: (END_BODY.size, END_BODY.size),
}
UNKNOWN_TAG_LIMITS = (0, MAX_JSON_RECORD)
#: bytes of a record around its body: the tag and length before it, the CRC after it
RECORD_OVERHEAD = RECORD_HEAD.size + CRC.size


class TakeFormatError(ValueError):
    """The file is not a take file (wrong magic, a newer major version, a header field of
    the wrong type); the message names the file (and the field)."""


class TakeFileTypeError(TakeFormatError):
    """The path is a directory, a FIFO, a device or a socket: refused before any read."""


def frame_record(tag: bytes, body: bytes) -> bytes:
    head = RECORD_HEAD.pack(tag, len(body))
    return head + body + CRC.pack(zlib.crc32(body, zlib.crc32(head)))


def json_record_body(value: Any, what: str) -> bytes:
    body = json.dumps(value, ensure_ascii=False, allow_nan=False).encode("utf-8")
    if len(body) > MAX_JSON_RECORD:
        raise ValueError(f"take {what} of {len(body)} bytes is over the {MAX_JSON_RECORD}-byte limit of a JSON record")
    return body


def encode_name(text: str) -> bytes:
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
    return b"".join((head, *parts, U8.pack(len(data)), DATA_STRUCTS[len(data)].pack(*data)))


def decode_sample(data: bytes, start: int, end: int, streams: dict[int, tuple[str, str]]) -> Sample:
    """The Sample of the ``D`` record body ``data[start:end]``; KeyError for a stream not defined
    (yet), ValueError / struct.error / IndexError for a body that does not decode."""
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
    values = DATA_STRUCTS[count].unpack_from(data, pos)
    kind = CODE_KINDS[kind_code]
    if kind is Kind.BUTTONS:
        values = tuple(int(v) if math.isfinite(v) else 0 for v in values)
    source, channel = streams[stream_id]
    return Sample(source, channel, t_host_ns, t_device, seq, kind, values, flags)
