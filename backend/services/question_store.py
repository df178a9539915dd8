"""Every SQL statement about volunteers, their questions, offers (leases) and answers.

A question is an ``ask:`` turn of a volunteer-answered episode waiting for its answer; the turn
itself is stored (by ``store.append_turn``) when the answer arrives, in the same transaction as
the claim that marks the question answered, so an answer is delivered at most once.
"""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, cast

from sqlalchemy import Connection, CursorResult, Table, and_, bindparam, func, insert, select, update
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from askloop.backend.core import db
from askloop.backend.models import Answer, Episode, Offer, Question, Turn, Volunteer, VolunteerConnection, utcnow

OFFER_ENDS = ("answered", "skipped", "expired", "disconnected")


def _hash(secret: str) -> str:
    return hashlib.sha256(secret.encode()).hexdigest()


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


@dataclass(frozen=True)
class OfferRow:
    id: int
    question_id: int
    volunteer_id: int
    offered_at: datetime
    lease_until: datetime
    left_at: datetime | None
    ended: str | None = None

    def expires_at(self, grace: timedelta) -> datetime:
        """When the lease lapses: at its end, or ``grace`` after the holder's connection closed."""
        return self.lease_until if self.left_at is None else min(self.lease_until, self.left_at + grace)


# The columns of each row class, in its fields' order: the hot paths read rows, not ORM objects.
_QUESTION = (
    Question.id,
    Question.episode_id,
    Question.index,
    Question.text,
    Question.briefing,
    Question.status,
    Question.model_after,
    Question.result,
    Question.created_at,
)
_OFFER = (
    Offer.id,
    Offer.question_id,
    Offer.volunteer_id,
    Offer.offered_at,
    Offer.lease_until,
    Offer.left_at,
    Offer.ended,
)

# The statements of the hot paths, built once and run on the session's connection: building a
# statement and running it through the ORM costs several times what the database takes to answer.
_ANSWERED_COUNT = (
    select(func.count())
    .select_from(Answer)
    .where(Answer.volunteer_id == bindparam("volunteer_id"), Answer.late.is_(False))
)
_ADD_QUESTION = insert(Question).returning(Question.id)
_PENDING_QUESTION_ID = select(Question.id).where(
    Question.episode_id == bindparam("episode_id"), Question.status == "pending"
)
_READ_QUESTION = select(*_QUESTION).where(Question.id == bindparam("question_id"))
_PENDING_QUESTIONS = (
    select(*_QUESTION, *_OFFER)
    .outerjoin(Offer, and_(Offer.question_id == Question.id, Offer.ended.is_(None)))
    .where(Question.status == "pending")
    .order_by(Question.id)
)
_CLAIM_QUESTION = (
    update(Question)
    .where(Question.id == bindparam("claimed_id"), Question.status == "pending")
    .values(status="answered", result=bindparam("result"), answered_at=bindparam("now"))
)
_CLAIM_OFFER = (
    update(Offer)
    .where(Offer.id == bindparam("offer_id"), Offer.ended.is_(None))
    .values(ended="answered", ended_at=bindparam("now"))
)
_END_QUESTION_OFFERS = (
    update(Offer)
    .where(Offer.question_id == bindparam("claimed_id"), Offer.ended.is_(None))
    .values(ended="expired", ended_at=bindparam("now"))
)
_ADD_ANSWER = insert(cast(Table, Answer.__table__))
_DIALOGUES = (
    select(Episode.id, Episode.task, Turn.text, Turn.reply)
    .outerjoin(Turn, Turn.episode_id == Episode.id)
    .where(Episode.id.in_(bindparam("episode_ids", expanding=True)))
    .order_by(Episode.id, Turn.index)
)
_OFFER_UNLESS_TAKEN = {  # ON CONFLICT DO NOTHING: the rows the unique open offers refuse are skipped
    "postgresql": postgresql.insert(Offer).on_conflict_do_nothing().returning(*_OFFER),
    "sqlite": sqlite.insert(Offer).on_conflict_do_nothing().returning(*_OFFER),
}
_LATEST_OFFER = (
    select(*_OFFER)
    .where(Offer.volunteer_id == bindparam("volunteer_id"), Offer.question_id == bindparam("question_id"))
    .order_by(Offer.id.desc())
    .limit(1)
)


# -- volunteers ---------------------------------------------------------------------------------


def add_volunteer(session: Session, *, display_name: str | None, consent_version: str) -> tuple[Volunteer, str]:
    """Register a consenting volunteer; returns the row and the session secret their browser keeps."""
    secret = secrets.token_urlsafe(32)
    volunteer = Volunteer(
        anonymous_id="v-" + secrets.token_hex(8),
        session_hash=_hash(secret),
        display_name=display_name,
        consent_version=consent_version,
        consented_at=utcnow(),
    )
    session.add(volunteer)
    session.commit()
    return volunteer, secret


