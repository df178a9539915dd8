"""Settings, read once from the environment (``ASKLOOP_*``) by pydantic-settings."""

from __future__ import annotations

import ipaddress
import os
import secrets
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from askloop.sim.errors import AskloopError

DEV_RESEARCHER_TOKEN = "askloop-dev-token"
"""Published: only for tests and the loopback; ``askloop serve`` without a token of its own makes a random one."""
TOKEN_FILE = "askloop-researcher-token"
MIN_TOKEN_CHARS = 16
IDLE_EPISODE_S = 600.0


class Settings(BaseSettings):
    """Configuration of the server and the CLI."""

    model_config = SettingsConfigDict(env_prefix="ASKLOOP_")

    database_url: str = "sqlite:///askloop.db"
    """SQLAlchemy URL; SQLite file in the working directory by default, or ``postgresql+psycopg://...``."""
    host: str = "127.0.0.1"
    port: int = 8000
    max_body_bytes: int = 8_000_000
    """Largest request body accepted (an ALFWorld game file is a few hundred kB)."""
    environment: Literal["development", "production"] = "development"
    researcher_token: str = DEV_RESEARCHER_TOKEN
    """Bearer token for researcher endpoints and views (the privileged 3D layer, session review).

    Unset, ``askloop serve`` uses the random token kept in ``researcher_token_file`` (made on first start)."""
    researcher_token_file: Path | None = None
    """Where ``askloop serve`` keeps the token it made: by default beside the SQLite database, or in the working
    directory."""
    idle_episode_s: Annotated[float, Field(gt=0)] = IDLE_EPISODE_S
    """Seconds a running episode may go without a turn before its world (and 3D viewer) leaves memory.

    Its next turn rebuilds the world from the database, and opening its view rebuilds the viewer."""

    volunteer_lease_s: float = Field(60.0, gt=0)
    """Seconds a volunteer holds a question before it is offered to another."""
    volunteer_reconnect_s: float = Field(10.0, ge=0)
    """Seconds a volunteer whose connection closed keeps their question, to come back to it."""
    routing_settle_s: float = Field(0.02, ge=0)
    """Seconds a routing round waits, at most, for the steps being taken in this process to land, so that questions
    asked at once are offered in one round."""
    routing_elsewhere_first_s: float = Field(0.5, ge=0)
    """On PostgreSQL, with several server processes: seconds a question that every free volunteer of one process has
    had before waits for a volunteer of another process who may not have had it, before it goes back to one of them."""

    sign_in_attempts_per_minute: int = Field(10, ge=1)
    """Review sign-ins one address may try in a minute (each server process counts its own)."""
    header_timeout_s: float = Field(10.0, gt=0)
    """Seconds a request's headers may take to arrive, from its first byte (or the connection's opening)."""
    body_timeout_s: float = Field(30.0, gt=0)
    """Seconds a request's body may take to arrive once its headers have."""
    volunteer_hello_s: float = Field(10.0, gt=0)
    """Seconds a volunteer's socket has to say hello before it is closed."""
    volunteer_queue_refresh_s: float = Field(30.0, gt=0)
    """Seconds between the waiting page's asks for its figures (the questions waiting, the average answer time)."""

    study_heartbeat_s: float = Field(15.0, gt=0)
    """The longest silence on a study's live stream: a heartbeat comment then (a proxy closes a stream quiet too long)."""

    # Each evaluator key's quotas, unless the researcher set its own for the key (askloop keys quota, PATCH
    # /api/keys/{id}); sized for one machine. The researcher has none.
    quota_live_episodes: int = Field(200, ge=0)
    """Episodes of one key's own (not a run's) running at once: those with a turn in the last ``idle_episode_s``."""
    quota_live_arm_episodes: int = Field(50, ge=0)
    """Of those, arm episodes (each a MuJoCo world in memory, and its 3D view while watched)."""
    quota_queued_run_items: int = Field(20_000, ge=0)
    """Episodes waiting in one key's runs (a new run's included)."""
    quota_runs_at_once: int = Field(10, ge=0)
    """One key's runs not yet ended (queued, running or paused)."""
    quota_episodes_per_minute: int = Field(300, ge=0)
    """Episodes one key creates (``POST /api/episodes``) in any minute."""

    run_concurrency: int = Field(8, ge=0, le=256)
    """Episodes of evaluation runs this server plays at once, in its own process (0: it plays none; ``askloop worker``
    processes do)."""
    run_lease_s: float = Field(30.0, gt=0)
    """Seconds a worker holds a run's episode without renewing its lease; a killed worker's episodes are taken up
    again after this."""

    @property
    def token_file(self) -> Path:
        if self.researcher_token_file is not None:
            return self.researcher_token_file
        prefix = "sqlite:///"
        if self.database_url.startswith(prefix) and self.database_url != f"{prefix}:memory:":
            return Path(self.database_url.removeprefix(prefix)).parent / TOKEN_FILE
        return Path(TOKEN_FILE)

    @model_validator(mode="after")
    def _no_default_secret_in_production(self) -> Settings:
        if self.environment == "production" and self.researcher_token == DEV_RESEARCHER_TOKEN:
            raise ValueError("set ASKLOOP_RESEARCHER_TOKEN: the development token is refused in production")
        return self


@lru_cache
def get_settings() -> Settings:
    return Settings()


# -- the researcher token at start-up (before the server's heavy imports) -----------------------------


class WeakTokenError(AskloopError, ValueError):
    """The researcher token may not be used on a server that others can reach."""


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def check_token_for_host(token: str, host: str) -> None:
    """Refuse an empty, short or published token when the server listens beyond loopback."""
    if is_loopback(host):
        return
    problem = (
        "is empty"
        if not token
        else "is the published development token"
        if token == DEV_RESEARCHER_TOKEN
        else f"is shorter than {MIN_TOKEN_CHARS} characters"
        if len(token) < MIN_TOKEN_CHARS
        else None
    )
    if problem is not None:
        raise WeakTokenError(
            f"ASKLOOP_RESEARCHER_TOKEN {problem}, and the server would listen on {host}, beyond loopback: "
            f"set a random token of at least {MIN_TOKEN_CHARS} characters "
            '(python3 -c "import secrets; print(secrets.token_urlsafe(32))"), or unset it to have one made'
        )


def stored_token(path: Path) -> tuple[str, bool]:
    """The researcher token kept in ``path`` (owner-only), made on first use; and whether it was just made."""
    try:
        token = path.read_text(encoding="utf-8").strip()
    except FileNotFoundError:
        token = ""
    if len(token) >= MIN_TOKEN_CHARS:
        return token, False
    token = secrets.token_urlsafe(32)
    path.parent.mkdir(parents=True, exist_ok=True)
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(descriptor, "w", encoding="utf-8") as file:
        file.write(token + "\n")
    os.chmod(path, 0o600)  # in case the file was there already with wider permissions
    return token, True
