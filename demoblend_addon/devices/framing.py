"""Byte framing shared by the serial devices: COBS, CRC-16/CCITT-FALSE and a streaming
frame splitter that resynchronises on the 0x00 delimiter after lost or corrupted bytes.

COBS (Consistent Overhead Byte Stuffing) removes every 0x00 from a frame so 0x00 can
delimit frames on the wire; a receiver that joins mid-stream or loses bytes drops at most
the frame it is in and is back in step at the next 0x00.
"""

from __future__ import annotations

import logging

log = logging.getLogger(__name__)

DELIMITER = 0x00

# Longest decoded frame the splitter accepts by default. An MDV1 bundle of 8 sensors is
# 91 bytes; anything much longer on a serial IMU line is noise or a missing delimiter.
DEFAULT_MAX_FRAME = 512


class FramingError(ValueError):
    """A frame that cannot be decoded; `offset` is the byte position of the damage."""

    def __init__(self, message: str, offset: int | None = None):
        super().__init__(message if offset is None else f"{message} (at byte offset {offset})")
        self.offset = offset


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode `data` (no trailing delimiter); the result contains no 0x00."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                # A full block has no implied zero after it (code 0xFF).
                out.append(0xFF)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(encoded: bytes) -> bytes:
    """Decode one COBS frame (delimiter already removed). Raises FramingError."""
    out = bytearray()
    pos = 0
    length = len(encoded)
    if length == 0:
        raise FramingError("empty COBS frame", 0)
    while pos < length:
        code = encoded[pos]
        if code == 0:
            raise FramingError("zero byte inside a COBS frame", pos)
        end = pos + code
        if end > length:
            raise FramingError(f"COBS block of {code - 1} bytes runs past the frame end ({length} bytes)", pos)
        block = encoded[pos + 1:end]
        if DELIMITER in block:
            raise FramingError("zero byte inside a COBS frame", pos + 1 + block.index(DELIMITER))
        out += block
        pos = end
        # Every block but a full one (0xFF) and the last one is followed by an implied zero.
        if code != 0xFF and pos < length:
            out.append(0)
    return bytes(out)


def crc16_ccitt_false(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no final XOR.

    `crc16_ccitt_false(b"123456789") == 0x29B1`. Pass a previous result as `crc` to
    continue over more data.
    """
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def _build_crc_table() -> tuple[int, ...]:
    table = []
    for high in range(256):
        table.append(crc16_ccitt_false(bytes([high]), 0))
    return tuple(table)


_CRC_TABLE = _build_crc_table()


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """Table-driven CRC-16/CCITT-FALSE; same result as `crc16_ccitt_false`, several times faster."""
    table = _CRC_TABLE
    for byte in data:
        crc = ((crc << 8) & 0xFFFF) ^ table[((crc >> 8) ^ byte) & 0xFF]
    return crc


class CobsFrameSplitter:
    """Cuts a byte stream into COBS frames at 0x00 and decodes them.

    `feed(chunk)` returns the decoded frames completed by `chunk`. A frame that does not
    decode, or that grows past `max_frame` bytes before its delimiter, is dropped and
    counted in `malformed`; the splitter then waits for the next 0x00, so one lost byte
    costs one frame. Empty frames (consecutive delimiters, as senders emit to flush the
    line) are ignored.
    """

    def __init__(self, max_frame: int = DEFAULT_MAX_FRAME):
        # COBS adds one byte per 254, plus the leading code byte.
        self.max_encoded = max_frame + max_frame // 254 + 1
        self.max_frame = max_frame
        self._buffer = bytearray()
        self._discarding = False   # inside an oversized frame, skipping to the next 0x00
        self.frames = 0
        self.malformed = 0
        self.bytes_in = 0
        self.last_error: str | None = None

    def reset(self) -> None:
        """Forget a partial frame (after a reconnect, the first bytes are mid-frame)."""
        self._buffer.clear()
        self._discarding = False

    def feed(self, chunk: bytes) -> list[bytes]:
        self.bytes_in += len(chunk)
        frames: list[bytes] = []
        start = 0
        while True:
            end = chunk.find(DELIMITER, start)
            piece = chunk[start:] if end < 0 else chunk[start:end]
            if not self._discarding:
                self._buffer += piece
                if len(self._buffer) > self.max_encoded:
                    self._count_bad(f"frame longer than {self.max_frame} bytes without a delimiter")
                    self._buffer.clear()
                    self._discarding = True
            if end < 0:
                return frames
            if self._discarding:
                self._discarding = False
            elif self._buffer:
                try:
                    decoded = cobs_decode(bytes(self._buffer))
                except FramingError as exc:
                    self._count_bad(str(exc))
                else:
                    if len(decoded) > self.max_frame:
                        self._count_bad(f"frame of {len(decoded)} bytes is longer than {self.max_frame}")
                    else:
                        frames.append(decoded)
                        self.frames += 1
                self._buffer.clear()
            start = end + 1

    def _count_bad(self, reason: str) -> None:
        self.malformed += 1
        self.last_error = reason
        log.debug("dropped a COBS frame: %s", reason)


def encode_frame(body: bytes) -> bytes:
    """COBS-encode `body` and append the delimiter: the bytes that go on the wire."""
    return cobs_encode(body) + bytes([DELIMITER])
