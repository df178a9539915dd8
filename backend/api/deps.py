"""Typed dependencies shared by the routes."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Annotated

from fastapi import Depends, Path, Request
from sqlalchemy.orm import Session, sessionmaker

from askloop.backend.services.episodes import EpisodeService


def get_db(request: Request) -> Iterator[Session]:
    with request.app.state.session_factory() as session:
        yield session


async def get_episodes(request: Request) -> EpisodeService:
    return request.app.state.episodes


async def get_session_factory(request: Request) -> sessionmaker[Session]:
    return request.app.state.session_factory


SessionDep = Annotated[Session, Depends(get_db)]
SessionFactoryDep = Annotated[sessionmaker[Session], Depends(get_session_factory)]
EpisodesDep = Annotated[EpisodeService, Depends(get_episodes)]

EpisodeId = Annotated[int, Path(ge=1, le=2**31 - 1, description="The episode's id.")]
