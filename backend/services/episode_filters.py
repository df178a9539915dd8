"""The review's episode filters, applied to any statement that selects from ``episodes``.

(A minimal version for the exports, without ``run`` until runs are stored; the review pages' own module
replaces it at merge.)
"""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, Field
from sqlalchemy import Select, or_, select

from askloop.backend.models import Episode, Turn

Statement = TypeVar("Statement", bound=Select[Any])


class EpisodeFilters(BaseModel):
    """Which episodes: every filter given must hold."""

    world: Literal["alfworld", "arm"] | None = Field(None, description="The world (``env``).")
    variant: str | None = Field(None, max_length=32, description="The household variant.")
    split: str | None = Field(None, max_length=32, description="The household split.")
    agent: str | None = Field(None, max_length=64)
    answerer: Literal["model", "volunteer", "volunteer_then_model"] | None = None
    outcome: Literal["won", "lost", "truncated", "running"] | None = None
    volunteer: str | None = Field(None, max_length=32, description="A volunteer's anonymous id who answered in it.")
    date: dt.date | None = Field(None, description="The day (UTC) it was created.")
    text: str | None = Field(None, max_length=200, description="Text in any turn or reply of its dialogue.")


def apply(statement: Statement, filters: EpisodeFilters) -> Statement:
    """``statement`` (selecting from ``episodes``) narrowed to the episodes ``filters`` select."""
    if filters.world is not None:
        statement = statement.where(Episode.env == filters.world)
    for key in ("variant", "split"):
        if (value := getattr(filters, key)) is not None:
            statement = statement.where(Episode.config[key].as_string() == value)
    if filters.agent is not None:
        statement = statement.where(Episode.agent == filters.agent)
    if filters.answerer is not None:
        statement = statement.where(Episode.answerer == filters.answerer)
    if filters.outcome == "running":
        statement = statement.where(Episode.status == "running")
    elif filters.outcome is not None:
        statement = statement.where(Episode.outcome == filters.outcome)
    if filters.volunteer is not None:
        answered = select(Turn.episode_id).where(Turn.volunteer == filters.volunteer)
        statement = statement.where(Episode.id.in_(answered))
    if filters.date is not None:
        start = dt.datetime.combine(filters.date, dt.time(), dt.UTC)
        statement = statement.where(Episode.created_at >= start, Episode.created_at < start + dt.timedelta(days=1))
    if filters.text:
        pattern = "%" + filters.text.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"
        said = select(Turn.episode_id).where(
            or_(Turn.text.ilike(pattern, escape="\\"), Turn.reply.ilike(pattern, escape="\\"))
        )
        statement = statement.where(Episode.id.in_(said))
    return statement
