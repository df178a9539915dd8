"""Every SQL statement about offers: a pending question offered to a volunteer, held under a lease until it ends."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any, cast

from sqlalchemy import (
    Connection,
    CursorResult,
    Table,
    and_,
    case,
    func,
    literal,
    literal_column,
    select,
    type_coerce,
    update,
)
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from askloop.backend.core.db import write
from askloop.backend.models import Offer, Question, utcnow

OFFER_ENDS = ("answered", "skipped", "expired", "disconnected", "withdrawn")
"""How an offer ends; ``withdrawn``: its question was (its run cancelled), which counts for nothing against its holder."""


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
IS_PENDING = QUESTIONS.c.status == literal_column("'pending'")
"""A question waits for its answer: the constant inline, as in the partial indexes' predicate (``ix_questions_pending``),
which a bound parameter cannot use (on SQLite, nor in a prepared statement's generic plan on PostgreSQL)."""
OFFER_COLUMNS = [OFFERS.c[name] for name in OfferRow.__dataclass_fields__]
"""Hot reads select these columns (Core: no ORM objects to build) into the rows above."""
DIALECT_INSERTS: dict[str, Callable[[Table], postgresql.Insert | sqlite.Insert]] = {
    "postgresql": postgresql.insert,
    "sqlite": sqlite.insert,
}
_SELECT_OPEN_OFFERS = select(*OFFER_COLUMNS).where(OFFERS.c.ended.is_(None)).order_by(OFFERS.c.id.desc())
_SELECT_WITHDRAWN_OFFERS = (
    select(*OFFER_COLUMNS)
    .join_from(OFFERS, QUESTIONS, QUESTIONS.c.id == OFFERS.c.question_id)
    .where(
        OFFERS.c.ended.is_(None),
        QUESTIONS.c.status == "withdrawn",
    )
)


def add_offers(session: Session, offers: Sequence[tuple[int, int, timedelta]]) -> list[OfferRow]:
    """Commit offers, each ``(question id, volunteer id, lease)``, in one statement, of the questions still pending
    that nobody else is offering or holds (the others are left out, and returned as not made); all or none of those
    (an ``IntegrityError`` when a volunteer has an open offer already). Outside a transaction it is one round trip."""
    now = utcnow()
    planned = {question_id: (volunteer_id, now + lease) for question_id, volunteer_id, lease in offers}

    def store_offers(connection: Connection) -> list[OfferRow]:
        made = connection.execute(_insert_offers(connection.dialect.name, planned, now))
        return [OfferRow(i, q, planned[q][0], now, planned[q][1], None) for i, q in sorted(made)]

    return write(session, store_offers, one_statement=True)


def _insert_offers(dialect: str, planned: dict[int, tuple[int, datetime]], now: datetime) -> Any:
    """The offers of ``planned`` (question id: volunteer id, lease end), of those questions still pending. Their rows
    are locked in the order of their ids, skipping those another transaction holds (another desk offering them, or an
    answer's claim: it waits for this one): a question another transaction holds is not ours to offer. One offered
    meanwhile (``uq_offer_open_question``) is left out."""
    question_id = QUESTIONS.c.id
    pending = (
        select(
            question_id,
            case({q: v for q, (v, _) in planned.items()}, value=question_id),
            literal(now, OFFERS.c.offered_at.type),
            type_coerce(case({q: u for q, (_, u) in planned.items()}, value=question_id), OFFERS.c.lease_until.type),
        )
        .where(question_id.in_(list(planned)), IS_PENDING)
        .order_by(question_id)
        .with_for_update(key_share=True, skip_locked=True)
    )
    columns = ["question_id", "volunteer_id", "offered_at", "lease_until"]
    return (
        DIALECT_INSERTS[dialect](OFFERS)
        .from_select(columns, pending)
        .on_conflict_do_nothing(index_elements=[OFFERS.c.question_id], index_where=OFFERS.c.ended.is_(None))
        .returning(OFFERS.c.id, OFFERS.c.question_id)
    )


def open_offers(session: Session) -> list[OfferRow]:
    return [OfferRow(**row) for row in session.connection().execute(_SELECT_OPEN_OFFERS).mappings()]


def withdrawn_offers(session: Session) -> list[OfferRow]:
    """The open offers of questions withdrawn (their run cancelled): few, and read through the open offers' index,
    where a filter by the volunteers connected to a desk would send a parameter for each of them every round."""
    return [OfferRow(**row) for row in session.connection().execute(_SELECT_WITHDRAWN_OFFERS).mappings()]


def held_offer(session: Session, volunteer_id: int, question_id: int | None = None) -> OfferRow | None:
    """The volunteer's open offer (of this question, if given)."""
    where = [OFFERS.c.volunteer_id == volunteer_id, OFFERS.c.ended.is_(None)]
    if question_id is not None:
        where.append(OFFERS.c.question_id == question_id)
    row = session.execute(select(*OFFER_COLUMNS).where(*where).order_by(OFFERS.c.id.desc()).limit(1)).mappings().first()
    return None if row is None else OfferRow(**row)


def came_back(session: Session, offer_id: int) -> None:
    session.execute(update(Offer).where(Offer.id == offer_id).values(left_at=None))
    session.commit()


def end_offer(session: Session, offer_id: int, how: str) -> bool:
    """End an open offer (``skipped``, ``expired``, ``disconnected``, ``withdrawn``); False if it had already ended."""
    assert how in OFFER_ENDS
    ended = cast(
        CursorResult[Any],
        session.execute(
            update(Offer).where(Offer.id == offer_id, Offer.ended.is_(None)).values(ended=how, ended_at=utcnow())
        ),
    )
    session.commit()
    return ended.rowcount == 1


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
