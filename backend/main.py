"""The FastAPI application: routes, error handlers, the API docs, and the pages in ``frontend/``."""

from __future__ import annotations

import logging
from collections.abc import Mapping
from importlib.metadata import version
from importlib.resources import files
from typing import Any

from fastapi import Depends, FastAPI, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline
from starlette.exceptions import HTTPException
from starlette.routing import BaseRoute, Match, Mount
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from askloop.backend.api.deps import no_unknown_query_parameters
from askloop.backend.api.guards import NOSNIFF, AttemptLimit, SameOriginCookies, SecurityHeaders
from askloop.backend.api.routes import (
    access,
    endpoints,
    episodes,
    exports,
    health,
    judging,
    questions,
    review,
    review_runs,
    runs,
    volunteers,
)
from askloop.backend.core.config import Settings, get_settings
from askloop.backend.core.db import make_engine, make_session_factory
from askloop.backend.live3d import Live3DHub, relay
from askloop.backend.schemas.worlds import ENV_MODELS
from askloop.backend.services.episodes import EpisodeService
from askloop.backend.services.idempotency import Idempotency
from askloop.backend.services.notifier import notifier_for
from askloop.backend.services.photos import MAX_PHOTO_BYTES
from askloop.backend.services.questions import QuestionDesk
from askloop.backend.services.run_worker import RunWorker
from askloop.backend.services.steps import StepTaker
from askloop.sim.errors import INTERNAL, AskloopError

FRONTEND = files("askloop.frontend")
log = logging.getLogger("askloop")


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    # Swagger UI and ReDoc from files in the fastapi-offline package: /docs works without the internet.
    app = FastAPIOffline(
        title="askloop",
        version=version("askloop"),  # pyproject.toml's, as installed
        description="Agents that ask before they act.",
        static_url="/docs-assets",
        dependencies=[Depends(no_unknown_query_parameters)],
    )
    engine = make_engine(settings.database_url)
    app.state.settings = settings
    app.state.engine = engine
    app.state.session_factory = make_session_factory(engine)
    app.state.sign_ins = AttemptLimit(settings.sign_in_attempts_per_minute)
    app.state.live3d = Live3DHub(app.state.session_factory, idle_episode_s=settings.idle_episode_s)
    app.state.episodes = EpisodeService(
        observers=[app.state.live3d],
        idle_s=settings.idle_episode_s,
        shared=settings.database_url.startswith("postgresql"),
    )
    app.router.on_shutdown.append(app.state.live3d.close)
    _add_question_desk(app, settings)
    _add_run_worker(app, settings)

    app.include_router(health.router)
    app.include_router(episodes.router)
    app.include_router(relay.router)
    app.include_router(questions.router)
    app.include_router(volunteers.router)
    app.include_router(judging.router)
    app.include_router(exports.router)
    app.include_router(review.router)
    app.include_router(review_runs.router)
    app.include_router(review_runs.comparison_router)
    app.include_router(access.router)
    app.include_router(endpoints.router)
    app.include_router(runs.router)
    _add_error_handlers(app)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    app.add_middleware(SameOriginCookies)
    app.add_middleware(SecurityHeaders)  # outermost: on every answer, the other guards' refusals too
    app.mount("/", Pages(app.router.routes), name="frontend")
    return app


def _add_question_desk(app: FastAPI, settings: Settings) -> None:
    """Volunteers answering questions: the desk routes them; the notifier wakes whoever waits; the evaluators' steps
    pose them."""
    shared = settings.database_url.startswith("postgresql")
    notifier = notifier_for(settings.database_url)
    app.state.notifier = notifier
    app.state.questions = QuestionDesk(
        app.state.session_factory,
        app.state.episodes,
        notifier,
        lease_s=settings.volunteer_lease_s,
        reconnect_s=settings.volunteer_reconnect_s,
        settle_s=settings.routing_settle_s,
        elsewhere_first_s=settings.routing_elsewhere_first_s,
        shared=shared,
        scoped_view=relay.volunteer_view_url(settings),
    )

    app.state.steps = StepTaker(app.state.session_factory, app.state.episodes, app.state.questions)
    app.state.idempotency = Idempotency(app.state.session_factory)

    async def start() -> None:
        await notifier.start()
        await app.state.questions.start()

    async def stop() -> None:
        await app.state.steps.close()
        await app.state.questions.close()
        await notifier.close()

    app.router.on_startup.append(start)
    app.router.on_shutdown.insert(0, stop)


def _add_run_worker(app: FastAPI, settings: Settings) -> None:
    """The evaluation runs' episodes played in this process (``run_concurrency`` at once), unless that is 0."""
    app.state.run_worker = None
    if not settings.run_concurrency:
        return
    worker = RunWorker(
        app.state.session_factory,
        app.state.episodes,
        concurrency=settings.run_concurrency,
        lease_s=settings.run_lease_s,
        notifier=app.state.notifier,
    )
    app.state.run_worker = worker

    async def stop() -> None:
        await run_in_threadpool(worker.stop)

    app.router.on_startup.append(worker.start)
    app.router.on_shutdown.insert(0, stop)


