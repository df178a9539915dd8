"""Every SQL statement about what researchers review: the episodes table, one episode, and of volunteers their
answers and marks, pausing, erasure.

The table's pages are read by key (``services.review`` says how); the answers are scored on reading by
``services.volunteer_review``; only a researcher's mark is stored.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Literal

from sqlalchemy import ColumnElement, Row, Select, and_, delete, func, select, tuple_, update
from sqlalchemy.orm import InstrumentedAttribute, Session
from sqlalchemy.sql.elements import UnaryExpression
from sqlalchemy.sql.selectable import Subquery

from askloop.backend.models import (
    Answer,
    Episode,
    Erasure,
    Judgement,
    LLMCall,
    Offer,
    Photo,
    Question,
    Turn,
    Volunteer,
    utcnow,
)
from askloop.backend.schemas.filters import EpisodeFilters
from askloop.backend.store.filters import apply, config_field
from askloop.backend.store.time_on_task import time_on_task

ERASED = "[erased at the volunteer's request]"
Verdict = Literal["correct", "wrong", "unclear"]


# -- the episodes table and one episode --------------------------------------------------------------


Sort = Literal["created", "reward", "agent", "outcome", "world"]
SORT_COLUMNS: dict[str, InstrumentedAttribute[Any]] = {
    "created": Episode.created_at,
    "reward": Episode.total_reward,
    "agent": Episode.agent,
    "outcome": Episode.outcome,
    "world": Episode.env,
}


def key_columns(sort: Sort) -> list[InstrumentedAttribute[Any]]:
    """The order of the table sorted by ``sort``: the column, then ties by the time created and the id."""
    tie_break = [Episode.created_at, Episode.id]
    return tie_break if sort == "created" else [SORT_COLUMNS[sort], *tie_break]


def table_lines(
    session: Session,
    filters: EpisodeFilters,
    *,
    sort: Sort,
    descending: bool,
    after: tuple[Any, ...] | None,
    limit: int,
) -> list[Row[Any]]:
    """Up to ``limit`` lines of the table of the episodes ``filters`` select, in the order of ``key_columns(sort)``
    that way, after the episode of key ``after`` (None: from the first)."""
    columns = key_columns(sort)
    order = [column.desc() if descending else column.asc() for column in columns]
    statement = apply(select(Episode.id), filters, session).order_by(*order)
    found: list[Row[Any]] = []
    for beyond in [None] if after is None else _beyond(session, columns, after, descending):
        ids = (statement if beyond is None else statement.where(beyond)).limit(limit - len(found))
        found += session.execute(_lines(ids.subquery(), order)).all()
        if len(found) >= limit:
            break
    return found


def _lines(ids: Subquery, order: list[UnaryExpression[Any]]) -> Select[*tuple[Any, ...]]:
    """The table's lines of the episodes ``ids`` (a subquery) selects, in ``order``: one statement."""
    in_episode = Turn.episode_id == Episode.id
    return (
        select(
            Episode.id,
            Episode.public_id,
            Episode.created_at,
            Episode.env,
            func.coalesce(config_field("variant"), config_field("task")).label("variant"),
            config_field("split").label("split"),
            Episode.task,
            Episode.agent,
            Episode.answerer,
            Episode.status,
            Episode.outcome,
            Episode.total_reward,
            select(func.count()).where(in_episode).scalar_subquery().label("turns"),
            select(func.count()).where(in_episode, Turn.kind == "ask").scalar_subquery().label("questions"),
        )
        .join(ids, ids.c.id == Episode.id)
        .order_by(*order)
    )


