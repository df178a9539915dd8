"""Shared fixtures: real databases (SQLite files and a scratch PostgreSQL database), built by the migrations."""

from __future__ import annotations

from collections.abc import Iterator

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


@pytest.fixture(params=["sqlite", pytest.param("postgresql", marks=pytest.mark.postgres)])
def database_url(request: pytest.FixtureRequest, tmp_path) -> Iterator[str]:
    """An empty, migrated database of each kind."""
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path / 'askloop.db'}"
        upgrade_database(url)
        yield url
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
