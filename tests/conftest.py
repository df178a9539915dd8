"""Shared fixtures: real databases (SQLite files and a scratch PostgreSQL database), built by the migrations."""

from __future__ import annotations

import sqlite3
from collections.abc import Iterator
from contextlib import closing
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from askloop.backend.core.config import Settings
from askloop.backend.core.migrate import upgrade_database
from askloop.backend.main import create_app
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.postgres import empty_postgres, scratch_database


@pytest.fixture(scope="session")
def postgres_url() -> Iterator[str]:
    """A scratch PostgreSQL database for this test run, migrated, dropped at the end."""
    with scratch_database() as url:
        upgrade_database(url)
        yield url


@pytest.fixture(scope="session")
def migrated_sqlite(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A SQLite database the migrations built, once a session: each test's is a copy (building one takes 0.5 s)."""
    path = tmp_path_factory.mktemp("migrated") / "askloop.db"
    upgrade_database(f"sqlite:///{path}")
    return path


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def database_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """An empty, migrated database of each kind."""
    if request.param == "sqlite":
        path, migrated = tmp_path / "askloop.db", request.getfixturevalue("migrated_sqlite")
        with closing(sqlite3.connect(migrated)) as source, closing(sqlite3.connect(path)) as copy:
            source.backup(copy)
        yield f"sqlite:///{path}"
        return
    url = request.getfixturevalue("postgres_url")
    empty_postgres(url)  # also of what a test that used ``postgres_url`` directly left behind
    yield url


@pytest.fixture
def client(database_url: str) -> Iterator[TestClient]:
    app = create_app(Settings(database_url=database_url))
    with TestClient(app, headers=RESEARCHER_HEADERS) as test_client:
        yield test_client
    app.state.engine.dispose()
