"""Every SQL statement about volunteers, their questions, offers (leases) and answers.

A question is an ``ask:`` turn of a volunteer-answered episode waiting for its answer; the turn
itself is stored (by ``episodes.append_answered_turns``) when the answer arrives, in the same transaction as
the claim that marks the question answered, so an answer is delivered at most once.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any, cast

from sqlalchemy import (
    Connection,
    Table,
    and_,
    bindparam,
    func,
    insert,
    select,
    tuple_,
    update,
)
from sqlalchemy.orm import Session

from askloop.backend.core.db import reading, write
from askloop.backend.models import Answer, Episode, Offer, Question, Turn, utcnow
from askloop.backend.store import episodes as episode_store
from askloop.backend.store.episodes import CallLike
from askloop.backend.store.idempotency import Reply, write_question_replies
from askloop.backend.store.offers import IS_PENDING, OFFER_COLUMNS, OfferRow
from askloop.backend.store.volunteers import delivered_count


@dataclass(frozen=True)
class QuestionRow:
    id: int
    episode_id: int
    index: int
    text: str
    briefing: str
    status: str
    model_after: datetime | None
    result: dict[str, Any] | None
    created_at: datetime
    kind: str = "question"
    """``question``, or in the open world ``look`` or ``action``."""
    sticky: bool = False
    """Goes to the volunteer holding its episode (the open world)."""
    offered_before: bool = False
    """It was offered to someone before (read only by ``free_questions`` and ``held_episodes_questions``)."""


QUESTIONS = cast(Table, Question.__table__)
OFFERS = cast(Table, Offer.__table__)
ANSWERS = cast(Table, Answer.__table__)
EPISODES = cast(Table, Episode.__table__)
TURNS = cast(Table, Turn.__table__)
QUESTION_COLUMNS = [QUESTIONS.c[name] for name in QuestionRow.__dataclass_fields__ if name != "offered_before"]
"""Hot reads select these columns (Core: no ORM objects to build) into the rows above."""


# The statements of the routing hot path (a question asked, offered, answered), built once: building a statement
# and its cache key costs several times what SQLite takes to run it.
_SELECT_QUESTIONS = select(*QUESTION_COLUMNS).where(QUESTIONS.c.id.in_(bindparam("question_ids", expanding=True)))
_SELECT_PENDING_OF_EPISODE = select(QUESTIONS.c.id).where(QUESTIONS.c.episode_id == bindparam("episode_id"), IS_PENDING)
_SELECT_TURN_STATES = select(
    EPISODES.c.id,
    select(QUESTIONS.c.id).where(QUESTIONS.c.episode_id == EPISODES.c.id, IS_PENDING).limit(1).scalar_subquery(),
    select(func.count()).select_from(TURNS).where(TURNS.c.episode_id == EPISODES.c.id).scalar_subquery(),
).where(EPISODES.c.id.in_(bindparam("episode_ids", expanding=True)))
_OPEN_OFFER_OF_QUESTION = select(OFFERS.c.id).where(OFFERS.c.question_id == QUESTIONS.c.id, OFFERS.c.ended.is_(None))
_SELECT_UNOFFERED = select(
    *QUESTION_COLUMNS,
    select(OFFERS.c.id).where(OFFERS.c.question_id == QUESTIONS.c.id).exists().label("offered_before"),
).where(IS_PENDING, ~_OPEN_OFFER_OF_QUESTION.exists())
_SELECT_FREE_QUESTIONS = (
    _SELECT_UNOFFERED.where(
        QUESTIONS.c.id > bindparam("after"),
        ~and_(QUESTIONS.c.sticky, QUESTIONS.c.episode_id.in_(bindparam("held_episodes", expanding=True))),
    )
    .order_by(QUESTIONS.c.id)
    .limit(bindparam("limit"))
)
_SELECT_HELD_EPISODES_QUESTIONS = _SELECT_UNOFFERED.where(
    QUESTIONS.c.sticky, QUESTIONS.c.episode_id.in_(bindparam("episode_ids", expanding=True))
).order_by(QUESTIONS.c.id)
_SELECT_DUE = (
    select(*QUESTION_COLUMNS).where(IS_PENDING, QUESTIONS.c.model_after <= bindparam("now")).order_by(QUESTIONS.c.id)
)
_SELECT_NEXT_DUE = select(func.min(QUESTIONS.c.model_after)).where(
    IS_PENDING, QUESTIONS.c.model_after > bindparam("now")
)
_SELECT_ANSWERING = (
    select(*OFFER_COLUMNS, *(column.label(f"q_{column.name}") for column in QUESTION_COLUMNS))
    .add_columns(delivered_count(OFFERS.c.volunteer_id).label("answered"))
    .join_from(OFFERS, QUESTIONS, QUESTIONS.c.id == OFFERS.c.question_id)
    .where(tuple_(OFFERS.c.volunteer_id, OFFERS.c.question_id).in_(bindparam("pairs", expanding=True)))
    .order_by(OFFERS.c.id)
)
_INSERT_QUESTIONS = insert(QUESTIONS).returning(QUESTIONS.c.id, sort_by_parameter_order=True)
# Locked in the order of their ids, as every transaction that locks several: no deadlock between them. FOR NO KEY
# UPDATE, as an UPDATE of them takes: an insert of a row that refers to one (an answer, an offer) does not wait for it.
_LOCK_PENDING = (
    select(QUESTIONS.c.id)
    .where(QUESTIONS.c.id.in_(bindparam("question_ids", expanding=True)), IS_PENDING)
    .order_by(QUESTIONS.c.id)
    .with_for_update(key_share=True)
)
_LOCK_OPEN_OFFERS = (
    select(OFFERS.c.id)
    .where(OFFERS.c.id.in_(bindparam("offer_ids", expanding=True)), OFFERS.c.ended.is_(None))
    .order_by(OFFERS.c.id)
    .with_for_update(key_share=True)
)
_CLAIM_QUESTION = (
    update(QUESTIONS)
    .where(QUESTIONS.c.id == bindparam("claimed_id"))
    .values(status="answered", result=bindparam("claimed_result"), answered_at=bindparam("now"))
)
_END_ANSWERED_OFFERS = (
    update(OFFERS)
    .where(OFFERS.c.id.in_(bindparam("offer_ids", expanding=True)))
    .values(ended="answered", ended_at=bindparam("now"))
)
_EXPIRE_OFFERS_OF = (
    update(OFFERS)
    .where(OFFERS.c.question_id.in_(bindparam("question_ids", expanding=True)), OFFERS.c.ended.is_(None))
    .values(ended="expired", ended_at=bindparam("now"))
)
_INSERT_ANSWER = insert(ANSWERS)
_SELECT_BRIEFS = (
    select(Episode.id, Episode.public_id, Episode.env, Episode.task, Episode.observation, Turn.text, Turn.reply)
    .outerjoin(Turn, Turn.episode_id == Episode.id)
    .where(Episode.id.in_(bindparam("episode_ids", expanding=True)))
    .order_by(Episode.id, Turn.index)
)
"""The episodes with their turns, a row a turn (one with no turn for an episode that has none): one round trip."""


# -- volunteers ---------------------------------------------------------------------------------


# -- questions ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class NewQuestion:
    """A question to store: an ``ask:`` turn of a volunteer-answered episode waiting for its answer (or an open world's
    look or action), with the agent's model calls behind it."""

    episode_id: int
    index: int
    text: str
    briefing: str
    model_after: datetime | None
    kind: str = "question"
    sticky: bool = False
    llm_calls: Sequence[CallLike | Mapping[str, Any]] = ()
    reply: Reply | None = None
    """The reply to the step's ``Idempotency-Key`` (a 202), if it had one: stored naming the question."""

    def row(self, created_at: datetime) -> dict[str, Any]:
        return {
            "episode_id": self.episode_id,
            "index": self.index,
            "text": self.text,
            "briefing": self.briefing,
            "status": "pending",
            "model_after": self.model_after,
            "created_at": created_at,
            "kind": self.kind,
            "sticky": self.sticky,
        }


