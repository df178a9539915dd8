"""Database engine and sessions. The schema comes only from the Alembic migrations."""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from contextlib import suppress
from typing import Any

from sqlalchemy import Engine, create_engine, event
from sqlalchemy.orm import Session, sessionmaker


def make_engine(url: str) -> Engine:
    """An engine for ``url``; SQLite gets WAL mode, full fsync on commit, foreign keys and fresh statistics."""
    if url.startswith("sqlite"):
        # No cap on overflow connections: a turn claiming a question commits on a second connection while its session
        # holds the first, so a capped pool (15) is exhausted by 20 answers at once and every thread waits 30 s for it.
        engine = create_engine(url, connect_args={"check_same_thread": False, "timeout": 30}, max_overflow=-1)

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(connection: Any, _record: Any) -> None:
            cursor = connection.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA synchronous=FULL")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.close()

        @event.listens_for(engine, "close")
        def _sqlite_statistics(connection: Any, _record: Any) -> None:
            # SQLite's advice for each connection closed: refresh the planner's statistics where they are missing or
            # stale (the review table needs them to choose between a filter's index and the sort's). Not worth a wait:
            # while another connection writes, the next one to close will do it.
            with suppress(sqlite3.Error):
                connection.execute("PRAGMA busy_timeout = 50")
                connection.execute("PRAGMA optimize")

        return engine
    return create_engine(url, pool_size=10, max_overflow=20, pool_recycle=1800)


def make_session_factory(engine: Engine) -> sessionmaker[Session]:
    return sessionmaker(engine, expire_on_commit=False)


def session_scope(factory: sessionmaker[Session]) -> Iterator[Session]:
    with factory() as session:
        yield session