def volunteer_by_secret(session: Session, secret: str) -> Volunteer | None:
    return session.scalars(select(Volunteer).where(Volunteer.session_hash == _hash(secret))).one_or_none()


def answered_count(session: Session, volunteer_id: int) -> int:
    """Answers of this volunteer that were delivered."""
    return session.connection().execute(_ANSWERED_COUNT, {"volunteer_id": volunteer_id}).scalar_one()


def not_paused(session: Session, volunteer_ids: list[int]) -> list[int]:
    """Those of these volunteers whom questions may be offered to (a researcher has not paused them)."""
    paused = set(session.scalars(select(Volunteer.id).where(Volunteer.id.in_(volunteer_ids), Volunteer.paused)))
    return [v for v in volunteer_ids if v not in paused]


def open_connection(session: Session, volunteer_id: int) -> int:
    connection = VolunteerConnection(volunteer_id=volunteer_id, connected_at=utcnow())
    session.add(connection)
    session.commit()
    return connection.id


def close_connection_only(session: Session, connection_id: int) -> None:
    """Record the end of a connection that a newer one of the same session had replaced."""
    session.execute(
        update(VolunteerConnection).where(VolunteerConnection.id == connection_id).values(disconnected_at=utcnow())
    )
    session.commit()


def close_connection(session: Session, connection_id: int, volunteer_id: int) -> None:
    """Record the end of a connection; the holder's open lease then runs out after the grace period."""
    now = utcnow()
    session.execute(
        update(VolunteerConnection).where(VolunteerConnection.id == connection_id).values(disconnected_at=now)
    )
    session.execute(update(Offer).where(Offer.volunteer_id == volunteer_id, Offer.ended.is_(None)).values(left_at=now))
    session.commit()


# -- questions ----------------------------------------------------------------------------------


def add_question(
    session: Session, *, episode_id: int, index: int, text: str, briefing: str, model_after: datetime | None
) -> int:
    """Commit a pending question and return its id."""
    row = {
        "episode_id": episode_id,
        "index": index,
        "text": text,
        "briefing": briefing,
        "status": "pending",
        "model_after": model_after,
        "created_at": utcnow(),
    }
    return db.write(session, lambda connection: connection.execute(_ADD_QUESTION, row).scalar_one())


def pending_question_id(session: Session, episode_id: int) -> int | None:
    return session.connection().execute(_PENDING_QUESTION_ID, {"episode_id": episode_id}).scalar()


def read_question(session: Session, question_id: int) -> QuestionRow | None:
    row = session.connection().execute(_READ_QUESTION, {"question_id": question_id}).one_or_none()
    return None if row is None else QuestionRow(*row)


def pending_questions(session: Session) -> list[tuple[QuestionRow, OfferRow | None]]:
    """Every pending question, oldest first, with its open offer if someone holds it."""
    held = len(_QUESTION)
    return [
        (QuestionRow(*row[:held]), None if row[held] is None else OfferRow(*row[held:]))
        for row in session.connection().execute(_PENDING_QUESTIONS)
    ]


def claim(
    connection: Connection,
    question_id: int,
    result: dict[str, Any],
    *,
    offer_id: int | None,
    answer: dict[str, Any] | None,
) -> bool:
    """Mark the question answered with ``result`` (and the offer and answer with it) if it still waits; else False."""
    now = utcnow()
    if connection.execute(_CLAIM_QUESTION, {"claimed_id": question_id, "result": result, "now": now}).rowcount != 1:
        return False
    if offer_id is not None:  # the question's only open offer (they are unique)
        if connection.execute(_CLAIM_OFFER, {"offer_id": offer_id, "now": now}).rowcount != 1:
            return False
    else:  # the human model answered in time's place: a lease on it ends with the question
        connection.execute(_END_QUESTION_OFFERS, {"claimed_id": question_id, "now": now})
    if answer is not None:
        connection.execute(_ADD_ANSWER, [{**answer, "question_id": question_id, "late": False, "created_at": now}])
    return True


def add_late_answer(session: Session, *, question_id: int, volunteer_id: int, text: str, seconds: float) -> None:
    """Keep an answer that is not delivered (the lease was not the volunteer's, or the question was answered)."""
    session.add(
        Answer(question_id=question_id, volunteer_id=volunteer_id, text=text, seconds_to_answer=seconds, late=True)
    )
    session.commit()


