"""Typed dependencies shared by the routes, and the error answers each route declares."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated, Any, TypeVar

from fastapi import Depends, Header, HTTPException, Path, Request, Response
from fastapi.dependencies.models import Dependant
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.routing import APIRoute
from pydantic import BaseModel
from sqlalchemy.orm import Session, sessionmaker
from starlette.requests import HTTPConnection
from starlette.websockets import WebSocket

from askloop.backend.core.config import Settings
from askloop.backend.schemas.errors import ErrorBody
from askloop.backend.services.episodes import EpisodeService
from askloop.backend.services.idempotency import Idempotency, Reply


def get_db(request: Request) -> Iterator[Session]:
    with request.app.state.session_factory() as session:
        yield session


async def get_episodes(request: Request) -> EpisodeService:
    episodes: EpisodeService = request.app.state.episodes
    return episodes


async def get_session_factory(request: Request) -> sessionmaker[Session]:
    factory: sessionmaker[Session] = request.app.state.session_factory
    return factory


async def app_settings(request: Request) -> Settings:
    settings: Settings = request.app.state.settings
    return settings


async def get_idempotency(request: Request) -> Idempotency:
    idempotency: Idempotency = request.app.state.idempotency
    return idempotency


SessionDep = Annotated[Session, Depends(get_db)]
SettingsDep = Annotated[Settings, Depends(app_settings)]
SessionFactoryDep = Annotated[sessionmaker[Session], Depends(get_session_factory)]
EpisodesDep = Annotated[EpisodeService, Depends(get_episodes)]
IdempotencyDep = Annotated[Idempotency, Depends(get_idempotency)]
IdempotencyKey = Annotated[
    str | None,
    Header(
        alias="Idempotency-Key",
        min_length=1,
        max_length=255,
        pattern=r"^[\x21-\x7e]+$",
        description="Makes the request safe to retry (the IETF httpapi draft's header, 255 visible ASCII characters at "
        "most, quoted or not): a retry with the same key and request gets the first one's reply, and changes "
        "nothing. Kept 24 hours; another request with the same key is a 422, a retry while the first is carried "
        "out a 409.",
    ),
]


def stored_response(reply: Reply) -> Response:
    """A stored reply sent again (``Idempotent-Replayed: true`` says it is not a new one)."""
    return Response(
        reply.body, status_code=reply.status, media_type="application/json", headers={"Idempotent-Replayed": "true"}
    )


EpisodeId = Annotated[
    str, Path(min_length=1, max_length=32, pattern="^[A-Za-z0-9_-]+$", description="The episode's id, as created.")
]


KNOWN_QUERY_NAMES = "askloop_query_names"
"""The attribute of an API route that keeps the names of its query parameters."""


async def no_unknown_query_parameters(connection: HTTPConnection) -> None:
    """Refuse query parameters an ``/api/`` route does not take, as unknown body fields are refused.

    (The 3D viewer's pages under ``/viser/`` pass their query strings on to viser's client.)
    """
    route = connection.scope.get("route")
    if not isinstance(route, APIRoute) or not route.path.startswith("/api/") or not connection.query_params:
        return
    known: set[str] | None = getattr(route, KNOWN_QUERY_NAMES, None)
    if known is None:  # worked out on the route's first call, and kept with it
        known = _query_names(route.dependant)
        setattr(route, KNOWN_QUERY_NAMES, known)
    unknown = [name for name in connection.query_params if name not in known]
    if unknown:
        message = "Extra inputs are not permitted"  # pydantic's words for an unknown body field
        raise RequestValidationError(
            [{"type": "extra_forbidden", "loc": ("query", name), "msg": message} for name in unknown]
        )


def _query_names(dependant: Dependant) -> set[str]:
    names = set()
    for param in dependant.query_params:
        model = param.field_info.annotation
        if isinstance(model, type) and issubclass(model, BaseModel):  # a model of query parameters, as EpisodeFilters
            names |= {field.alias or name for name, field in model.model_fields.items()}
        else:
            names.add(param.alias)
    for sub in dependant.dependencies:
        names |= _query_names(sub)
    return names


async def json_body(request: Request) -> None:
    """A request body must be sent as JSON (``content-type: application/json``)."""
    media_type = request.headers.get("content-type", "").split(";")[0].strip().lower()
    if media_type != "application/json" and not media_type.endswith("+json"):
        got = media_type or "no content-type"
        raise HTTPException(415, f"send the body as JSON, with the header content-type: application/json (got {got})")


T = TypeVar("T")


def found_or_404(value: T | None, missing: str) -> T:
    """``value``, or a 404 whose message says what is missing."""
    if value is None:
        raise HTTPException(404, missing)
    return value


def errors(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """The ``responses`` of a route: each error status it can answer, all in the one ``ErrorBody`` shape."""
    return {status: {"model": ErrorBody, "description": ERROR_MEANINGS[status]} for status in statuses}


ERROR_MEANINGS = {
    400: "The body could not be read.",
    401: "No token, or a wrong or revoked one.",
    403: "Not allowed with this credential (only the researcher may do this, an invitation is not valid, a lease has ended, a cookie came with another site's request).",
    404: "Not found (an episode, question, key, turn, volunteer, answer: what the path names; or not one's own).",
    409: "The episode is finished, the run has ended, or the first request with this Idempotency-Key is still being carried out.",
    413: "The body is too large.",
    415: "The body is not sent as JSON.",
    422: "The request is not valid; `errors` lists each problem.",
    429: "Too many attempts from this address, or over a quota of the API key (`quota` names it); Retry-After says "
    "when to try again.",
    500: "Internal error; nothing was applied.",
    502: "The LLM human model's endpoint failed; nothing was stored, send the step again.",
    503: "The 3D viewer is restarting; try again.",
}


async def refuse_socket(websocket: WebSocket, status: int, detail: str) -> None:
    """Refuse a websocket before accepting it: an HTTP answer in the ``ErrorBody`` shape where the server can send
    one, else a close (policy violation)."""
    if "websocket.http.response" in websocket.scope.get("extensions", {}):
        headers = {"WWW-Authenticate": "Bearer"} if status == 401 else None
        await websocket.send_denial_response(
            JSONResponse(status_code=status, content={"detail": detail, "errors": []}, headers=headers)
        )
    else:
        await websocket.close(code=1008, reason=detail[:120])