def add_steps(
    session: Session, turns: Sequence[episode_store.TurnWrite], questions: Sequence[NewQuestion]
) -> list[int]:
    """Commit the turns and the pending questions of steps taken together, in one transaction; returns the questions'
    ids. A turn or a question alone that is one statement goes without a transaction around it (``db.write``)."""
    rows = [question.row(utcnow()) for question in questions]
    one_statement = (
        len(turns) + len(questions) == 1
        and all(turn.one_statement for turn in turns)
        and not any(question.llm_calls or question.reply for question in questions)
    )

    def store_steps(connection: Connection) -> list[int]:
        episode_store.write_turns(connection, turns)
        for question in questions:
            episode_store.record_llm_calls(connection, question.episode_id, question.index, question.llm_calls)
        question_ids = list(connection.scalars(_INSERT_QUESTIONS, rows)) if rows else []
        write_question_replies(connection, [question.reply for question in questions], question_ids)
        return question_ids

    return write(session, store_steps, one_statement=one_statement)


def episode_runs(session: Session, episode_ids: set[int]) -> dict[int, str | None]:
    """The run each of these episodes belongs to (None: none), by episode id."""
    query = select(Episode.id, Episode.run_id).where(Episode.id.in_(episode_ids))
    return {row.id: row.run_id for row in session.execute(query)}


