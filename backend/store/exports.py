"""The statements of the exports: every table's rows of the selected episodes, and the dialogues of the ABA-FT records.

Rows come through a server-side cursor (``yield_per``: PostgreSQL streams them, SQLite steps its
cursor) in partitions of ``CHUNK_ROWS``, so memory stays flat however many rows there are.
Every table's columns are selected as stored, but a turn's binary ``motion``; offers and answers
also carry the volunteer's anonymous id, and answers their episode's public id, their question and the mark; the volunteers (those offered or answering the selected episodes' questions)
carry their participant pool's ids and their time on task.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, Literal

from sqlalchemy import Engine, Result, Select, select

from askloop.backend.models import Answer, Episode, Judgement, Offer, Question, Turn, Volunteer, utcnow
from askloop.backend.schemas.filters import EpisodeFilters
from askloop.backend.store.filters import apply
from askloop.backend.store.time_on_task import time_on_task

RowTable = Literal["episodes", "turns", "questions", "offers", "answers", "volunteers"]
CHUNK_ROWS = 2000


def statement(table: RowTable, filters: EpisodeFilters) -> Select[Any]:
    """The rows of ``table`` that belong to the episodes ``filters`` select, in the order they were stored."""
    episodes = apply(select(Episode.id), filters)
    if table == "episodes":
        return apply(select(*Episode.__table__.columns), filters).order_by(Episode.id)
    if table == "turns":
        columns = [c for c in Turn.__table__.columns if c.name != "motion"]
        return select(*columns).where(Turn.episode_id.in_(episodes)).order_by(Turn.id)
    if table == "questions":
        return select(*Question.__table__.columns).where(Question.episode_id.in_(episodes)).order_by(Question.id)
    asked = select(Question.id).where(Question.episode_id.in_(episodes))
    if table == "volunteers":
        return _volunteers(asked)
    if table == "answers":
        return _answers(asked)
    return (
        select(*Offer.__table__.columns, Volunteer.anonymous_id.label("volunteer"))
        .join(Volunteer, Volunteer.id == Offer.volunteer_id)
        .where(Offer.question_id.in_(asked))
        .order_by(Offer.id)
    )


def _answers(asked: Select[Any]) -> Select[Any]:
    """The answers to these questions, each with its volunteer, its episode's public id and world, the question and
    the facts its volunteer read, and the researcher's mark (``services.exports`` adds the automatic score)."""
    return (
        select(
            *Answer.__table__.columns,
            Volunteer.anonymous_id.label("volunteer"),
            Episode.public_id.label("episode"),
            Episode.env,
            Question.text.label("question"),
            Question.briefing.label("facts"),
            Judgement.verdict.label("mark"),
            Judgement.note.label("mark_note"),
            Judgement.judged_by.label("marked_by"),
            Judgement.judged_at.label("marked_at"),
        )
        .join(Volunteer, Volunteer.id == Answer.volunteer_id)
        .join(Question, Question.id == Answer.question_id)
        .join(Episode, Episode.id == Question.episode_id)
        .outerjoin(Judgement, Judgement.answer_id == Answer.id)
        .where(Answer.question_id.in_(asked))
        .order_by(Answer.id)
    )


def _volunteers(asked: Select[Any]) -> Select[Any]:
    """The volunteers offered or answering these questions, with their time on task; never their session's hash."""
    offered = select(Offer.volunteer_id).where(Offer.question_id.in_(asked))
    involved = offered.union(select(Answer.volunteer_id).where(Answer.question_id.in_(asked)))
    columns = [c for c in Volunteer.__table__.columns if c.name != "session_hash"]
    return (
        select(*columns, *time_on_task(Volunteer.id, utcnow())).where(Volunteer.id.in_(involved)).order_by(Volunteer.id)
    )


@contextmanager
def streamed(engine: Engine, query: Select[Any]) -> Iterator[Result[Any]]:
    """The rows ``query`` selects, the query run on entering, fetched in partitions of ``CHUNK_ROWS`` as they are read."""
    with engine.connect() as connection:
        yield connection.execution_options(yield_per=CHUNK_ROWS).execute(query)


def answered_dialogues(filters: EpisodeFilters) -> Select[Any]:
    """Every turn (its text and reply, with its episode's id, public id, seed, first observation and config) of the
    household episodes ``filters`` select in which a volunteer answered, by episode and turn."""
    answered = select(Turn.episode_id).where(Turn.actor == "volunteer")
    episodes = apply(select(Episode.id), filters).where(Episode.env == "alfworld", Episode.id.in_(answered))
    return (
        select(Episode.id, Episode.public_id, Episode.seed, Episode.observation, Episode.config, Turn.text, Turn.reply)
        .join(Turn, Turn.episode_id == Episode.id)
        .where(Episode.id.in_(episodes))
        .order_by(Episode.id, Turn.index)
    )
