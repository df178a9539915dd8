"""Every SQL statement about invitations: adding one, listing them, and counting a use of one by its code's hash."""

from __future__ import annotations

from sqlalchemy import or_, select, update
from sqlalchemy.orm import Session

from askloop.backend.models import Invitation


def add_invitation(session: Session, code_hash: str, max_uses: int | None) -> Invitation:
    """A new invitation, unused, committed."""
    invitation = Invitation(code_hash=code_hash, max_uses=max_uses, uses=0)
    session.add(invitation)
    session.commit()
    return invitation


def all_invitations(session: Session) -> list[Invitation]:
    return list(session.scalars(select(Invitation).order_by(Invitation.id)))


def use(session: Session, code_hash: str) -> int | None:
    """Count one use of the invitation whose code has this hash, if it has a use left; its id, or None. Not committed."""
    return session.scalar(
        update(Invitation)
        .where(
            Invitation.code_hash == code_hash,
            or_(Invitation.max_uses.is_(None), Invitation.uses < Invitation.max_uses),
        )
        .values(uses=Invitation.uses + 1)
        .returning(Invitation.id)
    )