def add_look(session: Session, episode_id: int, briefing: str) -> int:
    """An open episode's first observation, a pending ``look`` (index -1), in the session's transaction; its id."""
    look = NewQuestion(episode_id, -1, "", briefing, None, kind="look", sticky=True)
    return int(session.connection().scalars(_INSERT_QUESTIONS, [look.row(utcnow())]).one())


def question_owner(session: Session, question_id: int) -> tuple[bool, int | None]:
    """Whether the question exists, and the evaluator key that owns its episode."""
    row = session.execute(
        select(Episode.owner_key_id).join(Question, Question.episode_id == Episode.id).where(Question.id == question_id)
    ).one_or_none()
    return row is not None, None if row is None else row.owner_key_id


def pending_question_id(session: Session, episode_id: int) -> int | None:
    return session.connection().scalar(_SELECT_PENDING_OF_EPISODE, {"episode_id": episode_id})


def turn_states(session: Session, episode_ids: Sequence[int]) -> dict[int, tuple[int | None, int]]:
    """For each of these episodes, its pending question if one waits, and how many of its turns are stored; one query
    (``db.reading``: outside a transaction unless the session has one open)."""
    with reading(session) as connection:
        rows = connection.execute(_SELECT_TURN_STATES, {"episode_ids": list(episode_ids)})
        return {episode_id: (waiting, stored) for episode_id, waiting, stored in rows}


def questions_after(session: Session, episode_id: int, after: int) -> list[Question]:
    """The episode's questions for turns after index ``after`` (-1: an open episode's first look), in order."""
    query = select(Question).where(Question.episode_id == episode_id, Question.index > after).order_by(Question.index)
    return list(session.scalars(query))


def read_question(session: Session, question_id: int) -> QuestionRow | None:
    return read_questions(session, [question_id]).get(question_id)


def read_questions(session: Session, question_ids: list[int]) -> dict[int, QuestionRow]:
    """The questions of these ids that exist, by id."""
    rows = session.connection().execute(_SELECT_QUESTIONS, {"question_ids": question_ids}).mappings()
    return {row["id"]: QuestionRow(**row) for row in rows}


def free_questions(session: Session, held_episodes: Sequence[int], limit: int, after: int = 0) -> list[QuestionRow]:
    """Up to ``limit`` questions waiting for their answer that nobody holds, oldest first from id ``after``, but those
    of the open episodes ``held_episodes`` (for their holders only); each says whether it was offered before."""
    parameters = {"after": after, "held_episodes": list(held_episodes), "limit": limit}
    return [QuestionRow(**row) for row in session.connection().execute(_SELECT_FREE_QUESTIONS, parameters).mappings()]


def held_episodes_questions(session: Session, episode_ids: Sequence[int]) -> list[QuestionRow]:
    """The questions of these open episodes waiting for their answer that nobody holds (for the episodes' holders)."""
    if not episode_ids:
        return []
    rows = session.connection().execute(_SELECT_HELD_EPISODES_QUESTIONS, {"episode_ids": list(episode_ids)})
    return [QuestionRow(**row) for row in rows.mappings()]


def due_questions(session: Session, now: datetime) -> list[QuestionRow]:
    """The questions waiting for their answer that the human model answers by ``now``, oldest first."""
    return [QuestionRow(**row) for row in session.connection().execute(_SELECT_DUE, {"now": now}).mappings()]


def next_due(session: Session, now: datetime) -> datetime | None:
    """When the human model is next to answer a question waiting, after ``now``."""
    return session.connection().scalar(_SELECT_NEXT_DUE, {"now": now})


@dataclass(frozen=True)
class Answering:
    """What taking a volunteer's answer needs to know, read at once: their latest offer of the question (held if not
    ended), the question, and how many of their answers were delivered before."""

    offer: OfferRow
    question: QuestionRow
    answered: int

    @property
    def held(self) -> bool:
        """The volunteer holds the question's lease, and it still waits: their answer is delivered."""
        return self.offer.ended is None and self.question.status == "pending"


