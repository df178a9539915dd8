"""Who is calling: the researcher, by the settings' token or a signed session cookie.

Routes state their role with a dependency (``ResearcherDep``). The review pages sign a researcher in
once with the token and then carry ``SESSION_COOKIE``, an expiring HMAC-signed value, instead.
"""

from __future__ import annotations

import hashlib
import hmac
import time
from dataclasses import dataclass
from typing import Annotated, Literal

from fastapi import Depends, HTTPException
from starlette.requests import HTTPConnection

from askloop.backend.core.config import Settings

Role = Literal["researcher", "evaluator"]
SESSION_COOKIE = "askloop_session"
SESSION_TTL_S = 8 * 3600


@dataclass(frozen=True)
class Principal:
    """The caller of a route: its role, and for an evaluator the id of its API key."""

    role: Role
    key_id: int | None = None


def bearer_token(connection: HTTPConnection) -> str | None:
    """The token of an ``Authorization: Bearer ...`` header, if one was sent."""
    scheme, _, token = connection.headers.get("authorization", "").partition(" ")
    return token.strip() if scheme.lower() == "bearer" and token.strip() else None


def session_cookie_value(settings: Settings, now: float | None = None) -> str:
    """A researcher session cookie's value: its expiry time, signed with the researcher token."""
    expires = int((time.time() if now is None else now) + SESSION_TTL_S)
    return f"{expires}.{_signature(settings, expires)}"


def valid_session_cookie(value: str, settings: Settings, now: float | None = None) -> bool:
    expires, _, signature = value.partition(".")
    if not expires.isdigit() or int(expires) < (time.time() if now is None else now):
        return False
    return hmac.compare_digest(signature, _signature(settings, int(expires)))


def _signature(settings: Settings, expires: int) -> str:
    message = f"askloop researcher session until {expires}".encode()
    return hmac.new(settings.researcher_token.encode(), message, hashlib.sha256).hexdigest()


def is_researcher(connection: HTTPConnection) -> bool:
    settings: Settings = connection.app.state.settings
    token = bearer_token(connection)
    if token is not None:
        return hmac.compare_digest(token.encode(), settings.researcher_token.encode())
    cookie = connection.cookies.get(SESSION_COOKIE)
    return cookie is not None and valid_session_cookie(cookie, settings)


async def researcher(connection: HTTPConnection) -> Principal:
    """Let only the researcher through (401 otherwise)."""
    if not is_researcher(connection):
        raise HTTPException(
            401, "this needs the researcher token (Authorization: Bearer ...)", headers={"WWW-Authenticate": "Bearer"}
        )
    return Principal("researcher")


ResearcherDep = Annotated[Principal, Depends(researcher)]
