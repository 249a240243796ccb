"""Shared fixtures for the device tests: nothing may leave a thread or a socket behind."""

from __future__ import annotations

import os
import threading
import time

import pytest


def _open_sockets() -> set[str]:
    fd_dir = "/proc/self/fd"
    found = set()
    try:
        names = os.listdir(fd_dir)
    except OSError:
        return found
    for name in names:
        try:
            target = os.readlink(os.path.join(fd_dir, name))
        except OSError:
            continue
        if target.startswith("socket:"):
            found.add(f"{name}->{target}")
    return found


@pytest.fixture(autouse=True)
def no_leftover_threads_or_sockets():
    threads_before = set(threading.enumerate())
    sockets_before = _open_sockets()
    yield
    deadline = time.monotonic() + 2.0
    while True:
        extra_threads = [t for t in threading.enumerate() if t not in threads_before and t.is_alive()]
        extra_sockets = _open_sockets() - sockets_before
        if not extra_threads and not extra_sockets:
            return
        if time.monotonic() > deadline:
            break
        time.sleep(0.02)
    assert not extra_threads, f"threads left behind: {[t.name for t in extra_threads]}"
    assert not extra_sockets, f"sockets left behind: {sorted(extra_sockets)}"


def _wait_until(predicate, timeout_s: float = 3.0, interval_s: float = 0.005) -> bool:
    """Poll ``predicate`` until it is true or the timeout passes (a bound for every wait)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(interval_s)
    return bool(predicate())


@pytest.fixture
def wait_until():
    """``wait_until(predicate, timeout_s=3.0)``: poll until true; returns the last result."""
    return _wait_until
