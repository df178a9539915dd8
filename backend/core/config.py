"""Settings, read once from the environment (``ASKLOOP_*``) by pydantic-settings."""

from __future__ import annotations

from functools import lru_cache

from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Configuration of the server and the CLI."""

    model_config = SettingsConfigDict(env_prefix="ASKLOOP_")

    database_url: str = "sqlite:///askloop.db"
    """SQLAlchemy URL; SQLite file in the working directory by default, or ``postgresql+psycopg://...``."""
    host: str = "127.0.0.1"
    port: int = 8000
    max_step_text: int = 10_000
    """Longest turn text accepted, in characters."""


@lru_cache
def get_settings() -> Settings:
    return Settings()
