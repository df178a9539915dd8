"""Who is calling: the researcher, an evaluator (by its API key), or nobody.

Routes state their role with a dependency: ``ResearcherDep`` (the researcher only; an evaluator key
gets a 403) or ``EvaluatorDep`` (an evaluator key or the researcher). The researcher is known by the
settings' token, or by ``SESSION_COOKIE``, the review pages' session: a random value, stored hashed
(``review_sessions``) until it expires or the researcher signs out. Evaluator keys are created by a researcher and stored
hashed (``api_keys``); a revoked key is refused at once, in every server process.
"""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Annotated, Any, Literal

from fastapi import Depends, HTTPException
from fastapi.concurrency import run_in_threadpool
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer
from pydantic import BaseModel
from sqlalchemy.orm import Session, sessionmaker
from starlette.requests import HTTPConnection

from askloop.backend.core.config import Settings
from askloop.backend.models import ApiKey, utcnow
from askloop.backend.store import access as access_store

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


def signed(settings: Settings, message: str) -> str:
    """An HMAC of ``message`` with the researcher token: a value only this server can make."""
    return hmac.new(settings.researcher_token.encode(), message.encode(), hashlib.sha256).hexdigest()


def is_researcher_token(token: str, settings: Settings) -> bool:
    return hmac.compare_digest(token.encode(), settings.researcher_token.encode())


def is_researcher(connection: HTTPConnection) -> bool:
    """The bearer token is the researcher's, or (without one) the session cookie is a live review session."""
    token = bearer_token(connection)
    if token is not None:
        return is_researcher_token(token, connection.app.state.settings)
    cookie = connection.cookies.get(SESSION_COOKIE)
    if cookie is None:
        return False
    factory: sessionmaker[Session] = connection.app.state.session_factory
    with factory() as session:
        return live_review_session(session, cookie)


# -- review sessions ----------------------------------------------------------------------------


def start_review_session(session: Session) -> tuple[str, datetime]:
    """A new review session: its cookie's value (stored hashed) and when it expires. Expired sessions go."""
    cookie, expires_at = secrets.token_urlsafe(32), utcnow() + timedelta(seconds=SESSION_TTL_S)
    access_store.add_review_session(session, key_hash(cookie), expires_at)
    return cookie, expires_at


def live_review_session(session: Session, cookie: str) -> bool:
    return access_store.review_session_is_live(session, key_hash(cookie))


def end_review_session(session: Session, cookie: str) -> None:
    """Sign out: the session's cookie is refused from now on, in every server process."""
    access_store.remove_review_session(session, key_hash(cookie))


# -- evaluator keys ---------------------------------------------------------------------------


def key_hash(key: str) -> str:
    return hashlib.sha256(key.encode()).hexdigest()


def create_key(session: Session, name: str, quotas: dict[str, int] | None = None) -> tuple[ApiKey, str]:
    """A new evaluator key (with its own ``quotas``, by name), stored hashed: the row and the key itself (shown once,
    never stored)."""
    key = KEY_PREFIX + secrets.token_urlsafe(32)
    return access_store.add_key(session, name, key_hash(key), quotas or None), key


def list_keys(session: Session) -> list[ApiKey]:
    return access_store.keys(session)


def revoke_key(session: Session, key_id: int) -> ApiKey | None:
    """Revoke a key (once: a second call keeps the first time); None if there is no such key."""
    return access_store.revoke_key(session, key_id)


def key_stands(session: Session, key_id: int) -> bool:
    """Whether evaluator key ``key_id`` exists and is not revoked."""
    return access_store.key_stands(session, key_id)


KeyState = Literal["valid", "revoked", "unknown"]


def key_state(session: Session, key: str) -> tuple[KeyState, int | None]:
    found = access_store.key_by_hash(session, key_hash(key))
    if found is None:
        return "unknown", None
    key_id, revoked_at = found
    return ("revoked" if revoked_at is not None else "valid"), key_id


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
        if await run_in_threadpool(is_researcher, connection):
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
