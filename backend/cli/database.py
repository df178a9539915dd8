"""The database a command works on: the one ``ASKLOOP_DATABASE_URL`` names, as the server's."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

from askloop.backend.core.config import get_settings

if TYPE_CHECKING:
    from sqlalchemy.orm import Session


@contextmanager
def database_session(*, migrate: bool = True) -> Iterator[Session]:
    """A session on the command's database, migrated first unless ``migrate`` is False; its engine is disposed of
    when the block ends."""
    from askloop.backend.core.db import make_engine, make_session_factory
    from askloop.backend.core.migrate import upgrade_database

    database_url = get_settings().database_url
    if migrate:
        upgrade_database(database_url)
    engine = make_engine(database_url)
    try:
        with make_session_factory(engine)() as session:
            yield session
    finally:
        engine.dispose()
