"""A background thread that keeps an emulator's motion up to date when nobody asks.

An emulator computes where its axes are from the clock alone (a move's
profile is known once it starts), so a query brings them up to date by
itself; but the rulers and the sensors read the same physical model, and
they must see the stage move between queries too. The ticker calls
``advance()`` every ``period_s`` of wall time until stopped. GRBL's and
Zaber's emulators share it.
"""

from __future__ import annotations

import threading
from collections.abc import Callable


class MotionTicker:
    """Calls ``advance`` every ``period_s`` (wall time, s) between ``start()`` and ``stop()``."""

    def __init__(self, advance: Callable[[], None], name: str, period_s: float = 0.002) -> None:
        self._advance = advance
        self._name = name
        self._period_s = period_s
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        self._stop.clear()
        self._thread = threading.Thread(target=self._loop, name=self._name, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop ticking; waits up to 5 s for the thread (it never blocks longer than a tick)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
            self._thread = None

    def _loop(self) -> None:
        while not self._stop.wait(self._period_s):
            self._advance()
