"""Wake-ups between the parts of the server: "something changed about X, look again".

A message is a topic (``question:7``, ``episode:3``, ``questions``) and nothing else: whoever
wakes reads what changed from the database, so a missed or doubled wake-up loses nothing and
delivers nothing twice. ``LocalNotifier`` wakes waiters in this process; ``PostgresNotifier``
carries the same topics between processes with PostgreSQL's LISTEN/NOTIFY.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

log = logging.getLogger("askloop")

CHANNEL = "askloop"


class LocalNotifier:
    """Topics within one process. ``publish`` may be called from any thread; waiting is asyncio."""

    def __init__(self) -> None:
        self._loop: asyncio.AbstractEventLoop | None = None
        self._waiters: dict[str, set[asyncio.Queue[str]]] = {}

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()

    async def close(self) -> None:
        self._loop = None

    def publish(self, topic: str) -> None:
        """Wake everyone subscribed to ``topic`` (in every process the notifier reaches)."""
        self._wake_here(topic)

    def _wake_here(self, topic: str) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._deliver, topic)

    def _deliver(self, topic: str) -> None:
        for queue in self._waiters.get(topic, ()):
            queue.put_nowait(topic)

    @asynccontextmanager
    async def subscribe(self, *topics: str) -> AsyncIterator[asyncio.Queue[str]]:
        """A queue that receives each published topic among ``topics`` while the block runs."""
        queue: asyncio.Queue[str] = asyncio.Queue()
        for topic in topics:
            self._waiters.setdefault(topic, set()).add(queue)
        try:
            yield queue
        finally:
            for topic in topics:
                waiting = self._waiters.get(topic)
                if waiting is not None:
                    waiting.discard(queue)
                    if not waiting:
                        del self._waiters[topic]


async def next_wake(queue: asyncio.Queue[str], timeout: float) -> bool:
    """Wait up to ``timeout`` seconds for a wake-up; True if one came. Wake-ups already queued are taken together."""
    try:
        await asyncio.wait_for(queue.get(), timeout)
    except TimeoutError:
        return False
    while not queue.empty():
        queue.get_nowait()
    return True
