"""Ctrl-C and SIGTERM during a run: finish the chunk in flight, save, exit."""
from __future__ import annotations

import signal


class Stop:
    """Ctrl-C (SIGINT) and SIGTERM set a flag; the run saves after the chunk in flight and exits."""

    def __init__(self):
        self.requested = False
        self.previous = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            self.previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum, frame):
        self.requested = True

    def __exit__(self, *exc):
        for sig, h in self.previous.items():
            signal.signal(sig, h)
