"""SIGINT/SIGTERM set a stop event while a simulator command runs; the old handlers come back after."""

from __future__ import annotations

import contextlib
import signal
import threading


@contextlib.contextmanager
def stop_on_signals(stop: threading.Event):
    """Within the block, SIGINT and SIGTERM set ``stop`` (a clean shutdown) instead of raising."""
    old = {s: signal.signal(s, lambda signum, frame: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield stop
    finally:
        for s, h in old.items():
            signal.signal(s, h)
