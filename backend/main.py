"""The FastAPI application: routes, error handlers, and the pages in ``frontend/``."""

from __future__ import annotations

import logging
from pathlib import Path

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from fastapi.staticfiles import StaticFiles

from backend.api.routes import episodes, health
from backend.core.config import Settings, get_settings
from backend.core.db import make_engine, make_session_factory
from backend.live3d import Live3DHub, relay
from backend.services.episodes import EpisodeFinishedError, EpisodeNotFoundError, EpisodeService
from backend.worlds import InvalidWorldError

FRONTEND = Path(__file__).resolve().parent.parent / "frontend"
log = logging.getLogger("askloop")


def create_app(settings: Settings | None = None) -> FastAPI:
    settings = settings or get_settings()
    app = FastAPI(title="askloop", version="0.1.0", description="Agents that ask before they act.")
    engine = make_engine(settings.database_url)
    app.state.settings = settings
    app.state.engine = engine
    app.state.session_factory = make_session_factory(engine)
    app.state.live3d = Live3DHub(app.state.session_factory)
    app.state.episodes = EpisodeService(observers=[app.state.live3d])
    app.router.on_shutdown.append(app.state.live3d.close)

    app.include_router(health.router)
    app.include_router(episodes.router)
    app.include_router(relay.router)
    _add_error_handlers(app)
    app.mount("/", StaticFiles(directory=FRONTEND, html=True), name="frontend")
    return app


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

    @app.exception_handler(EpisodeFinishedError)
    async def finished(_request: Request, error: EpisodeFinishedError) -> JSONResponse:
        return _error(409, str(error))
