"""The review's episode filters, applied to any statement that selects from ``episodes``.

(A minimal version for the exports, with the review's names and meanings but none of its indexes; the
review pages' own module replaces it at merge.)
"""

from __future__ import annotations

import datetime as dt
from typing import Any, Literal, TypeVar

from pydantic import BaseModel, Field
from sqlalchemy import Select, or_, select

from askloop.backend.models import Episode, Turn

Statement = TypeVar("Statement", bound=Select[Any])


class EpisodeFilters(BaseModel):
    """Which episodes: every filter given must hold (none given: every episode)."""

    env: Literal["alfworld", "arm"] | None = Field(None, description="The world.")
    variant: Literal["standard", "ambiguous", "multiround", "task1", "task2", "task3"] | None = Field(
        None, description="The household world's variant, or the arm's task."
    )
    split: Literal["train", "id", "ood"] | None = Field(None, description="The household world's split.")
    agent: str | None = Field(None, max_length=64, description="The agent's name, exactly.")
    answerer: Literal["model", "volunteer", "volunteer_then_model"] | None = None
    outcome: Literal["won", "lost", "truncated", "running"] | None = None
    volunteer: str | None = Field(None, max_length=64, description="A volunteer who answered in it (anonymous id).")
    date_from: dt.date | None = Field(None, description="Created on this day (UTC) or later.")
    date_to: dt.date | None = Field(None, description="Created on this day (UTC) or earlier.")
    text: str | None = Field(None, min_length=3, max_length=200, description="Text in a turn of its dialogue.")


def apply(statement: Statement, filters: EpisodeFilters) -> Statement:
    """``statement`` (selecting from ``episodes``) narrowed to the episodes ``filters`` select."""
    if filters.variant is not None:
        key = "task" if filters.variant.startswith("task") else "variant"
        statement = statement.where(Episode.config[key].as_string() == filters.variant)
    if filters.split is not None:
        statement = statement.where(Episode.config["split"].as_string() == filters.split)
    for column, value in (
        (Episode.env, filters.env),
        (Episode.agent, filters.agent),
        (Episode.answerer, filters.answerer),
    ):
        if value is not None:
            statement = statement.where(column == value)
    if filters.outcome == "running":
        statement = statement.where(Episode.status == "running")
    elif filters.outcome is not None:
        statement = statement.where(Episode.outcome == filters.outcome)
    if filters.volunteer is not None:
        answered = select(Turn.episode_id).where(Turn.volunteer == filters.volunteer)
        statement = statement.where(Episode.id.in_(answered))
    if filters.date_from is not None:
        statement = statement.where(Episode.created_at >= _midnight(filters.date_from))
    if filters.date_to is not None:
        statement = statement.where(Episode.created_at < _midnight(filters.date_to + dt.timedelta(days=1)))
    if filters.text is not None:
        pattern = "%" + filters.text.replace("\\", "\\\\").replace("%", "\\%").replace("_", "\\_") + "%"
        said = or_(Turn.text.ilike(pattern, escape="\\"), Turn.reply.ilike(pattern, escape="\\"))
        statement = statement.where(Episode.id.in_(select(Turn.episode_id).where(said)))
    return statement


def _midnight(day: dt.date) -> dt.datetime:
    return dt.datetime.combine(day, dt.time(), tzinfo=dt.UTC)
