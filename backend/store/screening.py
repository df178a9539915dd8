"""Every SQL statement about screening volunteers: an invitation's settings, each volunteer's standing, and the
practice and gold questions they were given."""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass

from sqlalchemy import func, or_, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from askloop.backend.models import Invitation, Volunteer, utcnow
from askloop.backend.models.screening import InvitationScreening, ScreeningItem, VolunteerScreening

UNOFFERABLE = (
    select(Volunteer.id)
    .join(InvitationScreening, InvitationScreening.invitation_id == Volunteer.invitation_id)
    .outerjoin(VolunteerScreening, VolunteerScreening.volunteer_id == Volunteer.id)
    .where(
        InvitationScreening.practice_questions > 0,
        or_(VolunteerScreening.practice.is_(None), VolunteerScreening.practice != "passed"),
    ),
    select(ScreeningItem.volunteer_id).where(ScreeningItem.ended.is_(None)),
)
"""The volunteers whom no real question may be offered now, as the parts of a ``union``: those whose practice round is
not passed, and those answering a screening question."""

SCORED = ("answered", "skipped")
"""How a screening question ends that scores it (a skip counts as wrong); ``withdrawn`` does not."""


@dataclass(frozen=True)
class Standing:
    """A screened volunteer: their invitation's settings, and where they stand."""

    volunteer_id: int
    invitation_id: int
    settings: InvitationScreening
    practice: str | None
    gold_draws: int
    paused: bool
    open_item: ScreeningItem | None


def add_settings(session: Session, settings: InvitationScreening) -> None:
    session.add(settings)
    session.commit()


def settings_of(session: Session, invitation_ids: list[int]) -> dict[int, InvitationScreening]:
    rows = session.scalars(select(InvitationScreening).where(InvitationScreening.invitation_id.in_(invitation_ids)))
    return {row.invitation_id: row for row in rows}


def standing(session: Session, volunteer_id: int) -> Standing | None:
    """The volunteer's standing, if their invitation screens its volunteers."""
    row = session.execute(
        select(Volunteer.paused, InvitationScreening)
        .join(InvitationScreening, InvitationScreening.invitation_id == Volunteer.invitation_id)
        .where(Volunteer.id == volunteer_id)
    ).one_or_none()
    if row is None:
        return None
    paused, settings = row.paused, row.InvitationScreening
    screened = session.get(VolunteerScreening, volunteer_id)
    open_item = session.scalars(
        select(ScreeningItem).where(ScreeningItem.volunteer_id == volunteer_id, ScreeningItem.ended.is_(None))
    ).one_or_none()
    return Standing(
        volunteer_id=volunteer_id,
        invitation_id=settings.invitation_id,
        settings=settings,
        practice=screened.practice if screened else None,
        gold_draws=screened.gold_draws if screened else 0,
        paused=paused,
        open_item=open_item,
    )


def items(session: Session, volunteer_id: int, stage: str) -> list[ScreeningItem]:
    """The volunteer's questions of this stage, in the order they were given."""
    return list(
        session.scalars(
            select(ScreeningItem)
            .where(ScreeningItem.volunteer_id == volunteer_id, ScreeningItem.stage == stage)
            .order_by(ScreeningItem.number)
        )
    )


def add_item(session: Session, item: ScreeningItem) -> ScreeningItem | None:
    """Give the volunteer this question, in the caller's transaction; None if they have one open already (given by
    another tab), and the rest of the transaction stands."""
    try:
        with session.begin_nested():
            session.add(item)
    except IntegrityError:
        return None
    return item


def end_item(session: Session, item_id: int, *, answer: str, correct: bool, ended: str) -> bool:
    """Store the volunteer's answer to their open screening question, in the caller's transaction; False if it was not
    open."""
    changed = session.execute(
        update(ScreeningItem)
        .where(ScreeningItem.id == item_id, ScreeningItem.ended.is_(None))
        .values(answer=answer, correct=correct, ended=ended, answered_at=utcnow())
    )
    return bool(changed.rowcount)  # type: ignore[attr-defined]


