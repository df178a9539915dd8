"""Wake-ups between the parts of the server: "something changed about X, look again".

A message is a topic (``question:7``, ``episode:3``, ``questions``) and nothing else: whoever
wakes reads what changed from the database, so a missed or doubled wake-up loses nothing and
delivers nothing twice. ``LocalNotifier`` wakes waiters in this process; ``PostgresNotifier``
carries the same topics between processes with PostgreSQL's LISTEN/NOTIFY; ``SqliteNotifier`` wakes this process's
question desks when another process committed to the same SQLite file.
"""

from __future__ import annotations

import asyncio
import logging
import secrets
import sqlite3
import threading
import uuid
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import asynccontextmanager, contextmanager
from typing import Any

import psycopg
from sqlalchemy.engine import make_url

log = logging.getLogger("askloop")

CHANNEL = "askloop"
LISTEN_CHECK_S = 0.5
TOPICS_PER_NOTIFICATION = 200
"""Topics are a few dozen characters at most; a notification's payload takes up to 8,000 bytes."""
DESK = "desk"
"""Told when the desk's picture changed: a volunteer connected or left, or questions were offered or withdrawn (the
study's live page reads it again)."""
RECONNECTED = "notifier:reconnected"
"""Told to its subscribers when this process was out of the other processes' reach (its connection to them broke) and
is back: what they made of its absence may need undoing."""


class LocalNotifier:
    """Topics within one process. ``publish`` may be called from any thread; waiting is asyncio."""

    server_key: int | None = None
    """This process's key among those sharing the database, if it shares one."""

    def __init__(self) -> None:
        self._loop: asyncio.AbstractEventLoop | None = None
        self._waiters: dict[str, set[asyncio.Queue[str]]] = {}
        self._listeners: list[Callable[[tuple[str, ...]], None]] = []

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()

    async def close(self) -> None:
        self._loop = None

    def publish(self, *topics: str) -> None:
        """Wake everyone subscribed to any of ``topics`` (in every process the notifier reaches)."""
        self._wake_here(topics)
        self.publish_elsewhere(*topics)

    def publish_elsewhere(self, *topics: str) -> None:
        """Wake the subscribers to ``topics`` in the other processes only (there are none here)."""

    def _wake_here(self, topics: tuple[str, ...]) -> None:
        loop = self._loop
        if loop is not None and not loop.is_closed():
            loop.call_soon_threadsafe(self._deliver, *topics)

    def on_delivered(self, listener: Callable[[tuple[str, ...]], None]) -> None:
        """Have ``listener`` called with the topics of each wake-up delivered here (on the event loop: it must only
        set a flag), for a part of the server that waits in threads (the run worker)."""
        self._listeners.append(listener)

    def _deliver(self, *topics: str) -> None:
        for listener in self._listeners:
            listener(topics)
        for topic in topics:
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
        async with asyncio.timeout(timeout):
            await queue.get()
    except TimeoutError:
        return False
    while not queue.empty():
        queue.get_nowait()
    return True


class PostgresNotifier(LocalNotifier):
    """Topics between every server process on one PostgreSQL database, by ``LISTEN``/``NOTIFY``.

    This process's own subscribers are woken directly; the others through the database, by a thread
    of its own that sends what was published meanwhile as one notification (so that no request waits
    for a round trip, nor for another's). When the listening connection breaks it is opened again,
    and every subscriber is woken, since notifications sent meanwhile are lost (they read the
    database, so nothing else is).

    The listening connection also holds an advisory lock on ``server_key`` for as long as the process
    lives (``store.volunteers.close_dead_servers_connections`` reads who holds one); while it is opened
    again the lock is free, and ``RECONNECTED`` tells this process's subscribers once it is held again.
    """

    def __init__(self, database_url: str) -> None:
        super().__init__()
        self._conninfo = make_url(database_url).set(drivername="postgresql").render_as_string(hide_password=False)
        self._origin = uuid.uuid4().hex
        self.server_key = secrets.randbelow(2**31 - 1) + 1  # pg_locks shows a key below 2**32 whole, as ``objid``
        self._sender: psycopg.Connection[Any] | None = None
        self._outbox: list[str] = []
        self._outbox_changed = threading.Condition()
        self._sending: threading.Thread | None = None
        self._listening: asyncio.Task[None] | None = None
        self._ready = asyncio.Event()
        self._stopping = False

    async def start(self) -> None:
        await super().start()
        self._ready = asyncio.Event()
        self._stopping = False
        self._listening = asyncio.create_task(self._listen(), name="postgres-notifier")
        self._sending = threading.Thread(target=self._send_all, name="postgres-notify", daemon=True)
        self._sending.start()
        async with asyncio.timeout(30):
            await self._ready.wait()

    async def close(self) -> None:
        with self._outbox_changed:
            self._stopping = True  # the listener stops within a second (cancelling psycopg's notifies() can hang)
            self._outbox_changed.notify()
        if self._listening is not None:
            await asyncio.gather(self._listening, return_exceptions=True)
        if self._sending is not None:
            await asyncio.to_thread(self._sending.join)  # after sending what is left
            self._sending = None
        await super().close()

    def publish_elsewhere(self, *topics: str) -> None:
        """Wake the other processes' subscribers soon, by the sending thread."""
        with self._outbox_changed:
            self._outbox.extend(topics)
            self._outbox_changed.notify()

    def _send_all(self) -> None:
        """Until closed, send each batch of topics published, without repeats, as one notification (or a few, for the
        size limit of a payload)."""
        while True:
            with self._outbox_changed:
                while not self._outbox and not self._stopping:
                    self._outbox_changed.wait()
                topics, self._outbox = list(dict.fromkeys(self._outbox)), []
            if not topics:  # closed, and everything sent
                break
            for start in range(0, len(topics), TOPICS_PER_NOTIFICATION):
                self._notify_others(topics[start : start + TOPICS_PER_NOTIFICATION])
        if self._sender is not None:
            self._sender.close()
            self._sender = None

    def _notify_others(self, topics: list[str]) -> None:
        for attempt in (1, 2):
            try:
                if self._sender is None or self._sender.closed:
                    self._sender = psycopg.connect(self._conninfo, autocommit=True)
                self._sender.execute("SELECT pg_notify(%s, %s)", (CHANNEL, " ".join((self._origin, *topics))))
                return
            except psycopg.OperationalError:
                self._sender = None
                if attempt == 2:
                    log.exception("notifier: could not notify other processes of %s", topics)

    async def _listen(self) -> None:
        while not self._stopping:
            try:
                async with await psycopg.AsyncConnection.connect(self._conninfo, autocommit=True) as connection:
                    await connection.execute(f"LISTEN {CHANNEL}")
                    await connection.execute("SELECT pg_advisory_lock(%s)", (self.server_key,))
                    if self._ready.is_set():  # a reconnection: what was sent meanwhile is lost
                        self._deliver(*dict.fromkeys([RECONNECTED, *self._waiters]))
                    self._ready.set()
                    while not self._stopping:
                        async for notification in connection.notifies(timeout=LISTEN_CHECK_S):
                            origin, *topics = notification.payload.split(" ")
                            if origin != self._origin:
                                self._deliver(*topics)
            except asyncio.CancelledError:
                raise
            except Exception:
                log.exception("notifier: the LISTEN connection failed; opening it again")
                await asyncio.sleep(1)


