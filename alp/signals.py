"""Stopping a long job cleanly: the first SIGINT/SIGTERM asks it to stop after the current step
(so it can save a checkpoint and resume exactly), a second one stops it at once."""
from __future__ import annotations

import signal


class GracefulStop:
    """Context manager that turns SIGINT and SIGTERM into ``requested = True``.

    ``what`` names the unit of work in the message (``"update"``, ``"step"``). The previous
    handlers come back on exit. Outside the main thread (where Python cannot install handlers)
    or with ``enabled=False`` (a non-main DD-PPO rank, which learns of a stop from rank 0), it
    installs nothing and ``requested`` stays False.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, what: str, enabled: bool = True):
        self.what = what
        self.enabled = enabled
        self.requested = False
        self._old: dict = {}

    def __enter__(self) -> "GracefulStop":
        if self.enabled:
            for sig in self.SIGNALS:
                try:
                    self._old[sig] = signal.signal(sig, self._handle)
                except ValueError:  # not the main thread
                    pass
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._old.items():
            signal.signal(sig, handler)
        self._old.clear()

    def _handle(self, signum, frame) -> None:
        if self.requested:  # a second signal: stop now
            raise KeyboardInterrupt
        print(f"\nalp pretrain: got signal {signum}; saving a checkpoint after this {self.what}", flush=True)
        self.requested = True
