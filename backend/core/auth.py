"""Who is calling: the researcher, an evaluator (by its API key), or nobody.

Routes state their role with a dependency: ``ResearcherDep`` (the researcher only; an evaluator key
gets a 403) or ``EvaluatorDep`` (an evaluator key or the researcher). The researcher is known by the
settings' token, or by ``SESSION_COOKIE``, an expiring HMAC-signed value the review pages carry once
a researcher has signed in with the token. Evaluator keys are created by a researcher and stored
hashed (``api_keys``); a revoked key is refused at once, in every server process.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
import time
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from fastapi import Depends, HTTPException
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel
from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker
from starlette.requests import HTTPConnection

from askloop.backend.core.config import Settings
from askloop.backend.models import ApiKey, utcnow

Role = Literal["researcher", "evaluator"]
SESSION_COOKIE = "askloop_session"
SESSION_TTL_S = 8 * 3600
KEY_PREFIX = "askloop_"


@dataclass(frozen=True)
class Principal:
    """The caller of a route: its role, and for an evaluator the id of its API key."""

    role: Role
    key_id: int | None = None

    @property
    def researcher(self) -> bool:
        return self.role == "researcher"


RESEARCHER = Principal("researcher")


def refuse_key_variables(caller: Principal, body: BaseModel) -> None:
    """Only the researcher may name an API key's environment variable (``api_key_env``) in a request's endpoints: the
    server sends that variable's value to the endpoint's URL, which the caller chooses (any variable: the token too)."""
    if not caller.researcher and _names_key_variable(body.model_dump()):
        raise HTTPException(
            403,
            "only the researcher may set api_key_env (the server would send that environment variable's value to "
            "the endpoint): an evaluator's endpoint is called without a key",
        )


def _names_key_variable(value: Any) -> bool:
    if isinstance(value, dict):
        return bool(value.get("api_key_env")) or any(map(_names_key_variable, value.values()))
    if isinstance(value, list):
        return any(map(_names_key_variable, value))
    return False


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
    if not (expires.isascii() and expires.isdigit() and len(expires) <= 12):  # made by ``session_cookie_value``
        return False
    if int(expires) < (time.time() if now is None else now):
        return False
    return hmac.compare_digest(signature, _signature(settings, int(expires)))


def _signature(settings: Settings, expires: int) -> str:
    return signed(settings, f"askloop researcher session until {expires}")


def signed(settings: Settings, message: str) -> str:
    """An HMAC of ``message`` with the researcher token: a value only this server can make."""
    return hmac.new(settings.researcher_token.encode(), message.encode(), hashlib.sha256).hexdigest()


def is_researcher_token(token: str, settings: Settings) -> bool:
    return hmac.compare_digest(token.encode(), settings.researcher_token.encode())


def is_researcher(connection: HTTPConnection) -> bool:
    settings: Settings = connection.app.state.settings
    token = bearer_token(connection)
    if token is not None:
        return is_researcher_token(token, settings)
    cookie = connection.cookies.get(SESSION_COOKIE)
    return cookie is not None and valid_session_cookie(cookie, settings)


# -- evaluator keys ---------------------------------------------------------------------------


def key_hash(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def create_key(session: Session, name: str) -> tuple[ApiKey, str]:
    """A new evaluator key, stored hashed: the row and the key itself (shown once, never stored)."""
    key = KEY_PREFIX + secrets.token_urlsafe(32)
    row = ApiKey(name=name, key_hash=key_hash(key))
    session.add(row)
    session.commit()
    return row, key


def list_keys(session: Session) -> list[ApiKey]:
    return list(session.scalars(select(ApiKey).order_by(ApiKey.id)))


def revoke_key(session: Session, key_id: int) -> ApiKey | None:
    """Revoke a key (once: a second call keeps the first time); None if there is no such key."""
    session.execute(update(ApiKey).where(ApiKey.id == key_id, ApiKey.revoked_at.is_(None)).values(revoked_at=utcnow()))
    session.commit()
    return session.get(ApiKey, key_id, populate_existing=True)


KeyState = Literal["valid", "revoked", "unknown"]


def key_state(session: Session, key: str) -> tuple[KeyState, int | None]:
    row = session.execute(select(ApiKey.id, ApiKey.revoked_at).where(ApiKey.key_hash == key_hash(key))).one_or_none()
    if row is None:
        return "unknown", None
    return ("revoked" if row.revoked_at is not None else "valid"), row.id


async def principal_for_token(connection: HTTPConnection, token: str) -> tuple[Principal | None, KeyState]:
    """Who a token belongs to: the researcher, an evaluator key's holder, or nobody (and why)."""
    if is_researcher_token(token, connection.app.state.settings):
        return RESEARCHER, "valid"
    if not token.startswith(KEY_PREFIX):
        return None, "unknown"
    factory: sessionmaker[Session] = connection.app.state.session_factory

    def look_up() -> tuple[KeyState, int | None]:
        with factory() as session:
            return key_state(session, token)

    state, key_id = await run_in_threadpool(look_up)
    return (Principal("evaluator", key_id) if state == "valid" else None), state


def unauthorized(state: KeyState | None = None) -> HTTPException:
    """A 401 saying what was wrong with the token: none was sent (``state`` None), it was revoked, or nobody knows it."""
    detail = {
        None: "this needs a token: Authorization: Bearer <an evaluator API key or the researcher token>",
        "revoked": "this API key was revoked; ask the researcher for a new one",
        "unknown": "this token is not recognised: it is neither the researcher token nor an evaluator API key "
        "(askloop keys list shows the keys there are)",
    }[state]
    return HTTPException(401, detail, headers={"WWW-Authenticate": "Bearer"})


async def caller(connection: HTTPConnection, token: str | None = None) -> Principal:
    """The researcher or an evaluator, by the bearer token (or ``token``) or a researcher session cookie; else 401."""
    token = token or bearer_token(connection)
    if token is None:
        if is_researcher(connection):
            return RESEARCHER
        raise unauthorized()
    principal, state = await principal_for_token(connection, token)
    if principal is None:
        raise unauthorized(state)
    return principal


# Each role's bearer token, named in the OpenAPI document so that each operation states its role (and the
# docs get an "Authorize" button); they only declare it: the checks are the dependencies below.
EVALUATOR_SCHEME = HTTPBearer(
    scheme_name="evaluator", auto_error=False, description="An evaluator API key, or the researcher token."
)
RESEARCHER_SCHEME = HTTPBearer(scheme_name="researcher", auto_error=False, description="The researcher token.")
_Declared = HTTPAuthorizationCredentials | None


async def evaluator(
    connection: HTTPConnection, _declared: Annotated[_Declared, Depends(EVALUATOR_SCHEME)]
) -> Principal:
    """Let an evaluator (a valid API key) or the researcher through (401 otherwise)."""
    return await caller(connection)


async def researcher(
    connection: HTTPConnection, _declared: Annotated[_Declared, Depends(RESEARCHER_SCHEME)]
) -> Principal:
    """Let only the researcher through (403 for an evaluator key, 401 otherwise)."""
    if (await caller(connection)).researcher:
        return RESEARCHER
    raise HTTPException(403, "only the researcher may do this; an evaluator API key may not")


EvaluatorDep = Annotated[Principal, Depends(evaluator)]
ResearcherDep = Annotated[Principal, Depends(researcher)]