def dialogues(session: Session, episode_ids: set[int]) -> dict[int, tuple[str, list[dict[str, str]]]]:
    """Each episode's task and its turns so far (what the agent said and what it was told)."""
    found: dict[int, tuple[str, list[dict[str, str]]]] = {}
    for episode_id, task, text, reply in session.connection().execute(_DIALOGUES, {"episode_ids": list(episode_ids)}):
        turns = found.setdefault(episode_id, (task, []))[1]
        if text is not None:
            turns.append({"text": text, "reply": reply})
    return found


# -- offers -------------------------------------------------------------------------------------


def offer_each(session: Session, choices: dict[int, int], *, lease: timedelta) -> list[OfferRow]:
    """Offer each question (a key) to its volunteer (its value) and commit, in one transaction; the offers made.

    A question someone holds, or a volunteer who holds one, is left out (another thread or process
    offered it first): the unique open offers decide, without failing the others.
    """
    now = utcnow()
    rows = [
        {"question_id": question_id, "volunteer_id": volunteer_id, "offered_at": now, "lease_until": now + lease}
        for question_id, volunteer_id in choices.items()
    ]

    def offer(connection: Connection) -> list[OfferRow]:
        statement = _OFFER_UNLESS_TAKEN[connection.dialect.name]
        return [OfferRow(*row) for row in connection.execute(statement, rows)]

    return db.write(session, offer) if rows else []


def busy_among(session: Session, volunteer_ids: list[int]) -> set[int]:
    """Those of these volunteers who hold an open offer."""
    query = select(Offer.volunteer_id).where(Offer.ended.is_(None), Offer.volunteer_id.in_(volunteer_ids))
    return set(session.scalars(query))


def open_offers(session: Session) -> list[OfferRow]:
    return [OfferRow(*row) for row in session.execute(select(*_OFFER).where(Offer.ended.is_(None)).order_by(Offer.id))]


def held_offer(session: Session, volunteer_id: int, question_id: int | None = None) -> OfferRow | None:
    """The volunteer's open offer (of this question, if given)."""
    query = select(*_OFFER).where(Offer.volunteer_id == volunteer_id, Offer.ended.is_(None))
    if question_id is not None:
        query = query.where(Offer.question_id == question_id)
    row = session.execute(query.order_by(Offer.id.desc())).first()
    return None if row is None else OfferRow(*row)


def was_offered(session: Session, volunteer_id: int, question_id: int) -> OfferRow | None:
    """The volunteer's latest offer of this question, open (``ended`` None: they hold it) or ended."""
    params = {"volunteer_id": volunteer_id, "question_id": question_id}
    row = session.connection().execute(_LATEST_OFFER, params).one_or_none()
    return None if row is None else OfferRow(*row)


def came_back(session: Session, offer_id: int) -> None:
    session.execute(update(Offer).where(Offer.id == offer_id).values(left_at=None))
    session.commit()


def end_offer(session: Session, offer_id: int, how: str) -> bool:
    """End an open offer (``skipped``, ``expired``, ``disconnected``); False if it had already ended."""
    assert how in OFFER_ENDS
    ended = cast(
        CursorResult[Any],
        session.execute(
            update(Offer).where(Offer.id == offer_id, Offer.ended.is_(None)).values(ended=how, ended_at=utcnow())
        ),
    )
    session.commit()
    return ended.rowcount == 1


def close_all_connections(session: Session) -> None:
    """At the start of the only server process: no volunteer is connected, whatever the rows say after a crash."""
    now = utcnow()
    session.execute(
        update(VolunteerConnection).where(VolunteerConnection.disconnected_at.is_(None)).values(disconnected_at=now)
    )
    session.commit()


def leave_unconnected(session: Session) -> None:
    """Mark the holders of open leases who have no open connection (to any process) as gone."""
    connected = select(VolunteerConnection.volunteer_id).where(VolunteerConnection.disconnected_at.is_(None))
    session.execute(
        update(Offer)
        .where(Offer.ended.is_(None), Offer.left_at.is_(None), Offer.volunteer_id.not_in(connected))
        .values(left_at=utcnow())
    )
    session.commit()


def previous_offers(
    session: Session, question_ids: list[int], volunteer_ids: list[int]
) -> dict[tuple[int, int], tuple[int, datetime | None]]:
    """For each (question, volunteer) offered before: how many times, and when it last ended."""
    query = (
        select(Offer.question_id, Offer.volunteer_id, func.count(), func.max(Offer.ended_at))
        .where(and_(Offer.question_id.in_(question_ids), Offer.volunteer_id.in_(volunteer_ids)))
        .group_by(Offer.question_id, Offer.volunteer_id)
    )
    return {(row[0], row[1]): (row[2], row[3]) for row in session.execute(query)}
