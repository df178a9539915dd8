"""Typed dependencies shared by the routes."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Request
from sqlalchemy.orm import Session

from backend.services.episodes import EpisodeService


def get_db(request: Request) -> Iterator[Session]:
    with request.app.state.session_factory() as session:
        yield session


def get_episodes(request: Request) -> EpisodeService:
    return request.app.state.episodes


SessionDep = Annotated[Session, Depends(get_db)]
EpisodesDep = Annotated[EpisodeService, Depends(get_episodes)]