def _beyond(
    session: Session, columns: list[InstrumentedAttribute[Any]], key: tuple[Any, ...], descending: bool
) -> list[ColumnElement[bool]]:
    """The episodes after ``key`` in the order of ``columns``, as ranges one index reads in turn.

    A row comparison reads the episodes after the key up to where the first column is NULL; NULLs
    sort at one end (SQLite's first going up, PostgreSQL's last), which is the second range when
    they come after the key, or the non-NULL rest when the key is a NULL.
    """
    first, *rest = columns
    if not first.nullable:
        return [_after(columns, key, descending)]
    nulls_last = descending == (session.get_bind().dialect.name == "sqlite")
    if key[0] is None:
        ties = and_(first.is_(None), _after(rest, key[1:], descending))
        return [ties] if nulls_last else [ties, first.is_not(None)]
    return [_after(columns, key, descending), *([first.is_(None)] if nulls_last else [])]


def _after(columns: list[InstrumentedAttribute[Any]], key: tuple[Any, ...], descending: bool) -> ColumnElement[bool]:
    """``columns`` after ``key`` in that direction (a row comparison, which both databases read from an index)."""
    row = tuple_(*columns)
    return row < key if descending else row > key


@dataclass(frozen=True)
class StoredReview:
    """An episode with its turns in order and its questions."""

    episode: Episode
    turns: Sequence[Turn]
    questions: Sequence[Question]


def episode_for_review(session: Session, episode_id: int) -> StoredReview | None:
    """The episode with its turns and questions; None if there is none."""
    episode = session.get(Episode, episode_id)
    if episode is None:
        return None
    turns = session.scalars(select(Turn).where(Turn.episode_id == episode_id).order_by(Turn.index)).all()
    questions = session.scalars(select(Question).where(Question.episode_id == episode_id)).all()
    return StoredReview(episode, turns, questions)


# -- volunteers' answers ------------------------------------------------------------------------


@dataclass(frozen=True)
class StoredAnswer:
    """A volunteer's answer as stored, with its question and the researcher's mark."""

    id: int
    question_id: int
    episode_id: str
    """The episode's public id."""
    index: int
    """The turn the question became."""
    env: str
    volunteer: str
    display_name: str | None
    question: str
    briefing: str
    text: str
    seconds_to_answer: float
    late: bool
    created_at: datetime
    verdict: Verdict | None
    note: str
    marked_by: str | None
    """Who made the mark (None: no mark)."""
    marked_at: datetime | None


def _answer_query() -> Select[*tuple[Any, ...]]:
    return (
        select(
            Answer.id,
            Answer.question_id,
            Episode.public_id.label("episode_id"),
            Question.index,
            Episode.env,
            Volunteer.anonymous_id.label("volunteer"),
            Volunteer.display_name,
            Question.text.label("question"),
            Question.briefing,
            Answer.text,
            Answer.seconds_to_answer,
            Answer.late,
            Answer.created_at,
            Judgement.verdict,
            func.coalesce(Judgement.note, "").label("note"),
            Judgement.judged_by.label("marked_by"),
            Judgement.judged_at.label("marked_at"),
        )
        .join(Question, Question.id == Answer.question_id)
        .join(Episode, Episode.id == Question.episode_id)
        .join(Volunteer, Volunteer.id == Answer.volunteer_id)
        .outerjoin(Judgement, Judgement.answer_id == Answer.id)
        .order_by(Answer.id)
    )


def stored_answers(session: Session, *, volunteer: str | None = None, episode: str | None = None) -> list[StoredAnswer]:
    """Volunteers' answers (of this volunteer, in this episode), oldest first."""
    query = _answer_query()
    if volunteer is not None:
        query = query.where(Volunteer.anonymous_id == volunteer)
    if episode is not None:
        query = query.where(Episode.public_id == episode)
    return [StoredAnswer(**row._asdict()) for row in session.execute(query)]


def stored_answer(session: Session, answer_id: int) -> StoredAnswer | None:
    row = session.execute(_answer_query().where(Answer.id == answer_id)).one_or_none()
    return None if row is None else StoredAnswer(**row._asdict())


