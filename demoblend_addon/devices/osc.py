"""OSC 1.0 packet parser: pure ``bytes -> messages``, bundles recursed, never raises on bad input.

Supported argument type tags: ``i`` int32, ``f`` float32, ``s``/``S`` string/symbol, ``b``
blob, ``h`` int64, ``t`` timetag, ``d`` float64, ``c`` char, ``r`` RGBA (u32), ``m`` MIDI
(4 bytes), ``T`` True, ``F`` False, ``N`` None, ``I`` impulse (``None``), and ``[``...``]``
arrays (nested tuples). OSC is big-endian; strings are NUL-terminated and padded to 4 bytes.
A bundle is ``"#bundle\\0"``, a u64 timetag, then elements each preceded by an int32 size.

Damage is counted, not raised: a message that cannot be decoded counts one malformed and
is skipped; inside a bundle, the other elements are still read (their sizes are known).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

BUNDLE_TAG = b"#bundle\x00"
MAX_BUNDLE_DEPTH = 8

_I32 = struct.Struct(">i")
_U32 = struct.Struct(">I")
_I64 = struct.Struct(">q")
_U64 = struct.Struct(">Q")
_F32 = struct.Struct(">f")
_F64 = struct.Struct(">d")
_FIXED = {
    "i": (_I32, 4), "f": (_F32, 4), "h": (_I64, 8), "t": (_U64, 8), "d": (_F64, 8),
    "r": (_U32, 4),
}
_CONSTANTS = {"T": True, "F": False, "N": None, "I": None}
# fast path for the common all-float tails of VMC messages: ",sfffffff" etc.
_FLOAT_RUNS = {n: struct.Struct(">" + "f" * n) for n in range(1, 33)}


class OscError(ValueError):
    """Raised internally for one undecodable message; never escapes :func:`parse_packet`."""


@dataclass(frozen=True, slots=True)
class OscMessage:
    address: str
    args: tuple
    timetag: int | None = None  # the enclosing bundle's OSC timetag (None outside bundles)


def _read_string(data: bytes, pos: int, end: int) -> tuple[str, int]:
    nul = data.find(b"\x00", pos, end)
    if nul < 0:
        raise OscError(f"unterminated string at byte {pos}")
    text = data[pos:nul].decode("utf-8", "replace")
    next_pos = (nul + 4) & ~3
    if next_pos > end:
        raise OscError(f"string padding runs past the end at byte {pos}")
    return text, next_pos


def parse_message(data: bytes, start: int = 0, end: int | None = None, timetag: int | None = None) -> OscMessage:
    """Decode one OSC message in ``data[start:end]``; raises :class:`OscError` if malformed."""
    if end is None:
        end = len(data)
    if end - start < 4 or data[start] != 0x2F:  # '/'
        raise OscError(f"not an OSC message at byte {start}")
    address, pos = _read_string(data, start, end)
    if pos >= end:  # OSC 1.0 allows a missing type tag string (no arguments)
        return OscMessage(address, (), timetag)
    if data[pos] != 0x2C:  # ','
        raise OscError(f"missing type tag string at byte {pos}")
    tags, pos = _read_string(data, pos, end)
    tags = tags[1:]
    # fast path: only floats after an optional leading string (VMC, most controllers)
    stripped = tags.lstrip("s")
    if stripped and len(tags) - len(stripped) <= 1 and stripped == "f" * len(stripped) \
            and len(stripped) in _FLOAT_RUNS:
        args: list = []
        if len(stripped) != len(tags):
            text, pos = _read_string(data, pos, end)
            args.append(text)
        run = _FLOAT_RUNS[len(stripped)]
        if pos + run.size > end:
            raise OscError(f"message {address} is {pos + run.size - end} bytes short")
        args.extend(run.unpack_from(data, pos))
        return OscMessage(address, tuple(args), timetag)
    stack: list[list] = [[]]
    for tag in tags:
        fixed = _FIXED.get(tag)
        if fixed is not None:
            codec, size = fixed
            if pos + size > end:
                raise OscError(f"message {address}: argument {tag!r} runs past the end")
            stack[-1].append(codec.unpack_from(data, pos)[0])
            pos += size
        elif tag == "s" or tag == "S":
            text, pos = _read_string(data, pos, end)
            stack[-1].append(text)
        elif tag in _CONSTANTS:
            stack[-1].append(_CONSTANTS[tag])
        elif tag == "b":
            if pos + 4 > end:
                raise OscError(f"message {address}: blob size runs past the end")
            (size,) = _I32.unpack_from(data, pos)
            pos += 4
            if size < 0 or pos + size > end:
                raise OscError(f"message {address}: blob of {size} bytes runs past the end")
            stack[-1].append(bytes(data[pos:pos + size]))
            pos = (pos + size + 3) & ~3
        elif tag == "c":
            if pos + 4 > end:
                raise OscError(f"message {address}: char runs past the end")
            stack[-1].append(chr(_U32.unpack_from(data, pos)[0] & 0x10FFFF))
            pos += 4
        elif tag == "m":
            if pos + 4 > end:
                raise OscError(f"message {address}: MIDI runs past the end")
            stack[-1].append(bytes(data[pos:pos + 4]))
            pos += 4
        elif tag == "[":
            stack.append([])
        elif tag == "]":
            if len(stack) == 1:
                raise OscError(f"message {address}: unbalanced ']'")
            inner = stack.pop()
            stack[-1].append(tuple(inner))
        else:
            raise OscError(f"message {address}: unknown type tag {tag!r}")
    if len(stack) != 1:
        raise OscError(f"message {address}: unbalanced '['")
    return OscMessage(address, tuple(stack[0]), timetag)


def parse_packet(data: bytes) -> tuple[list[OscMessage], int]:
    """All messages of one OSC packet (bundles flattened, in order) and the malformed count.

    Never raises for any input bytes."""
    messages: list[OscMessage] = []
    malformed = _parse_element(bytes(data) if not isinstance(data, bytes) else data,
                               0, len(data), None, 0, messages)
    return messages, malformed


def _parse_element(data: bytes, start: int, end: int, timetag: int | None, depth: int,
                   out: list[OscMessage]) -> int:
    if data.startswith(BUNDLE_TAG, start, end) and end - start >= len(BUNDLE_TAG):
        if depth >= MAX_BUNDLE_DEPTH or end - start < 16:
            return 1
        (bundle_time,) = _U64.unpack_from(data, start + 8)
        pos = start + 16
        malformed = 0
        while pos < end:
            if pos + 4 > end:
                return malformed + 1
            (size,) = _I32.unpack_from(data, pos)
            pos += 4
            if size <= 0 or size % 4 or pos + size > end:
                return malformed + 1  # the rest of the bundle cannot be framed
            malformed += _parse_element(data, pos, pos + size, bundle_time, depth + 1, out)
            pos += size
        return malformed
    try:
        out.append(parse_message(data, start, end, timetag))
    except (OscError, struct.error, IndexError):
        return 1
    return 0


# ----- encoding (for tests, benchmarks and simple senders) -------------------------------
def _pad(raw: bytes) -> bytes:
    return raw + b"\x00" * (4 - len(raw) % 4)


def encode_message(address: str, *args: object) -> bytes:
    """Encode a message with ``i`` (int), ``f`` (float), ``s`` (str), ``b`` (bytes), T/F/N."""
    tags = ","
    payload = []
    for arg in args:
        if arg is True:
            tags += "T"
        elif arg is False:
            tags += "F"
        elif arg is None:
            tags += "N"
        elif isinstance(arg, int):
            tags += "i"
            payload.append(_I32.pack(arg))
        elif isinstance(arg, float):
            tags += "f"
            payload.append(_F32.pack(arg))
        elif isinstance(arg, str):
            tags += "s"
            payload.append(_pad(arg.encode("utf-8")))
        elif isinstance(arg, (bytes, bytearray)):
            tags += "b"
            raw = bytes(arg)
            payload.append(_I32.pack(len(raw)) + raw + b"\x00" * (-len(raw) % 4))
        else:
            raise TypeError(f"cannot encode {type(arg).__name__} as an OSC argument")
    return _pad(address.encode("utf-8")) + _pad(tags.encode("ascii")) + b"".join(payload)


def encode_bundle(elements: list[bytes], timetag: int = 1) -> bytes:
    """A bundle of already-encoded messages or bundles (timetag 1 = "immediately")."""
    return BUNDLE_TAG + _U64.pack(timetag) + b"".join(_I32.pack(len(e)) + e for e in elements)
