"""Run the Alembic migrations from code (the CLI and the tests use this)."""

from __future__ import annotations

from importlib.resources import files

from alembic import command
from alembic.config import Config


def upgrade_database(url: str, revision: str = "head") -> None:
    """Bring the database at ``url`` to ``revision``, the newest schema by default (the migrations ship inside the package)."""
    config = Config()
    config.set_main_option("script_location", str(files("askloop.migrations")))
    config.attributes["url"] = url
    config.attributes["configure_logger"] = False
    command.upgrade(config, revision)