def marked_answers(session: Session, env: str) -> Iterator[StoredAnswer]:
    """The delivered answers in ``env`` that a researcher marked, by episode and turn (read as they are used)."""
    query = _answer_query().where(Episode.env == env, Answer.late.is_(False), Judgement.verdict.is_not(None))
    for row in session.execute(query.order_by(None).order_by(Question.episode_id, Question.index)):
        yield StoredAnswer(**row._asdict())


def delivered_answers_in(session: Session, episode_ids: Sequence[int]) -> list[StoredAnswer]:
    """The delivered answers in these episodes (by row id), with their marks, by episode and turn."""
    query = _answer_query().where(Question.episode_id.in_(episode_ids), Answer.late.is_(False))
    rows = session.execute(query.order_by(None).order_by(Question.episode_id, Question.index, Answer.id))
    return [StoredAnswer(**row._asdict()) for row in rows]


def mark(session: Session, answer_id: int, *, verdict: Verdict, note: str, by: str) -> bool:
    """Store (or replace) a researcher's mark on an answer; False if there is no such answer."""
    if session.get(Answer, answer_id) is None:
        return False
    mark = session.scalars(select(Judgement).where(Judgement.answer_id == answer_id)).one_or_none()
    if mark is None:
        mark = Judgement(answer_id=answer_id)
        session.add(mark)
    mark.verdict, mark.note, mark.judged_by, mark.judged_at = verdict, note, by, utcnow()
    session.commit()
    return True


# -- volunteers ---------------------------------------------------------------------------------


def volunteers(session: Session, anonymous_id: str | None = None) -> list[Volunteer]:
    """Every volunteer (or only this one), in the order they joined."""
    people = select(Volunteer).order_by(Volunteer.id)
    if anonymous_id is not None:
        people = people.where(Volunteer.anonymous_id == anonymous_id)
    return list(session.scalars(people))


def offer_ends(session: Session, volunteer_ids: list[int]) -> Counter[tuple[int, str | None]]:
    """How many of these volunteers' offers ended each way (None: still open), by (volunteer id, how)."""
    ends: Counter[tuple[int, str | None]] = Counter()
    for volunteer_id, ended, count in session.execute(
        select(Offer.volunteer_id, Offer.ended, func.count())
        .where(Offer.volunteer_id.in_(volunteer_ids))
        .group_by(Offer.volunteer_id, Offer.ended)
    ):
        ends[(volunteer_id, ended)] = count
    return ends


def answer_seconds(session: Session, volunteer_ids: list[int]) -> defaultdict[int, list[float]]:
    """The seconds each of these volunteers took for each of their delivered answers, by volunteer id."""
    seconds: defaultdict[int, list[float]] = defaultdict(list)
    for volunteer_id, taken in session.execute(
        select(Answer.volunteer_id, Answer.seconds_to_answer).where(
            Answer.volunteer_id.in_(volunteer_ids), Answer.late.is_(False)
        )
    ):
        seconds[volunteer_id].append(taken)
    return seconds


@dataclass(frozen=True)
class TimeOnTask:
    first_answer_at: datetime | None
    last_answer_at: datetime | None
    active_seconds: float


def times_on_task(session: Session, volunteer_ids: list[int]) -> dict[int, TimeOnTask]:
    """Each of these volunteers' first and last answer, and the seconds they held questions, by volunteer id."""
    query = select(Volunteer.id, *time_on_task(Volunteer.id, utcnow())).where(Volunteer.id.in_(volunteer_ids))
    return {
        row.id: TimeOnTask(row.first_answer_at, row.last_answer_at, row.active_seconds)
        for row in session.execute(query)
    }


def set_paused(session: Session, anonymous_id: str, paused: bool) -> bool:
    """Pause a volunteer or let them answer again; False if there is no such one."""
    changed = session.execute(update(Volunteer).where(Volunteer.anonymous_id == anonymous_id).values(paused=paused))
    session.commit()
    return bool(changed.rowcount)  # type: ignore[attr-defined]


