"""What the review pages read: a page of the episodes table, and one episode with everything behind its turns.

The table pages by offset on an indexed order (the sort column, then the id) and reads one row
more than the page to know whether another page follows; it never counts the matching episodes,
which for a broad filter or a common text over 100,000 episodes would read them all.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any, Literal

from sqlalchemy import Integer, case, func, select
from sqlalchemy.orm import InstrumentedAttribute, Session
from sqlalchemy.sql.elements import UnaryExpression

from askloop.backend.models import Answer, Episode, Question, Turn, Volunteer
from askloop.backend.services.episode_filters import EpisodeFilters, apply, config_field

Sort = Literal["created", "reward", "agent", "outcome", "world"]
SORT_COLUMNS: dict[str, InstrumentedAttribute[Any]] = {
    "created": Episode.created_at,
    "reward": Episode.total_reward,
    "agent": Episode.agent,
    "outcome": Episode.outcome,
    "world": Episode.env,
}


@dataclass(frozen=True)
class EpisodeRow:
    """One line of the episodes table."""

    id: int
    public_id: str
    created_at: datetime
    env: str
    variant: str | None
    split: str | None
    task: str
    agent: str | None
    answerer: str
    status: str
    outcome: str | None
    total_reward: float
    turns: int
    questions: int


@dataclass(frozen=True)
class EpisodesPage:
    rows: list[EpisodeRow]
    more: bool
    """Another page follows."""


def episodes_page(
    session: Session,
    filters: EpisodeFilters,
    *,
    sort: Sort = "created",
    descending: bool = True,
    limit: int,
    offset: int,
) -> EpisodesPage:
    """A page of the episodes ``filters`` select, in the order asked (ties by id, in the same direction)."""
    column = SORT_COLUMNS[sort]
    order: list[UnaryExpression[Any]] = [
        column.desc() if descending else column.asc(),
        Episode.id.desc() if descending else Episode.id.asc(),
    ]
    variant = func.coalesce(config_field("variant"), config_field("task"))
    query = select(
        Episode.id,
        Episode.public_id,
        Episode.created_at,
        Episode.env,
        variant.label("variant"),
        config_field("split").label("split"),
        Episode.task,
        Episode.agent,
        Episode.answerer,
        Episode.status,
        Episode.outcome,
        Episode.total_reward,
    )
    # The page's ids first, from the indexes alone; only then its rows (an offset's skipped rows are never read).
    ids = apply(select(Episode.id), filters).order_by(*order).limit(limit + 1).offset(offset).subquery()
    found = session.execute(query.join(ids, ids.c.id == Episode.id).order_by(*order)).all()
    more, found = len(found) > limit, found[:limit]
    counts = _turn_counts(session, [row.id for row in found])
    rows = [
        EpisodeRow(**row._asdict(), turns=counts.get(row.id, (0, 0))[0], questions=counts.get(row.id, (0, 0))[1])
        for row in found
    ]
    return EpisodesPage(rows=rows, more=more)


def _turn_counts(session: Session, episode_ids: list[int]) -> dict[int, tuple[int, int]]:
    """Turns and questions of each episode."""
    if not episode_ids:
        return {}
    asks = func.sum(case((Turn.kind == "ask", 1), else_=0)).cast(Integer)
    query = (
        select(Turn.episode_id, func.count(), asks).where(Turn.episode_id.in_(episode_ids)).group_by(Turn.episode_id)
    )
    return {row[0]: (row[1], row[2] or 0) for row in session.execute(query)}


@dataclass(frozen=True)
class AnswerRow:
    """Something a volunteer typed in answer to a question, delivered or not."""

    id: int
    volunteer: str
    display_name: str | None
    text: str
    seconds_to_answer: float
    late: bool
    created_at: datetime


@dataclass(frozen=True)
class QuestionRow:
    """What the answerer knew when the question was asked, and the volunteers' answers."""

    id: int
    facts: str | None
    status: str
    created_at: datetime
    answered_at: datetime | None
    answers: list[AnswerRow]


@dataclass(frozen=True)
class ReviewTurn:
    index: int
    kind: str
    text: str
    reply: str
    actor: str
    volunteer: str | None
    reward: float
    created_at: datetime
    replied_at: datetime
    question: QuestionRow | None


@dataclass(frozen=True)
class ReviewEpisode:
    episode: Episode
    turns: list[ReviewTurn]
    pending: QuestionRow | None
    """A question still waiting for its answer (it is not a turn yet)."""
    pending_text: str | None


def review_episode(session: Session, episode_id: int) -> ReviewEpisode | None:
    """The episode with, beside each question, the privileged facts and every answer; None if there is none."""
    episode = session.get(Episode, episode_id)
    if episode is None:
        return None
    turns = session.scalars(select(Turn).where(Turn.episode_id == episode_id).order_by(Turn.index)).all()
    questions = {q.index: q for q in session.scalars(select(Question).where(Question.episode_id == episode_id))}
    answers: dict[int, list[AnswerRow]] = {}
    query = (
        select(Answer, Volunteer.anonymous_id, Volunteer.display_name)
        .join(Volunteer, Volunteer.id == Answer.volunteer_id)
        .join(Question, Question.id == Answer.question_id)
        .where(Question.episode_id == episode_id)
        .order_by(Answer.id)
    )
    for answer, anonymous_id, display_name in session.execute(query):
        answers.setdefault(answer.question_id, []).append(
            AnswerRow(
                answer.id,
                anonymous_id,
                display_name,
                answer.text,
                answer.seconds_to_answer,
                answer.late,
                answer.created_at,
            )
        )

    def question_row(question: Question) -> QuestionRow:
        return QuestionRow(
            question.id,
            question.briefing,
            question.status,
            question.created_at,
            question.answered_at,
            answers.get(question.id, []),
        )

    stored = {turn.index for turn in turns}
    pending = next((q for index, q in sorted(questions.items()) if index not in stored), None)
    return ReviewEpisode(
        episode=episode,
        turns=[
            ReviewTurn(
                turn.index,
                turn.kind,
                turn.text,
                turn.reply,
                turn.actor,
                turn.volunteer,
                turn.reward,
                turn.created_at,
                turn.replied_at,
                question_row(questions[turn.index]) if turn.index in questions else None,
            )
            for turn in turns
        ],
        pending=None if pending is None else question_row(pending),
        pending_text=None if pending is None else pending.text,
    )
