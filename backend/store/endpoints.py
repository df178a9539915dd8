"""The SQL of the model endpoints a researcher registered."""

from __future__ import annotations

from sqlalchemy import delete, select
from sqlalchemy.orm import Session

from askloop.backend.models import ModelEndpoint


def add(session: Session, row: ModelEndpoint) -> ModelEndpoint:
    """Store a new endpoint, committed (``IntegrityError`` if its name is taken)."""
    session.add(row)
    session.commit()
    return row


def all_endpoints(session: Session) -> list[ModelEndpoint]:
    return list(session.scalars(select(ModelEndpoint).order_by(ModelEndpoint.name)))


def by_name(session: Session, name: str) -> ModelEndpoint | None:
    return session.scalars(select(ModelEndpoint).where(ModelEndpoint.name == name)).one_or_none()


def remove(session: Session, name: str) -> ModelEndpoint | None:
    """Remove the endpoint, committed; it, or None if there was none of that name."""
    row = by_name(session, name)
    if row is not None:
        session.execute(delete(ModelEndpoint).where(ModelEndpoint.id == row.id))
        session.commit()
    return row
