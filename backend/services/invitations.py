"""Invitations by which volunteers join: made by a researcher, each with an optional limit of uses; stored hashed."""

from __future__ import annotations

import hashlib
import secrets

from sqlalchemy.orm import Session

from askloop.backend.models import Invitation
from askloop.backend.store import invitations as invitation_store


def _hash(code: str) -> str:
    return hashlib.sha256(code.encode()).hexdigest()


def create(session: Session, max_uses: int | None = None) -> tuple[Invitation, str]:
    """A new invitation and its code (shown once: only its hash is stored)."""
    code = secrets.token_urlsafe(18)
    return invitation_store.add_invitation(session, _hash(code), max_uses), code


def all_invitations(session: Session) -> list[Invitation]:
    return invitation_store.all_invitations(session)


def use(session: Session, code: str) -> int | None:
    """Count one use of the invitation with this code, if it has a use left; its id, or None. Not committed."""
    return invitation_store.use(session, _hash(code))
