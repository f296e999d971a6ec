"""The one thread that touches the bench.

Every device access of the daemon — a whole campaign, a reading, a move —
is a job on this thread's queue, executed in order. HTTP handlers submit
jobs and await their futures; they never call a device themselves, so one
bus has one owner and a slow client cannot hold the hardware.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any, TypeVar

from drivers.base import Bench

T = TypeVar("T")
_STOP = object()


class BenchWorker:
    """Owns ``bench`` and runs jobs ``fn(bench)`` one at a time on its thread."""

    def __init__(self, bench: Bench, *, name: str = "orthod-bench") -> None:
        self.bench = bench
        self._jobs: queue.Queue[Any] = queue.Queue()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._busy = threading.Event()
        self._stopping = False

    def start(self) -> None:
        self._thread.start()

    @property
    def busy(self) -> bool:
        """True while a job is executing."""
        return self._busy.is_set()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def submit(self, fn: Callable[[Bench], T]) -> Future[T]:
        """Queue ``fn``; its result (or exception) arrives in the returned future."""
        fut: Future[T] = Future()
        if self._stopping:
            fut.set_exception(RuntimeError("the daemon is shutting down"))
            return fut
        self._jobs.put((fn, fut))
        return fut

    def _loop(self) -> None:
        while True:
            job = self._jobs.get()
            if job is _STOP:
                break
            fn, fut = job
            if not fut.set_running_or_notify_cancel():
                continue
            self._busy.set()
            try:
                fut.set_result(fn(self.bench))
            except BaseException as exc:  # the future carries it to whoever waits
                fut.set_exception(exc)
            finally:
                self._busy.clear()
        # refuse what was queued behind the stop
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                break
            if job is not _STOP and job[1].set_running_or_notify_cancel():
                job[1].set_exception(RuntimeError("the daemon is shutting down"))

    def stop(self, timeout: float | None = None) -> bool:
        """Finish the current job, refuse the rest, end the thread. True if it ended."""
        self._stopping = True
        self._jobs.put(_STOP)
        if self._thread.is_alive():
            self._thread.join(timeout)
        return not self._thread.is_alive()
