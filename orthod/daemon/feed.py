"""Fan-out of one run's live events to server-sent-event subscribers.

The producer is the hardware worker (store listeners, progress callbacks)
or a handler changing a run's state; the consumers are SSE streams on the
event loop. Publishing never blocks: each subscriber has a bounded queue on
its loop, filled with ``call_soon_threadsafe``; a subscriber that falls that
far behind is cut off with an ``overflow`` event instead of slowing anyone.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from dataclasses import dataclass, field
from typing import Any

from orthod.store import dumps_json

#: SSE event types that are not replayed to late subscribers (one per point).
LIVE_ONLY = frozenset({"sample", "progress"})


@dataclass(frozen=True)
class FeedItem:
    """One server-sent event: ``id`` (sequence), ``event`` (type) and JSON ``data``."""

    seq: int
    kind: str
    data: dict[str, Any] = field(default_factory=dict)

    def encode(self) -> str:
        """The SSE wire form of this item."""
        head = f"id: {self.seq}\n" if self.seq >= 0 else ""
        return f"{head}event: {self.kind}\ndata: {dumps_json(self.data)}\n\n"


END = FeedItem(-1, "end")
OVERFLOW = FeedItem(-1, "overflow", {"reason": "client too slow; events were dropped"})


class Subscription:
    """One SSE client's queue, living on that client's event loop."""

    def __init__(self, loop: asyncio.AbstractEventLoop, limit: int) -> None:
        self.loop = loop
        self.limit = limit
        self.queue: asyncio.Queue[FeedItem] = asyncio.Queue()
        self.overflowed = False

    def push(self, item: FeedItem) -> None:
        """Hand an item to the loop; safe from any thread, never blocks."""
        with contextlib.suppress(RuntimeError):  # the loop has closed: nobody listens
            self.loop.call_soon_threadsafe(self._put, item)

    def _put(self, item: FeedItem) -> None:
        if self.overflowed:
            return
        if item is not END and self.queue.qsize() >= self.limit:
            self.overflowed = True
            while not self.queue.empty():
                self.queue.get_nowait()
            self.queue.put_nowait(OVERFLOW)
            return
        self.queue.put_nowait(item)


class EventFeed:
    """Live events of one active run, with a replayable history of its events."""

    def __init__(self, *, queue_limit: int = 5000, history_limit: int = 20000) -> None:
        self._lock = threading.Lock()
        self._subs: set[Subscription] = set()
        self._history: list[FeedItem] = []
        self._seq = 0
        self._queue_limit = queue_limit
        self._history_limit = history_limit
        self.closed = False

    def publish(self, kind: str, data: dict[str, Any]) -> None:
        """Send one event to every subscriber (any thread; never blocks)."""
        with self._lock:
            if self.closed:
                return
            self._seq += 1
            item = FeedItem(self._seq, kind, data)
            if kind not in LIVE_ONLY and len(self._history) < self._history_limit:
                self._history.append(item)
            for sub in self._subs:
                sub.push(item)

    def subscribe(
        self, loop: asyncio.AbstractEventLoop
    ) -> tuple[Subscription, list[FeedItem], bool]:
        """(subscription, history so far, closed): history and live items never overlap."""
        sub = Subscription(loop, self._queue_limit)
        with self._lock:
            history = list(self._history)
            if not self.closed:
                self._subs.add(sub)
            return sub, history, self.closed

    def unsubscribe(self, sub: Subscription) -> None:
        with self._lock:
            self._subs.discard(sub)

    def close(self) -> None:
        """End every stream (the run is over, or the daemon is stopping)."""
        with self._lock:
            self.closed = True
            for sub in self._subs:
                sub.push(END)
            self._subs.clear()
