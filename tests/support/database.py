"""A test database read directly, past the API."""

from __future__ import annotations

from typing import Any

from sqlalchemy import create_engine, text


def rows(database_url: str, query: str) -> list[tuple[Any, ...]]:
    """What ``query`` selects, as tuples."""
    engine = create_engine(database_url)
    with engine.connect() as connection:
        found = [tuple(row) for row in connection.execute(text(query))]
    engine.dispose()
    return found
