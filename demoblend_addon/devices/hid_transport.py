"""HID transport: one small interface over both hidapi bindings that import as `hid`."""

from __future__ import annotations

import logging
from typing import Any

from .source import FatalSourceError, TransportLost

log = logging.getLogger(__name__)


class HidAdapter:
    """One small interface over both `hid` bindings: `read(size, timeout_ms) -> bytes`
    (b"" on timeout), `write(bytes)`, `close()`. Errors become TransportLost."""

    def __init__(self, module: Any, path: bytes):
        self.module = module
        self.path = path
        self._errors = tuple(e for e in (getattr(module, "HIDException", None), OSError, ValueError)
                             if isinstance(e, type))
        if hasattr(module, "device"):        # PyPI "hidapi" (cython)
            self.binding = "hidapi"
            device = module.device()
            try:
                device.open_path(path)
                # This binding's read(n, 0) is hid_read(), which blocks forever on a
                # blocking handle; non-blocking makes a zero timeout mean "poll".
                device.set_nonblocking(1)
            except self._errors as exc:
                raise TransportLost(f"cannot open HID device {path!r}: {exc}") from exc
        elif hasattr(module, "Device"):      # PyPI "hid" (ctypes)
            self.binding = "hid"
            try:
                device = module.Device(path=path)
            except self._errors as exc:
                raise TransportLost(f"cannot open HID device {path!r}: {exc}") from exc
        else:
            raise FatalSourceError(f"module {getattr(module, '__name__', module)!r} is not a hidapi binding")
        self._device = device

    def read(self, size: int, timeout_ms: int) -> bytes:
        try:
            if self.binding == "hidapi":
                data = self._device.read(size, timeout_ms)
            else:
                data = self._device.read(size, timeout=timeout_ms)
        except self._errors as exc:
            raise TransportLost(f"HID read from {self.path!r} failed: {exc}") from exc
        if data is None:
            return b""
        return bytes(data)

    def write(self, data: bytes) -> None:
        try:
            written = self._device.write(bytes(data))
        except self._errors as exc:
            raise TransportLost(f"HID write to {self.path!r} failed: {exc}") from exc
        if written is not None and written < 0:
            raise TransportLost(f"HID write to {self.path!r} failed (result {written})")

    def close(self) -> None:
        try:
            self._device.close()
        except Exception:  # the device may already be gone; closing is best effort
            log.debug("error closing HID device %r", self.path, exc_info=True)


def import_hid():
    try:
        import hid
    except ImportError as exc:
        raise FatalSourceError("no hidapi binding installed (PyPI 'hidapi' or 'hid', which needs the system "
                               f"libhidapi); the WiiMote is unavailable ({exc})") from exc
    return hid
