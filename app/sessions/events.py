"""Per-session publish/subscribe: the worker publishes, pages and scripts subscribe.

The worker never waits for a subscriber: each subscriber has a small bounded queue, and when it
is full the oldest event is dropped for that subscriber (counted), so a slow client never stalls
mapping. Subscribers on an asyncio loop (the SSE route) are fed through ``call_soon_threadsafe``.
"""

from __future__ import annotations

import asyncio
import threading
from collections import deque
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Event:
    name: str  # "state", "pose", "loop_closure", "end"
    data: dict[str, Any]


@dataclass
class Subscription:
    loop: asyncio.AbstractEventLoop
    maxsize: int = 64
    queue: deque[Event] = field(default_factory=deque)
    ready: asyncio.Event = field(default_factory=asyncio.Event)
    dropped: int = 0
    closed: bool = False

    def _push(self, event: Event) -> None:  # on the subscriber's loop
        if len(self.queue) >= self.maxsize:
            self.queue.popleft()
            self.dropped += 1
        self.queue.append(event)
        self.ready.set()

    async def get(self, timeout: float | None = None) -> Event | None:
        """The next event, or None after ``timeout`` seconds without one."""
        if not self.queue:
            self.ready.clear()
            try:
                await asyncio.wait_for(self.ready.wait(), timeout)
            except asyncio.TimeoutError:
                return None
        return self.queue.popleft() if self.queue else None


class EventBus:
    def __init__(self) -> None:
        self._subs: list[Subscription] = []
        self._lock = threading.Lock()
        self.last: dict[str, Event] = {}  # the newest event of each name (a new subscriber starts from it)

    def subscribe(self, loop: asyncio.AbstractEventLoop, maxsize: int = 64) -> Subscription:
        sub = Subscription(loop, maxsize)
        with self._lock:
            self._subs.append(sub)
            for e in self.last.values():
                sub.queue.append(e)
        return sub

    def unsubscribe(self, sub: Subscription) -> None:
        sub.closed = True
        with self._lock:
            if sub in self._subs:
                self._subs.remove(sub)

    @property
    def subscribers(self) -> int:
        return len(self._subs)

    def publish(self, name: str, data: dict[str, Any]) -> None:
        event = Event(name, data)
        with self._lock:
            self.last[name] = event
            subs = list(self._subs)
        for s in subs:
            try:
                s.loop.call_soon_threadsafe(s._push, event)
            except RuntimeError:  # its loop is closed: the client is gone
                self.unsubscribe(s)
