"""Invitations by which volunteers join a study: made by a researcher with the study's runs, a limit of uses, an expiry,
a quota of questions per volunteer and the links they finish by; stored hashed; revoked by the researcher.

A volunteer who joined with an invitation that restricts them (names runs, has a quota, an expiry, or was revoked) has
a standing in its study (``store.invitations.standings``): the question desk offers them only their study's runs' questions, and nothing
once it is over for them (``over``: their quota answered, or the study ended), when their page shows the Finish link.
"""

from __future__ import annotations

import hashlib
import secrets
from dataclasses import dataclass
from datetime import datetime

from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from askloop.backend.models import Invitation, utcnow
from askloop.backend.schemas.access import InvitationCreate
from askloop.backend.store import invitations as invitation_store
from askloop.sim.errors import AskloopError


class UnknownRunsError(AskloopError, ValueError):
    status = 422

    def __init__(self, run_ids: list[str]) -> None:
        super().__init__(f"runs: there is no run {', '.join(map(repr, run_ids))}")


class PastExpiryError(AskloopError, ValueError):
    status = 422

    def __init__(self) -> None:
        super().__init__("expires_at is in the past: nobody could join with the invitation")


@dataclass(frozen=True)
class StudyInvitation:
    """An invitation as researchers see it: its settings, its study's runs, and whether it still admits anyone."""

    id: int
    runs: list[str]
    max_uses: int | None
    uses: int
    expires_at: datetime | None
    questions_per_volunteer: int | None
    completion_url: str | None
    screened_out_url: str | None
    created_at: datetime
    revoked_at: datetime | None

    @property
    def revoked(self) -> bool:
        return self.revoked_at is not None

    @property
    def expired(self) -> bool:
        return self.expires_at is not None and self.expires_at <= utcnow()


SCREENING_FIELDS = {"practice", "gold_rate", "pause_below"}
"""The request's fields that ``services.screening.configure`` stores, in a table of their own."""


def _hash(code: str) -> str:
    return hashlib.sha256(code.encode()).hexdigest()


def _seen(invitation: Invitation, runs: list[str]) -> StudyInvitation:
    fields = {name: getattr(invitation, name) for name in StudyInvitation.__dataclass_fields__ if name != "runs"}
    return StudyInvitation(runs=runs, **fields)


def create(
    session: Session, request: InvitationCreate | None = None, *, code: str | None = None
) -> tuple[StudyInvitation, str]:
    """A new invitation (by default one for any question, without limits) and its code (``code``, else a random one;
    shown once: only its hash is stored); ``UnknownRunsError`` if a run does not exist, ``PastExpiryError`` if it would
    have expired already."""
    request = request or InvitationCreate()
    if unknown := invitation_store.unknown_runs(session, request.runs):
        raise UnknownRunsError(unknown)
    if request.expires_at is not None and request.expires_at <= utcnow():
        raise PastExpiryError()
    code = code or secrets.token_urlsafe(18)
    settings = request.model_dump(exclude={"runs", *SCREENING_FIELDS})
    invitation = invitation_store.add_invitation(session, _hash(code), settings, request.runs)
    return _seen(invitation, sorted(set(request.runs))), code


def for_local_trials(session: Session, code: str) -> bool:
    """The invitation for trying the volunteer's page on loopback, by its ``code`` (the same on every start): made on
    the first start, reused after. False if a researcher has revoked it."""
    invitation = invitation_store.by_hash(session, _hash(code))
    if invitation is None:
        try:
            create(session, code=code)
            return True
        except IntegrityError:  # another server process made it meanwhile
            session.rollback()
            invitation = invitation_store.by_hash(session, _hash(code))
    return invitation is not None and invitation.revoked_at is None


def all_invitations(session: Session) -> list[StudyInvitation]:
    invitations = invitation_store.all_invitations(session)
    runs = invitation_store.runs_of(session, [invitation.id for invitation in invitations])
    return [_seen(invitation, runs[invitation.id]) for invitation in invitations]


def revoke(session: Session, invitation_id: int) -> tuple[StudyInvitation | None, list[tuple[int, int]]]:
    """Revoke an invitation: nobody joins with it again, and the offers its volunteers held end (each
    ``(volunteer id, question id)``, returned: the desk withdraws them, and they go to others). None if there is none."""
    invitation, ended = invitation_store.revoke(session, invitation_id)
    if invitation is None:
        return None, []
    return _seen(invitation, invitation_store.runs_of(session, [invitation_id])[invitation_id]), ended


def use(session: Session, code: str) -> int | None:
    """Count one use of the invitation with this code, if it admits one more; its id, or None. Not committed."""
    return invitation_store.use(session, _hash(code))


def refusal(session: Session, code: str) -> str:
    """Why the invitation with this code admits nobody (more)."""
    invitation = invitation_store.by_hash(session, _hash(code))
    if invitation is None:
        return "this invitation link is not valid"
    if invitation.revoked_at is not None:
        return "this invitation has been withdrawn by the study's researcher"
    if invitation.expires_at is not None and invitation.expires_at <= utcnow():
        return "this invitation has expired"
    if invitation_store.study_over(session, invitation.id):
        return "this study has ended"
    return "this invitation has been used up"
