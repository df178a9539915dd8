"""Database engine and sessions. The schema comes only from the Alembic migrations."""

from __future__ import annotations

import threading
import weakref
from collections.abc import Callable, Iterator
from typing import Any, Generic, TypeVar

from sqlalchemy import Connection, Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker

Written = TypeVar("Written")


def make_engine(url: str) -> Engine:
    """An engine for ``url``; SQLite gets WAL mode, full fsync on commit, foreign keys and group commit (``write``)."""
    if url.startswith("sqlite"):
        # No cap on overflow connections: a plain turn is inserted on a connection of its own while the session holds
        # another, so a capped pool (15) can be exhausted by many steps at once and every thread waits 30 s for it.
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30}, max_overflow=-1)

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(connection: Any, _record: Any) -> None:
            cursor = connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA synchronous=FULL")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.close()

        _group_commits[engine] = GroupCommit(engine)
        return engine
    return create_engine(url, pool_size=10, max_overflow=20, pool_recycle=1800)


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def session_scope(factory: sessionmaker[Session]) -> Iterator[Session]:
    with factory() as session:
        yield session


def write(session: Session, work: Callable[[Connection], Written]) -> Written:
    """Run ``work`` in a transaction and commit it before returning what it returned; if it raises, none of it is kept.

    On PostgreSQL ``work`` runs on the session's own connection (a second one from the pool, while
    the session holds the first, is how a burst of answers used to exhaust it) and the session is
    committed. On SQLite it is handed to the engine's ``GroupCommit``.
    """
    committer = _group_commits.get(session.get_bind().engine)
    if committer is not None:
        return committer.run(work)
    try:
        written = work(session.connection())
        session.commit()
    except BaseException:
        session.rollback()
        raise
    return written


class _Write(Generic[Written]):
    def __init__(self, work: Callable[[Connection], Written]) -> None:
        self.work = work
        self.done = False
        self.result: Written | None = None
        self.error: BaseException | None = None

    def outcome(self) -> Written:
        if self.error is not None:
            raise self.error
        return self.result  # type: ignore[return-value]  # set whenever there is no error


class GroupCommit:
    """SQLite's writes from many threads committed together, so that they share one wait for the disk.

    SQLite has one writer at a time, and with ``synchronous=FULL`` each commit waits for an fsync
    (milliseconds): twenty answers at once, committed one after another, wait twenty fsyncs, and
    writers that find the database locked sleep in SQLite's busy handler besides. Here a thread
    whose write arrives while a commit is under way queues it; when that commit ends, one of the
    queued threads commits every queued write in one transaction, each in its own savepoint (a
    write that raises is rolled back alone and its thread gets the error), and wakes their threads.
    PostgreSQL groups concurrent commits itself.
    """

    def __init__(self, engine: Engine) -> None:
        self._engine = weakref.ref(engine)  # the engine keys this in a weak dictionary: no strong reference back
        self._turn = threading.Condition()
        self._queued: list[_Write[Any]] = []
        self._committing = False

    def run(self, work: Callable[[Connection], Written]) -> Written:
        write = _Write(work)
        with self._turn:
            self._queued.append(write)
            while self._committing and not write.done:
                self._turn.wait()
            if write.done:
                return write.outcome()
            self._committing = True
            batch, self._queued = self._queued, []
        try:
            self._commit(batch)
        finally:
            with self._turn:
                self._committing = False
                self._turn.notify_all()
        return write.outcome()

    def _commit(self, batch: list[_Write[Any]]) -> None:
        try:
            engine = self._engine()
            assert engine is not None  # a thread writing holds a session bound to it
            with engine.connect().execution_options(isolation_level="AUTOCOMMIT") as connection:
                connection.exec_driver_sql("BEGIN IMMEDIATE")
                try:
                    if len(batch) == 1:  # alone: its transaction is its savepoint
                        batch[0].result = batch[0].work(connection)
                    for write in batch if len(batch) > 1 else []:
                        connection.exec_driver_sql("SAVEPOINT write")
                        try:
                            write.result = write.work(connection)
                        except Exception as error:
                            connection.exec_driver_sql("ROLLBACK TO write")
                            write.error = error
                        connection.exec_driver_sql("RELEASE write")
                    connection.exec_driver_sql("COMMIT")
                except BaseException:
                    connection.exec_driver_sql("ROLLBACK")
                    raise
        except BaseException as error:  # nothing of the batch is kept
            for write in batch:
                write.error = write.error or error
            if not isinstance(error, Exception):
                raise
        finally:
            for write in batch:
                write.done = True


_group_commits: weakref.WeakKeyDictionary[Engine, GroupCommit] = weakref.WeakKeyDictionary()
