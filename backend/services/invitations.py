"""Invitations by which volunteers join: made by a researcher, each with an optional limit of uses; stored hashed."""

from __future__ import annotations

import hashlib
import secrets

from sqlalchemy import or_, select, update
from sqlalchemy.orm import Session

from askloop.backend.models import Invitation


def _hash(code: str) -> str:
    return hashlib.sha256(code.encode()).hexdigest()


def create(session: Session, max_uses: int | None = None) -> tuple[Invitation, str]:
    """A new invitation and its code (shown once: only its hash is stored)."""
    code = secrets.token_urlsafe(18)
    invitation = Invitation(code_hash=_hash(code), max_uses=max_uses, uses=0)
    session.add(invitation)
    session.commit()
    return invitation, code


def all_invitations(session: Session) -> list[Invitation]:
    return list(session.scalars(select(Invitation).order_by(Invitation.id)))


def use(session: Session, code: str) -> int | None:
    """Count one use of the invitation with this code, if it has a use left; its id, or None. Not committed."""
    return session.scalar(
        update(Invitation)
        .where(
            Invitation.code_hash == _hash(code),
            or_(Invitation.max_uses.is_(None), Invitation.uses < Invitation.max_uses),
        )
        .values(uses=Invitation.uses + 1)
        .returning(Invitation.id)
    )
