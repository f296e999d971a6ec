"""Fan-out of one run's live events to server-sent-event subscribers.

The producer is the hardware worker (store listeners, progress callbacks)
or a handler changing a run's state; the consumers are SSE streams on the
event loop. A run must never wait for its audience, however large or slow:

- publishing never blocks and costs the producer the same with 1 or 200
  subscribers: the item is appended to a pending list and the event loop is
  woken once per batch (one ``call_soon_threadsafe`` however many
  subscribers and items), not once per subscriber;
- each event is encoded to its SSE wire form once (:attr:`FeedItem.wire`),
  shared by every subscriber;
- each subscriber has a bounded backlog; a stream writes its whole backlog
  in one chunk when it gets to run, and one that falls ``queue_limit``
  events behind (a client that does not read) is cut off with an
  ``overflow`` event instead of slowing anyone.

A subscriber that arrives late gets the run so far first: every event and
every ``sample`` (the README promises every sample), and of the
``progress`` events only the newest, which supersedes the others.
"""

from __future__ import annotations

import asyncio
import contextlib
import threading
from collections import deque
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

from orthod.store import dumps_json

#: SSE event types of which a late subscriber gets only the newest (each supersedes
#: the one before: ``progress`` carries the counts so far)
LATEST_ONLY = frozenset({"progress"})
#: items kept for late subscribers: a campaign's events and its samples (at most
#: orthod.config.MAX_TOTAL_POINTS, 100 000, of them)
HISTORY_LIMIT = 200_000


@dataclass(frozen=True)
class FeedItem:
    """One server-sent event: ``id`` (sequence), ``event`` (type) and JSON ``data``."""

    seq: int
    kind: str
    data: dict[str, Any] = field(default_factory=dict)

    @cached_property
    def wire(self) -> str:
        """The SSE wire form, computed once however many streams send it."""
        head = f"id: {self.seq}\n" if self.seq >= 0 else ""
        return f"{head}event: {self.kind}\ndata: {dumps_json(self.data)}\n\n"

    def encode(self) -> str:
        """The SSE wire form of this item."""
        return self.wire


END = FeedItem(-1, "end")
OVERFLOW = FeedItem(-1, "overflow", {"reason": "client too slow; events were dropped"})


class Subscription:
    """One SSE client's backlog, living on that client's event loop."""

    def __init__(self, loop: asyncio.AbstractEventLoop, limit: int) -> None:
        self.loop = loop
        self.limit = limit
        self._items: deque[FeedItem] = deque()
        self._ready = asyncio.Event()
        self.overflowed = False
        self.ended = False

    def put(self, item: FeedItem) -> None:
        """Add an item (on the loop's thread)."""
        if self.ended:
            return
        if item is END:
            self._items.append(END)
            self.ended = True
        elif len(self._items) >= self.limit:
            self.overflowed = self.ended = True
            self._items.clear()
            self._items.append(OVERFLOW)
        else:
            self._items.append(item)
        self._ready.set()

    async def batch(self, timeout_s: float) -> list[FeedItem]:
        """Everything queued, waiting up to ``timeout_s`` for something ([] on timeout)."""
        if not self._items:
            self._ready.clear()
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._ready.wait(), timeout_s)
        items = list(self._items)
        self._items.clear()
        return items


class _LoopFanout:
    """The subscribers on one event loop, and the items waiting to reach them."""

    def __init__(self, loop: asyncio.AbstractEventLoop) -> None:
        self.loop = loop
        self.subs: set[Subscription] = set()
        self.pending: list[FeedItem] = []
        self.scheduled = False


class EventFeed:
    """Live events of one active run, with a replayable history of its events."""

    def __init__(self, *, queue_limit: int = 2000, history_limit: int = HISTORY_LIMIT) -> None:
        self._lock = threading.Lock()
        self._loops: dict[asyncio.AbstractEventLoop, _LoopFanout] = {}
        self._history: list[FeedItem] = []
        self._latest: dict[str, FeedItem] = {}  # kind → newest item of LATEST_ONLY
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
            if kind in LATEST_ONLY:
                self._latest[kind] = item
            elif len(self._history) < self._history_limit:
                self._history.append(item)
            self._queue(item)

    def _queue(self, item: FeedItem) -> None:
        """Under the lock: hand ``item`` to every loop with subscribers, one wake-up per batch."""
        for fan in self._loops.values():
            fan.pending.append(item)
            if not fan.scheduled:
                fan.scheduled = True
                with contextlib.suppress(RuntimeError):  # the loop has closed: nobody listens
                    fan.loop.call_soon_threadsafe(self._deliver, fan)

    def _deliver(self, fan: _LoopFanout) -> None:
        """On the loop: every pending item to every subscriber of that loop."""
        with self._lock:
            items, fan.pending, fan.scheduled = fan.pending, [], False
            subs = list(fan.subs)
        for item in items:
            _ = item.wire  # encode here, once, rather than in each stream
            for sub in subs:
                sub.put(item)

    def subscribe(
        self, loop: asyncio.AbstractEventLoop
    ) -> tuple[Subscription, list[FeedItem], bool]:
        """(subscription, history so far, closed): history and live items never overlap.

        The history is every item so far (events and samples) in order, then the
        newest of each :data:`LATEST_ONLY` kind."""
        sub = Subscription(loop, self._queue_limit)
        with self._lock:
            history = [*self._history, *sorted(self._latest.values(), key=lambda i: i.seq)]
            if not self.closed:
                fan = self._loops.get(loop)
                if fan is None:
                    fan = self._loops[loop] = _LoopFanout(loop)
                fan.subs.add(sub)
            return sub, history, self.closed

    def unsubscribe(self, sub: Subscription) -> None:
        with self._lock:
            fan = self._loops.get(sub.loop)
            if fan is not None:
                fan.subs.discard(sub)

    @property
    def subscribers(self) -> int:
        with self._lock:
            return sum(len(f.subs) for f in self._loops.values())

    def close(self) -> None:
        """End every stream (the run is over, or the daemon is stopping)."""
        with self._lock:
            if self.closed:
                return
            self.closed = True
            self._queue(END)