class SqliteNotifier(LocalNotifier):
    """Topics within one process, and the question desks woken by what other processes commit to the same SQLite file.

    SQLite has no LISTEN/NOTIFY, but ``PRAGMA data_version`` on a connection changes whenever another connection (of
    this process or another: a standalone ``askloop worker``) has committed. A thread of its own reads it every
    ``LISTEN_CHECK_S`` and, when it changed, wakes the subscribers to ``questions`` (the desks, which then read what
    changed): a question a worker in another process stored is offered within that time, not at a desk's longest nap.
    No other topic crosses processes: the run worker looks at its parked questions every heartbeat (``HEARTBEAT_S``),
    so an answer given here reaches it within that."""

    def __init__(self, database_url: str) -> None:
        super().__init__()
        self._path = make_url(database_url).database
        self._stop_watching = threading.Event()
        self._watching: threading.Thread | None = None

    async def start(self) -> None:
        await super().start()
        if not self._path or self._path == ":memory:":  # a database no other process can open
            return
        self._stop_watching.clear()
        self._watching = threading.Thread(target=self._watch, name="sqlite-notifier", daemon=True)
        self._watching.start()

    async def close(self) -> None:
        self._stop_watching.set()
        if self._watching is not None:
            await asyncio.to_thread(self._watching.join)
            self._watching = None
        await super().close()

    def _watch(self) -> None:
        assert self._path is not None
        connection = sqlite3.connect(self._path, isolation_level=None, check_same_thread=False)
        try:
            seen = None
            while True:
                try:
                    version = connection.execute("PRAGMA data_version").fetchone()[0]
                except sqlite3.Error:
                    log.exception("notifier: could not read the SQLite database's data_version; trying again")
                    version = seen
                if seen is not None and version != seen:
                    self._wake_here(("questions",))
                seen = version
                if self._stop_watching.wait(LISTEN_CHECK_S):
                    return
        finally:
            connection.close()


def notifier_for(database_url: str) -> LocalNotifier:
    """The notifier of a server process on this database: across processes by LISTEN/NOTIFY on PostgreSQL, by the
    file's ``data_version`` on SQLite (the desks only)."""
    if database_url.startswith("postgresql"):
        return PostgresNotifier(database_url)
    return SqliteNotifier(database_url)


@contextmanager
def running_in_a_thread(notifier: LocalNotifier) -> Iterator[LocalNotifier]:
    """The notifier started on an event loop in a thread of its own, for a process that has none (``askloop worker``)."""
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, name="askloop-notifier", daemon=True)
    thread.start()
    try:
        asyncio.run_coroutine_threadsafe(notifier.start(), loop).result(timeout=60)
        yield notifier
        asyncio.run_coroutine_threadsafe(notifier.close(), loop).result(timeout=30)
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(10)
        loop.close()


def publish_to_servers(database_url: str, *topics: str) -> None:
    """Wake the subscribers to ``topics`` in every server process on this PostgreSQL database, from a process with no
    notifier of its own (the command line)."""
    conninfo = make_url(database_url).set(drivername="postgresql").render_as_string(hide_password=False)
    with psycopg.connect(conninfo, autocommit=True) as connection:
        connection.execute("SELECT pg_notify(%s, %s)", (CHANNEL, " ".join((uuid.uuid4().hex, *topics))))
