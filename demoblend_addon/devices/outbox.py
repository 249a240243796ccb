"""The coalescing outbox of a source: output commands waiting for the reader thread to write them.

State commands (a ``coalesce_key``) replace a pending one with the same key; one-shot
commands with a deadline are dropped when still queued after it; when full, the oldest
command without a key is dropped first. The rules are in the docstring of :mod:`.source`.
"""

from __future__ import annotations

import collections
import threading
from typing import Any, Callable

from .source_records import SourceStats

#: one queued command: (command, coalesce key or None, expiry deadline on the source's clock or None)
OutboxEntry = tuple[Any, Any, "float | None"]


class Outbox:
    """A bounded command queue; counts what it coalesces, drops and expires in ``stats``.
    Thread-safe: ``put`` from any thread, ``pop``/``requeue`` from the writing thread."""

    def __init__(self, stats: SourceStats) -> None:
        self.stats = stats
        self._lock = threading.Lock()
        self._entries: collections.deque[OutboxEntry] = collections.deque()

    def __len__(self) -> int:
        return len(self._entries)

    def put(self, command: Any, key: Any, deadline: float | None, maxlen: int) -> None:
        """Queue a command; at most ``maxlen`` wait (the source's ``outbox_maxlen``, read per call
        because tests and sources change it per instance)."""
        with self._lock:
            entries = self._entries
            if key is not None:
                kept = [entry for entry in entries if entry[1] != key]
                if len(kept) != len(entries):
                    self.stats.send_coalesced += len(entries) - len(kept)
                    entries.clear()
                    entries.extend(kept)
            if len(entries) >= maxlen:
                victim = next((entry for entry in entries if entry[1] is None), entries[0])
                entries.remove(victim)
                self.stats.send_dropped += 1
            entries.append((command, key, deadline))

    def pop(self, clock: Callable[[], float]) -> OutboxEntry | None:
        """The next entry that has not expired on ``clock`` (expired ones are counted and dropped)."""
        now = None
        with self._lock:
            entries = self._entries
            while entries:
                entry = entries.popleft()
                deadline = entry[2]
                if deadline is not None:
                    now = clock() if now is None else now
                    if now > deadline:
                        self.stats.send_expired += 1
                        continue
                return entry
        return None

    def requeue(self, entry: OutboxEntry) -> None:
        """Put an entry that failed to write back in front -- unless a newer state with the
        same key was queued meanwhile, which supersedes it."""
        with self._lock:
            key = entry[1]
            if key is not None and any(other[1] == key for other in self._entries):
                self.stats.send_coalesced += 1
                return
            self._entries.appendleft(entry)
