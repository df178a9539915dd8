"""Every SQL statement about volunteers, their questions, offers (leases) and answers.

A question is an ``ask:`` turn of a volunteer-answered episode waiting for its answer; the turn
itself is stored (by ``store.append_turn``) when the answer arrives, in the same transaction as
the claim that marks the question answered, so an answer is delivered at most once.
"""

from __future__ import annotations

import hashlib
import secrets
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, cast

from sqlalchemy import Connection, CursorResult, Table, and_, func, insert, select, update
from sqlalchemy.orm import Session

from askloop.backend.core.db import write
from askloop.backend.models import Answer, Episode, Offer, Question, Turn, Volunteer, VolunteerConnection, utcnow
from askloop.backend.services import store
from askloop.backend.services.store import CallLike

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
    kind: str = "question"
    """``question``, or in the open world ``look`` or ``action``."""
    sticky: bool = False
    """Goes to the volunteer holding its episode (the open world)."""
    offered_before: bool = False
    """It was offered to someone before (read only by ``pending_questions``)."""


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


QUESTIONS = cast(Table, Question.__table__)
OFFERS = cast(Table, Offer.__table__)
QUESTION_COLUMNS = [QUESTIONS.c[name] for name in QuestionRow.__dataclass_fields__ if name != "offered_before"]
OFFER_COLUMNS = [OFFERS.c[name] for name in OfferRow.__dataclass_fields__]
"""Hot reads select these columns (Core: no ORM objects to build) into the rows above."""


# -- volunteers ---------------------------------------------------------------------------------


def add_volunteer(
    session: Session, *, display_name: str | None, consent_version: str, invitation_id: int | None = None
) -> tuple[Volunteer, str]:
    """Register a consenting volunteer (and commit the session's work); returns the row and the session secret their
    browser keeps."""
    secret = secrets.token_urlsafe(32)
    volunteer = Volunteer(
        anonymous_id="v-" + secrets.token_hex(8),
        session_hash=_hash(secret),
        display_name=display_name,
        consent_version=consent_version,
        invitation_id=invitation_id,
        consented_at=utcnow(),
    )
    session.add(volunteer)
    session.commit()
    return volunteer, secret


def volunteer_by_secret(session: Session, secret: str) -> Volunteer | None:
    return session.scalars(select(Volunteer).where(Volunteer.session_hash == _hash(secret))).one_or_none()


def answered_count(session: Session, volunteer_id: int) -> int:
    """Answers of this volunteer that were delivered."""
    query = select(func.count()).select_from(Answer).where(Answer.volunteer_id == volunteer_id, Answer.late.is_(False))
    return session.scalar(query) or 0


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
    session: Session,
    *,
    episode_id: int,
    index: int,
    text: str,
    briefing: str,
    model_after: datetime | None,
    kind: str = "question",
    sticky: bool = False,
    llm_calls: Sequence[CallLike | Mapping[str, Any]] = (),
) -> int:
    """Commit a pending question (or an open world's look or action), with the agent's model calls behind it, and
    return its id."""
    row = {
        "episode_id": episode_id,
        "index": index,
        "text": text,
        "briefing": briefing,
        "status": "pending",
        "model_after": model_after,
        "created_at": utcnow(),
        "kind": kind,
        "sticky": sticky,
    }

    def store_question(connection: Connection) -> int:
        store.record_llm_calls(connection, episode_id, index, llm_calls)
        return connection.execute(
            insert(cast(Table, Question.__table__)).values(row).returning(Question.id)
        ).scalar_one()

    return write(session, store_question)


def question_owner(session: Session, question_id: int) -> tuple[bool, int | None]:
    """Whether the question exists, and the evaluator key that owns its episode."""
    row = session.execute(
        select(Episode.owner_key_id).join(Question, Question.episode_id == Episode.id).where(Question.id == question_id)
    ).one_or_none()
    return row is not None, None if row is None else row.owner_key_id


def pending_question_id(session: Session, episode_id: int) -> int | None:
    query = select(Question.id).where(Question.episode_id == episode_id, Question.status == "pending")
    return session.scalar(query)


def read_question(session: Session, question_id: int) -> QuestionRow | None:
    row = session.execute(select(*QUESTION_COLUMNS).where(QUESTIONS.c.id == question_id)).mappings().one_or_none()
    return None if row is None else QuestionRow(**row)


def pending_questions(session: Session) -> list[QuestionRow]:
    """Every question waiting for its answer, oldest first, and whether it was offered before."""
    offered_before = select(OFFERS.c.id).where(OFFERS.c.question_id == QUESTIONS.c.id).exists()
    query = select(*QUESTION_COLUMNS, offered_before.label("offered_before")).where(QUESTIONS.c.status == "pending")
    return [QuestionRow(**row) for row in session.execute(query.order_by(QUESTIONS.c.id)).mappings()]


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
    claimed = connection.execute(
        update(Question)
        .where(Question.id == question_id, Question.status == "pending")
        .values(status="answered", result=result, answered_at=now)
    )
    if claimed.rowcount != 1:
        return False
    if offer_id is not None:
        taken = connection.execute(
            update(Offer).where(Offer.id == offer_id, Offer.ended.is_(None)).values(ended="answered", ended_at=now)
        )
        if taken.rowcount != 1:
            return False
    else:  # the human model answered in time's place: a lease on it ends with the question
        connection.execute(
            update(Offer)
            .where(Offer.question_id == question_id, Offer.ended.is_(None))
            .values(ended="expired", ended_at=now)
        )
    if answer is not None:
        connection.execute(
            insert(cast(Table, Answer.__table__)),
            [{**answer, "question_id": question_id, "late": False, "created_at": now}],
        )
    return True