def answering(session: Session, pairs: Sequence[tuple[int, int]]) -> dict[tuple[int, int], Answering]:
    """For each ``(volunteer id, question id)`` of these, the volunteer's latest offer of the question (open, ``ended``
    None: they hold it, since a question has one open offer at a time; or ended), with the question and their count;
    the pairs whose question was never offered to its volunteer are left out. One query, however many."""
    found: dict[tuple[int, int], Answering] = {}
    for row in session.connection().execute(_SELECT_ANSWERING, {"pairs": list(set(pairs))}).mappings():
        offer = OfferRow(**{name: row[name] for name in OfferRow.__dataclass_fields__})
        question = QuestionRow(**{column.name: row[f"q_{column.name}"] for column in QUESTION_COLUMNS})
        found[offer.volunteer_id, offer.question_id] = Answering(offer, question, row["answered"])  # the latest last
    return found


@dataclass(frozen=True)
class AnswerClaim:
    """A question's answer, to be marked with the turn it completes: by the volunteer holding ``offer_id`` with their
    ``answer`` row (text, volunteer, time), or by the human model (both None: whoever holds it loses the lease)."""

    question_id: int
    result: dict[str, Any]
    offer_id: int | None = None
    answer: dict[str, Any] | None = None


def claim(connection: Connection, claims: Sequence[AnswerClaim]) -> list[bool]:
    """Mark these questions answered, each with its result, its offer and its answer, if it still waits and its offer
    is still open; says which were. A statement for each kind of row, however many; the rows checked are locked first,
    so a claim is all or nothing and two never deliver one question."""
    ids = [c.question_id for c in claims]
    pending = set(connection.scalars(_LOCK_PENDING, {"question_ids": ids}))
    offer_ids = [c.offer_id for c in claims if c.offer_id is not None and c.question_id in pending]
    still_open = set(connection.scalars(_LOCK_OPEN_OFFERS, {"offer_ids": offer_ids})) if offer_ids else set()
    claimed: list[bool] = []
    taken: set[int] = set()
    for c in claims:
        claimed.append(c.question_id in pending - taken and c.offer_id in still_open | {None})
        if claimed[-1]:
            taken.add(c.question_id)
    kept = [c for c, ok in zip(claims, claimed, strict=True) if ok]
    if not kept:
        return claimed
    now = utcnow()
    connection.execute(
        _CLAIM_QUESTION, [{"claimed_id": c.question_id, "claimed_result": c.result, "now": now} for c in kept]
    )
    if answered := [c.offer_id for c in kept if c.offer_id is not None]:
        connection.execute(_END_ANSWERED_OFFERS, {"offer_ids": answered, "now": now})
    if by_model := [c.question_id for c in kept if c.offer_id is None]:
        connection.execute(_EXPIRE_OFFERS_OF, {"question_ids": by_model, "now": now})
    if answers := [
        {**c.answer, "question_id": c.question_id, "late": False, "created_at": now} for c in kept if c.answer
    ]:
        connection.execute(_INSERT_ANSWER, answers)
    return claimed


def add_late_answers(session: Session, answers: Sequence[dict[str, Any]]) -> None:
    """Keep answers that are not delivered (the lease was not the volunteer's, or the question was answered), each
    ``{"question_id", "volunteer_id", "text", "seconds_to_answer"}``, in one transaction (in the order of their
    questions, as their rows lock them)."""
    if answers:
        now = utcnow()
        rows = sorted(({**a, "late": True, "created_at": now} for a in answers), key=lambda row: row["question_id"])
        write(session, lambda connection: connection.execute(_INSERT_ANSWER, rows), one_statement=len(rows) == 1)


@dataclass(frozen=True)
class EpisodeBrief:
    """What a volunteer is shown of an episode with its question: its ids, its task and its turns so far."""

    id: int
    public_id: str
    env: str
    task: str
    observation: str
    """What the agent was first told."""
    dialogue: list[dict[str, str]]
    """What the agent said and what it was told, turn by turn."""


def episode_briefs(session: Session, episode_ids: set[int]) -> dict[int, EpisodeBrief]:
    """The briefs of these episodes, in one query whatever their number."""
    if not episode_ids:
        return {}
    briefs: dict[int, EpisodeBrief] = {}
    for row in session.connection().execute(_SELECT_BRIEFS, {"episode_ids": list(episode_ids)}):
        if (brief := briefs.get(row.id)) is None:
            brief = briefs[row.id] = EpisodeBrief(row.id, row.public_id, row.env, row.task or "", row.observation, [])
        if row.text is not None:
            brief.dialogue.append({"text": row.text, "reply": row.reply})
    return briefs