def erase(session: Session, anonymous_id: str, *, by: str) -> Erasure | None:
    """Erase a volunteer's data on request, in one transaction, and log it; None if there is no such volunteer.

    Their answers' text and the replies of the turns they answered become ``ERASED``, and so does their text wherever
    the model calls of those episodes quote it; the turns, questions and offers stay (the episode's structure, timings
    and who answered, by anonymous id).
    Their display name is removed and they are paused, so that nothing new of theirs is stored.
    """
    volunteer = session.scalars(select(Volunteer).where(Volunteer.anonymous_id == anonymous_id)).one_or_none()
    if volunteer is None:
        return None
    _erase_from_model_calls(session, volunteer.id)  # first: it finds their text in the answers
    erased_answers = session.execute(
        update(Answer).where(Answer.volunteer_id == volunteer.id, Answer.text != ERASED).values(text=ERASED)
    ).rowcount  # type: ignore[attr-defined]
    erased_turns = session.execute(
        update(Turn).where(Turn.volunteer == anonymous_id, Turn.reply != ERASED).values(reply=ERASED)
    ).rowcount  # type: ignore[attr-defined]
    for question in session.scalars(
        select(Question).where(Question.result.is_not(None), Question.id.in_(_answered_questions(anonymous_id)))
    ):
        question.result = {**(question.result or {}), "observation": ERASED}
    _erase_open_world(session, volunteer.id)
    volunteer.display_name = None
    volunteer.paused = True
    log = Erasure(volunteer=anonymous_id, erased_by=by, erased_at=utcnow(), answers=erased_answers, turns=erased_turns)
    session.add(log)
    session.commit()
    return log


def _erase_from_model_calls(session: Session, volunteer_id: int) -> None:
    """An agent's later prompts (and a captioner's) quote what the volunteer typed: it goes from those of its episode."""
    typed: dict[int, set[str]] = {}
    query = (
        select(Question.episode_id, Answer.text)
        .join(Question, Question.id == Answer.question_id)
        .where(Answer.volunteer_id == volunteer_id, Answer.text != ERASED)
    )
    for episode_id, text in session.execute(query):
        typed.setdefault(episode_id, set()).add(text)
    for call in session.scalars(select(LLMCall).where(LLMCall.episode_id.in_(typed))):
        texts = sorted(typed[call.episode_id], key=len, reverse=True)  # a longer text first: it may hold a shorter
        call.prompt, call.reply = _without(call.prompt, texts), _without(call.reply, texts)


def _without(value: Any, texts: list[str]) -> Any:
    """``value`` (text, or JSON made of lists and dicts) with each of ``texts`` in its strings replaced by ``ERASED``."""
    if isinstance(value, str):
        for text in texts:
            value = value.replace(text, ERASED)
        return value
    if isinstance(value, list):
        return [_without(item, texts) for item in value]
    if isinstance(value, dict):
        return {key: _without(item, texts) for key, item in value.items()}
    return value


def _erase_open_world(session: Session, volunteer_id: int) -> None:
    """Their photos go, and the first observations they typed (an open episode's look is no turn)."""
    session.execute(delete(Photo).where(Photo.volunteer_id == volunteer_id))
    looked = select(Answer.question_id).where(Answer.volunteer_id == volunteer_id, Answer.late.is_(False))
    for look in session.scalars(select(Question).where(Question.kind == "look", Question.id.in_(looked))):
        look.result = {**(look.result or {}), "observation": ERASED, "photo": None}
        session.execute(update(Episode).where(Episode.id == look.episode_id).values(observation=ERASED))


def _answered_questions(anonymous_id: str) -> Select[int]:
    """The questions whose turn this volunteer's answer became."""
    return (
        select(Question.id)
        .join(Turn, (Turn.episode_id == Question.episode_id) & (Turn.index == Question.index))
        .where(Turn.volunteer == anonymous_id)
    )


def erasures(session: Session) -> list[Erasure]:
    return list(session.scalars(select(Erasure).order_by(Erasure.id)))