class Pages:
    """The pages in ``frontend/``, behind the API; an API path asked with a method it does not take gets a 405.

    An HTML file is a page only at its route (``/``, ``/review``, ``/volunteer``), which sends it with its headers (its
    Content-Security-Policy, ``askloop.backend.api.guards``): its file's own path is not served."""

    def __init__(self, routes: list[BaseRoute]) -> None:
        self.routes = routes
        self.files = StaticFiles(directory=str(FRONTEND), html=True)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] == "http":
            if scope["path"].endswith(".html"):
                message = "not found: the pages are at /, /review and /volunteer"
                await _error(404, message)(scope, receive, send)
                return
            allowed = [method for method in METHODS if self._routed({**scope, "method": method})]
            if allowed:
                message = f"{scope['method']} is not allowed here: this path takes {', '.join(allowed)}"
                await _error(405, message, headers={"Allow": ", ".join(allowed)})(scope, receive, send)
                return
        await self.files(scope, receive, send)

    def _routed(self, scope: Scope) -> bool:
        return any(not isinstance(route, Mount) and route.matches(scope)[0] == Match.FULL for route in self.routes)


METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE")


class _BodyTooLarge(HTTPException):
    """Raised while a body without a declared length is read: as an ``HTTPException``, FastAPI passes it on (another
    error would become its 400 "error parsing the body") and it is answered in the usual error shape."""


PHOTO_UPLOADS = "/api/volunteers/observations"


class BodySizeLimit:
    """Refuse request bodies over ``max_bytes`` with a 413, before they are parsed."""

    def __init__(self, app: ASGIApp, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = dict(scope["headers"]).get(b"content-length", b"0")
        if not declared.isdigit() or int(declared) > self.max_bytes:
            await _error(413, self._too_large(scope))(scope, receive, send)
            return
        received = 0

        async def counted() -> Message:
            nonlocal received
            message = await receive()
            received += len(message.get("body", b""))
            if received > self.max_bytes:
                raise _BodyTooLarge(413, self._too_large(scope))
            return message

        try:
            await self.app(scope, counted, send)
        except _BodyTooLarge as too_large:  # read outside a FastAPI route
            await _error(413, too_large.detail)(scope, receive, send)

    def _too_large(self, scope: Scope) -> str:
        message = f"request body over {self.max_bytes} bytes, the most a request may carry"
        if scope["path"] == PHOTO_UPLOADS:  # a photo travels as base64: 4 bytes for every 3
            message += f" (a photo may be up to {min(MAX_PHOTO_BYTES, self.max_bytes * 3 // 4)} bytes)"
        return f"{message}; nothing was stored"


def _error(
    status: int,
    message: str,
    errors: list[dict[str, Any]] | None = None,
    headers: Mapping[str, str] | None = None,
    extra: Mapping[str, Any] | None = None,
) -> JSONResponse:
    """An answer in the one error shape, ``ErrorBody`` (with ``extra`` fields, such as a 409's ``question_id``)."""
    content = {"detail": message, "errors": errors or [], **(extra or {})}
    return JSONResponse(status_code=status, content=content, headers=headers)


def _describe(errors: list[dict[str, Any]]) -> str:
    parts = []
    for error in errors:
        where = ".".join(str(p) for p in error["loc"] if p != "body")
        parts.append(f"{where}: {error['msg']}" if where else str(error["msg"]))
    return "; ".join(parts)


_QUOTED = [f"'{name}'" for name in ENV_MODELS]
WORLD_NAMES = f"{', '.join(_QUOTED[:-1])} or {_QUOTED[-1]}"


def _readable(error: dict[str, Any]) -> dict[str, Any]:
    """One pydantic error as the API reports it: where, what, and what kind; the world's tag said plainly."""
    loc, msg = list(error.get("loc", ())), str(error.get("msg"))
    if error.get("type") == "union_tag_not_found" and error.get("ctx", {}).get("discriminator") == "'env'":
        loc, msg = [*loc, "env"], f"Field required: the world, {WORLD_NAMES}"
    elif error.get("type") == "union_tag_invalid" and error.get("ctx", {}).get("discriminator") == "'env'":
        loc, msg = [*loc, "env"], f"{error['ctx']['tag']!r} is no world: it takes {WORLD_NAMES}"
    elif error.get("type") == "json_invalid":  # FastAPI puts the character's position where a field would be
        where = f" at character {loc[1]}" if len(loc) > 1 else ""
        loc, msg = ["body"], f"the body is not valid JSON: {error.get('ctx', {}).get('error', msg)}{where}"
    return {"loc": loc, "msg": msg, "type": error.get("type")}


def _add_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def invalid_request(_request: Request, error: RequestValidationError) -> JSONResponse:
        errors = [_readable(e) for e in error.errors()]
        return _error(422, _describe(errors), errors)

    @app.exception_handler(HTTPException)
    async def http_error(_request: Request, error: HTTPException) -> JSONResponse:
        return _error(error.status_code, str(error.detail), headers=error.headers)

    @app.exception_handler(Exception)
    async def unexpected(_request: Request, error: Exception) -> JSONResponse:
        log.exception("unexpected error", exc_info=error)
        # The server drops the connection after an unhandled error: say so, so that a keep-alive
        # client opens a new one for its next request instead of writing into a closed socket.
        # Answered outside the middleware (by Starlette's outermost one): SecurityHeaders' header is added here.
        return _error(500, INTERNAL, headers={"Connection": "close", **NOSNIFF})

    @app.exception_handler(AskloopError)
    async def askloop_error(request: Request, error: AskloopError) -> JSONResponse:
        if error.public_message == INTERNAL:
            return await unexpected(request, error)
        return _error(error.status, error.public_message, headers=error.public_headers, extra=error.public_details)
