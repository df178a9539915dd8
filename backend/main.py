"""The FastAPI application: routes, error handlers, and the pages in ``frontend/``."""

from __future__ import annotations

import logging
from importlib.resources import files

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from askloop.backend.api.routes import episodes, health, questions, volunteers
from askloop.backend.core.config import Settings, get_settings
from askloop.backend.core.db import make_engine, make_session_factory
from askloop.backend.live3d import Live3DHub, relay
from askloop.backend.services.episodes import EpisodeFinishedError, EpisodeNotFoundError, EpisodeService, QuestionPendingError
from askloop.backend.services.notifier import LocalNotifier, PostgresNotifier
from askloop.backend.services.questions import QuestionDesk, QuestionNotFoundError
from askloop.backend.worlds import InvalidWorldError

FRONTEND = files("askloop.frontend")
log = logging.getLogger("askloop")


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    app = FastAPI(title="askloop", version="0.1.0", description="Agents that ask before they act.")
    engine = make_engine(settings.database_url)
    app.state.settings = settings
    app.state.engine = engine
    app.state.session_factory = make_session_factory(engine)
    app.state.live3d = Live3DHub(app.state.session_factory, idle_episode_s=settings.idle_episode_s)
    app.state.episodes = EpisodeService(observers=[app.state.live3d], idle_s=settings.idle_episode_s)
    app.router.on_shutdown.append(app.state.live3d.close)
    _add_question_desk(app, settings)

    app.include_router(health.router)
    app.include_router(episodes.router)
    app.include_router(relay.router)
    app.include_router(questions.router)
    app.include_router(volunteers.router)
    _add_error_handlers(app)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    app.mount("/", StaticFiles(directory=str(FRONTEND), html=True), name="frontend")
    return app


def _add_question_desk(app: FastAPI, settings: Settings) -> None:
    """Volunteers answering questions: the desk routes them; the notifier wakes whoever waits."""
    shared = settings.database_url.startswith("postgresql")
    notifier = PostgresNotifier(settings.database_url) if shared else LocalNotifier()
    app.state.notifier = notifier
    app.state.questions = QuestionDesk(
        app.state.session_factory, app.state.episodes, notifier,
        lease_s=settings.volunteer_lease_s, reconnect_s=settings.volunteer_reconnect_s, shared=shared,
    )

    async def start() -> None:
        await notifier.start()
        await app.state.questions.start()

    async def stop() -> None:
        await app.state.questions.close()
        await notifier.close()

    app.router.on_startup.append(start)
    app.router.on_shutdown.insert(0, stop)


class _BodyTooLarge(Exception):
    pass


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
        too_large = _error(413, f"request body over {self.max_bytes} bytes")
        if not declared.isdigit() or int(declared) > self.max_bytes:
            await too_large(scope, receive, send)
            return
        received = 0

        async def counted() -> Message:
            nonlocal received
            message = await receive()
            received += len(message.get("body", b""))
            if received > self.max_bytes:
                raise _BodyTooLarge
            return message

        try:
            await self.app(scope, counted, send)
        except _BodyTooLarge:
            await too_large(scope, receive, send)


def _error(status: int, message: str, **extra: object) -> JSONResponse:
    return JSONResponse(status_code=status, content={"detail": message, **extra})


def _describe(errors: list[dict]) -> str:
    parts = []
    for error in errors:
        where = ".".join(str(p) for p in error.get("loc", ()) if p != "body")
        parts.append(f"{where}: {error.get('msg')}" if where else str(error.get("msg")))
    return "; ".join(parts)


def _add_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(RequestValidationError)
    async def invalid_request(_request: Request, error: RequestValidationError) -> JSONResponse:
        errors = [{k: v for k, v in e.items() if k in ("loc", "msg", "type")} for e in error.errors()]
        return _error(422, _describe(errors), errors=errors)

    @app.exception_handler(InvalidWorldError)
    async def invalid_world(_request: Request, error: InvalidWorldError) -> JSONResponse:
        return _error(422, str(error))

    @app.exception_handler(EpisodeNotFoundError)
    async def not_found(_request: Request, error: EpisodeNotFoundError) -> JSONResponse:
        return _error(404, str(error))

    @app.exception_handler(QuestionNotFoundError)
    async def question_not_found(_request: Request, error: QuestionNotFoundError) -> JSONResponse:
        return _error(404, str(error))

    @app.exception_handler(QuestionPendingError)
    async def question_pending(_request: Request, error: QuestionPendingError) -> JSONResponse:
        return _error(409, str(error), question_id=error.question_id)

    @app.exception_handler(Exception)
    async def unexpected(_request: Request, error: Exception) -> JSONResponse:
        log.exception("unexpected error", exc_info=error)
        return _error(500, "internal error; the request was not applied")

    @app.exception_handler(EpisodeFinishedError)
    async def finished(_request: Request, error: EpisodeFinishedError) -> JSONResponse:
        return _error(409, str(error))
