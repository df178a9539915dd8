"""The migrations build exactly the schema the models describe, on SQLite and PostgreSQL."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import create_engine, inspect

from askloop.backend.models import Base
from askloop.backend.services.episode_filters import PER_DATABASE_INDEXES, SEARCH_TABLE


def _in_the_models(name: str | None, kind: str, _parent: object) -> bool:
    """Not the review's search tables and per-database indexes, which only the migrations describe."""
    if kind == "table":
        return not (name or "").startswith(SEARCH_TABLE)
    return not (kind == "index" and name in PER_DATABASE_INDEXES)


def test_migrated_database_matches_the_models(database_url: str) -> None:
    engine = create_engine(database_url)
    try:
        with engine.connect() as connection:
            assert set(inspect(connection).get_table_names()) >= set(Base.metadata.tables)
            context = MigrationContext.configure(
                connection, opts={"compare_type": True, "compare_server_default": True, "include_name": _in_the_models}
            )
            differences = compare_metadata(context, Base.metadata)
    finally:
        engine.dispose()
    assert differences == []