def add_late_answer(session: Session, *, question_id: int, volunteer_id: int, text: str, seconds: float) -> None:
    """Keep an answer that is not delivered (the lease was not the volunteer's, or the question was answered)."""
    session.add(
        Answer(question_id=question_id, volunteer_id=volunteer_id, text=text, seconds_to_answer=seconds, late=True)
    )
    session.commit()


@dataclass(frozen=True)
class EpisodeBrief:
    """What a volunteer is shown of an episode with its question: its ids, its task and its turns so far."""

    id: int
    public_id: str
    env: str
    task: str
    dialogue: list[dict[str, str]]
    """What the agent said and what it was told, turn by turn."""


def episode_briefs(session: Session, episode_ids: set[int]) -> dict[int, EpisodeBrief]:
    """The briefs of these episodes, in two queries whatever their number."""
    if not episode_ids:
        return {}
    turns: dict[int, list[dict[str, str]]] = {episode_id: [] for episode_id in episode_ids}
    query = select(Turn.episode_id, Turn.text, Turn.reply).where(Turn.episode_id.in_(episode_ids))
    for turn in session.execute(query.order_by(Turn.episode_id, Turn.index)):
        turns[turn.episode_id].append({"text": turn.text, "reply": turn.reply})
    episodes = select(Episode.id, Episode.public_id, Episode.env, Episode.task).where(Episode.id.in_(episode_ids))
    return {e.id: EpisodeBrief(e.id, e.public_id, e.env, e.task or "", turns[e.id]) for e in session.execute(episodes)}


# -- offers -------------------------------------------------------------------------------------


def add_offers(session: Session, offers: Sequence[tuple[int, int, timedelta]]) -> list[OfferRow]:
    """Commit offers, each ``(question id, volunteer id, lease)``, in one transaction, of the questions still pending
    (the others are left out); all or none of those (an ``IntegrityError`` when a question or a volunteer has an open
    offer already)."""
    now = utcnow()

    def store_offers(connection: Connection) -> list[OfferRow]:
        asked = [question_id for question_id, _, _ in offers]
        still = select(Question.id).where(Question.id.in_(asked), Question.status == "pending")
        pending = set(connection.scalars(still.with_for_update()))  # an answer's claim waits for this transaction
        kept = [(q, v, now + lease) for q, v, lease in offers if q in pending]
        if not kept:
            return []
        rows = [{"question_id": q, "volunteer_id": v, "offered_at": now, "lease_until": until} for q, v, until in kept]
        returning = insert(cast(Table, Offer.__table__)).returning(Offer.id, sort_by_parameter_order=True)
        ids = connection.scalars(returning, rows)
        return [OfferRow(i, q, v, now, until, None) for i, (q, v, until) in zip(ids, kept, strict=True)]

    return write(session, store_offers)


def _offers(session: Session, *where: Any) -> list[OfferRow]:
    """The offers matching ``where``, newest first."""
    query = select(*OFFER_COLUMNS).where(*where).order_by(OFFERS.c.id.desc())
    return [OfferRow(**row) for row in session.execute(query).mappings()]


def open_offers(session: Session) -> list[OfferRow]:
    return _offers(session, OFFERS.c.ended.is_(None))


def held_offer(session: Session, volunteer_id: int, question_id: int | None = None) -> OfferRow | None:
    """The volunteer's open offer (of this question, if given)."""
    where = [OFFERS.c.volunteer_id == volunteer_id, OFFERS.c.ended.is_(None)]
    if question_id is not None:
        where.append(OFFERS.c.question_id == question_id)
    return next(iter(_offers(session, *where)), None)


def was_offered(session: Session, volunteer_id: int, question_id: int) -> OfferRow | None:
    """The volunteer's latest offer of this question, open (``ended`` None: they hold it, since a question has one open
    offer at a time) or ended."""
    return next(
        iter(_offers(session, OFFERS.c.volunteer_id == volunteer_id, OFFERS.c.question_id == question_id)), None
    )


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
    """For each of these questions and each of these volunteers it was offered to before: how many times, and when it
    last ended; keyed by (question id, volunteer id)."""
    if not question_ids or not volunteer_ids:
        return {}
    query = (
        select(Offer.question_id, Offer.volunteer_id, func.count(), func.max(Offer.ended_at))
        .where(and_(Offer.question_id.in_(question_ids), Offer.volunteer_id.in_(volunteer_ids)))
        .group_by(Offer.question_id, Offer.volunteer_id)
    )
    return {(row[0], row[1]): (row[2], row[3]) for row in session.execute(query)}


def held_offer_episode(session: Session, offer_id: int) -> int | None:
    """The episode of this offer's question while the offer is held (its volunteer's scoped view); else None."""
    query = (
        select(Question.episode_id)
        .join(Offer, Offer.question_id == Question.id)
        .where(Offer.id == offer_id, Offer.ended.is_(None), Question.status == "pending")
    )
    return session.scalar(query)
