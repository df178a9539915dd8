"""The migrations build exactly the schema the models describe, on SQLite and PostgreSQL."""

from __future__ import annotations

from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import create_engine, inspect

from askloop.backend.models import Base
from askloop.backend.store.filters import PER_DATABASE_INDEXES, SEARCH_TABLE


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


def test_the_review_s_per_database_indexes_survive_every_later_migration(database_url: str) -> None:
    """SQLite's batch mode recreates a table it alters and drops what it cannot reflect: the expression indexes
    and the search triggers must still be there at the head."""
    engine = create_engine(database_url)
    try:
        with engine.connect() as connection:
            expected = set(PER_DATABASE_INDEXES)
            if engine.dialect.name == "sqlite":
                expected = {name for name in expected if not name.endswith("_trigram")}  # FTS5 searches there
                names = connection.exec_driver_sql("SELECT name FROM sqlite_master WHERE type = 'index'").scalars()
                triggers = connection.exec_driver_sql("SELECT name FROM sqlite_master WHERE type = 'trigger'")
                assert {row[0] for row in triggers} >= {
                    "turns_search_insert",
                    "turns_search_delete",
                    "turns_search_update",
                }
            else:
                names = connection.exec_driver_sql("SELECT indexname FROM pg_indexes").scalars()
            assert expected <= set(names)
    finally:
        engine.dispose()