def withdraw_open_items(session: Session, volunteer_ids: list[int]) -> None:
    """End these volunteers' open screening questions unanswered: their part in the study is over (committed). A
    withdrawn question counts for nothing (``gold_figures``)."""
    session.execute(
        update(ScreeningItem)
        .where(ScreeningItem.volunteer_id.in_(volunteer_ids), ScreeningItem.ended.is_(None))
        .values(ended="withdrawn")
    )
    session.commit()


def _screening_row(session: Session, volunteer_id: int) -> VolunteerScreening:
    row = session.get(VolunteerScreening, volunteer_id, with_for_update=True)
    if row is None:
        row = VolunteerScreening(volunteer_id=volunteer_id, gold_draws=0)
        session.add(row)
    return row


def set_practice(session: Session, volunteer_id: int, result: str) -> None:
    """The volunteer's practice round ``passed`` or ``failed``, in the caller's transaction."""
    _screening_row(session, volunteer_id).practice = result
    session.flush()


def take_draw(session: Session, volunteer_id: int) -> int:
    """The number of the volunteer's next gold draw, counted as taken, in the caller's transaction."""
    row = _screening_row(session, volunteer_id)
    number = row.gold_draws
    row.gold_draws = number + 1
    session.flush()
    return number


def pause(session: Session, volunteer_id: int, reason: str) -> None:
    """Pause the volunteer, and say why, in the caller's transaction."""
    _screening_row(session, volunteer_id).pause_reason = reason
    session.execute(update(Volunteer).where(Volunteer.id == volunteer_id).values(paused=True))


def forget_pause_reason(session: Session, anonymous_id: str) -> None:
    """A researcher paused or resumed the volunteer: the automatic pause's reason no longer says why (committed)."""
    volunteer = select(Volunteer.id).where(Volunteer.anonymous_id == anonymous_id).scalar_subquery()
    session.execute(
        update(VolunteerScreening).where(VolunteerScreening.volunteer_id == volunteer).values(pause_reason=None)
    )
    session.commit()


@dataclass(frozen=True)
class GoldFigures:
    answered: int
    correct: int
    pause_reason: str | None


def gold_figures(session: Session, volunteer_ids: list[int]) -> dict[int, GoldFigures]:
    """Each of these volunteers' gold answers, right ones, and the reason they were paused automatically if they were."""
    counts: defaultdict[int, list[int]] = defaultdict(lambda: [0, 0])
    for volunteer_id, answered, correct in session.execute(
        select(
            ScreeningItem.volunteer_id,
            func.count(),
            func.count().filter(ScreeningItem.correct.is_(True)),
        )
        .where(
            ScreeningItem.volunteer_id.in_(volunteer_ids),
            ScreeningItem.stage == "gold",
            ScreeningItem.ended.in_(SCORED),
        )
        .group_by(ScreeningItem.volunteer_id)
    ):
        counts[volunteer_id] = [answered, correct]
    reasons: dict[int, str | None] = {
        volunteer_id: reason
        for volunteer_id, reason in session.execute(
            select(VolunteerScreening.volunteer_id, VolunteerScreening.pause_reason).where(
                VolunteerScreening.volunteer_id.in_(volunteer_ids)
            )
        )
    }
    return {v: GoldFigures(counts[v][0], counts[v][1], reasons.get(v)) for v in volunteer_ids}


def screened_out(session: Session, volunteer_ids: list[int]) -> set[int]:
    """Those of these volunteers who failed their practice round."""
    failed = select(VolunteerScreening.volunteer_id).where(
        VolunteerScreening.volunteer_id.in_(volunteer_ids), VolunteerScreening.practice == "failed"
    )
    return set(session.scalars(failed))


def screened_out_url(session: Session, invitation_id: int) -> str | None:
    """Where a volunteer screened out by this invitation is sent (its ``screened_out_url``), if anywhere."""
    url: str | None = session.scalar(select(Invitation.screened_out_url).where(Invitation.id == invitation_id))
    return url
