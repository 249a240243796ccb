"""Writing take files: `TakeWriter`, an append-only, crash-safe sink for every sample of a session."""

from __future__ import annotations

import datetime
import json
import logging
import os
import struct
import threading
import time
from pathlib import Path
from typing import Any, Iterable

from .sample import Sample
from .take_format import (
    AXES, END_BODY, MAGIC, PREAMBLE, STREAM_HEAD, TAG_END, TAG_EVENT, TAG_HEADER, TAG_SAMPLE, TAG_STREAM,
    VERSION_MAJOR, VERSION_MINOR, encode_name, encode_sample, frame_record, json_record_body,
)

log = logging.getLogger(__name__)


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
        body = json_record_body(header, "header")
        try:
            self._file = open(self.path, "wb" if overwrite else "xb")
        except FileExistsError:
            raise FileExistsError(f"take file {self.path} already exists (pass overwrite=True to replace it)") from None
        self._file.write(PREAMBLE.pack(MAGIC, VERSION_MAJOR, VERSION_MINOR) + frame_record(TAG_HEADER, body))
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
                src, chan = encode_name(sample.source), encode_name(sample.channel)
                chunks.append(frame_record(TAG_STREAM, b"".join(
                    (STREAM_HEAD.pack(stream_id, len(src)), src, struct.pack("<H", len(chan)), chan))))
            chunks.append(frame_record(TAG_SAMPLE, encode_sample(sample, stream_id)))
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
            self._file.write(frame_record(TAG_EVENT, json.dumps(note, ensure_ascii=False).encode("utf-8")))
            self._dirty = True

    def extend(self, samples: Iterable[Sample]) -> None:
        for sample in samples:
            self.append(sample)

    def add_event(self, event: dict[str, Any]) -> None:
        """Append a JSON event (a note, a calibration snapshot, ...)."""
        body = json_record_body(event, "event")
        with self._lock:
            if self._closed:
                raise ValueError(f"take file {self.path} is closed")
            self._file.write(frame_record(TAG_EVENT, body))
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
                self._file.write(frame_record(TAG_END, END_BODY.pack(self.samples_written)))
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
