"""Volunteers joining, and who a socket's or an upload's session is; the SQL is in ``store.volunteers``."""

from __future__ import annotations

from sqlalchemy.orm import Session

from askloop.backend.models import Volunteer
from askloop.backend.store import offers as offer_store
from askloop.backend.store import study as study_store
from askloop.backend.store import volunteers as volunteer_store


def join(
    session: Session,
    *,
    display_name: str | None,
    consent_version: str,
    invitation_id: int | None = None,
    external_ids: dict[str, str] | None = None,
) -> tuple[Volunteer, str]:
    """Register a consenting volunteer with a participant pool's ids of them, if any (and commit the session's work);
    returns the row and the session secret their browser keeps."""
    return volunteer_store.add_volunteer(
        session,
        display_name=display_name,
        consent_version=consent_version,
        invitation_id=invitation_id,
        external_ids=external_ids,
    )


def by_secret(session: Session, secret: str) -> Volunteer | None:
    """The volunteer whose browser keeps this session secret, if any."""
    return volunteer_store.volunteer_by_secret(session, secret)


def held_offer_episode(session: Session, offer_id: int) -> int | None:
    """The episode of this offer's question while the offer is held (its volunteer's scoped view); else None."""
    return offer_store.held_offer_episode(session, offer_id)


def waiting_screen(session: Session, volunteer_id: int) -> tuple[int, float | None]:
    """How many questions of the volunteer's study wait now, and how long an answer to them took on average."""
    return study_store.waiting_and_average(session, volunteer_id)
