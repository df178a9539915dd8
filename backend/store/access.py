"""The SQL of access: evaluator keys and the review pages' sessions, each stored by its hash only."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import delete, select, update
from sqlalchemy.orm import Session

from askloop.backend.models import ApiKey, ReviewSession, utcnow


def add_review_session(session: Session, cookie_hash: str, expires_at: datetime) -> None:
    """Store a new review session, and remove those that have expired; commit."""
    session.execute(delete(ReviewSession).where(ReviewSession.expires_at < utcnow()))
    session.add(ReviewSession(cookie_hash=cookie_hash, expires_at=expires_at))
    session.commit()


def review_session_is_live(session: Session, cookie_hash: str) -> bool:
    found = select(ReviewSession.id).where(ReviewSession.cookie_hash == cookie_hash)
    return session.scalar(found.where(ReviewSession.expires_at > utcnow())) is not None


def remove_review_session(session: Session, cookie_hash: str) -> None:
    session.execute(delete(ReviewSession).where(ReviewSession.cookie_hash == cookie_hash))
    session.commit()


def add_key(session: Session, name: str, key_hash: str, quotas: dict[str, int] | None = None) -> ApiKey:
    row = ApiKey(name=name, key_hash=key_hash, quotas=quotas)
    session.add(row)
    session.commit()
    return row


def keys(session: Session) -> list[ApiKey]:
    return list(session.scalars(select(ApiKey).order_by(ApiKey.id)))


def revoke_key(session: Session, key_id: int) -> ApiKey | None:
    """Revoke a key (once: a second call keeps the first time); None if there is no such key."""
    session.execute(update(ApiKey).where(ApiKey.id == key_id, ApiKey.revoked_at.is_(None)).values(revoked_at=utcnow()))
    session.commit()
    return session.get(ApiKey, key_id, populate_existing=True)


def key_by_hash(session: Session, key_hash: str) -> tuple[int, datetime | None] | None:
    """The key's id and when it was revoked (None: it stands), or None if no key has that hash."""
    row = session.execute(select(ApiKey.id, ApiKey.revoked_at).where(ApiKey.key_hash == key_hash)).one_or_none()
    return None if row is None else (row.id, row.revoked_at)


def key_stands(session: Session, key_id: int) -> bool:
    """Whether the key exists and is not revoked."""
    standing = select(ApiKey.id).where(ApiKey.id == key_id, ApiKey.revoked_at.is_(None))
    return session.scalar(standing) is not None
