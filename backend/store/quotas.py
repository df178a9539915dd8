"""The SQL of evaluator keys' quotas: what a key holds now (live episodes, runs and their queued items), what it
created lately, the quotas the researcher set for it, and the hold on the key that makes a check and the insert it
guards one step (``hold_key``)."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from askloop.backend.models import ApiKey, Episode, Run, RunItem, Turn

ENDED_RUNS = ("done", "failed", "cancelled")


def key_quotas(session: Session, key_id: int) -> dict[str, int]:
    """The quotas the researcher set for the key (none: an empty dict)."""
    return dict(session.scalar(select(ApiKey.quotas).where(ApiKey.id == key_id)) or {})


def set_key_quotas(session: Session, key_id: int, quotas: dict[str, int]) -> ApiKey | None:
    """Store the key's own quotas, committed; None if there is no such key."""
    row = session.get(ApiKey, key_id)
    if row is not None:
        row.quotas = quotas
        session.commit()
    return row


def hold_key(session: Session, key_id: int) -> None:
    """Hold the key until the session's transaction ends, so that another request's quota check for it waits until
    this one's insert is committed (or undone), and then counts it. PostgreSQL locks the key's row; SQLite has one
    writer at a time, so the transaction takes the write lock now (BEGIN IMMEDIATE) unless it is writing already.
    """
    connection = session.connection()
    if connection.dialect.name != "sqlite":
        session.execute(select(ApiKey.id).where(ApiKey.id == key_id).with_for_update())
    elif not connection.connection.driver_connection.in_transaction:  # type: ignore[union-attr]
        connection.exec_driver_sql("BEGIN IMMEDIATE")


def live_episodes(session: Session, key_id: int, since: datetime) -> list[tuple[str, datetime]]:
    """The key's own running episodes (not a run's) last moved on (created, or a turn taken) after ``since``: the
    world of each, and when it last moved on."""
    last_turn = select(func.max(Turn.created_at)).where(Turn.episode_id == Episode.id).scalar_subquery()
    last_moved = func.coalesce(last_turn, Episode.created_at)
    found = select(Episode.env, last_moved).where(
        Episode.owner_key_id == key_id, Episode.status == "running", Episode.run_id.is_(None), last_moved > since
    )
    return [(env, moved) for env, moved in session.execute(found)]


def episodes_created(session: Session, key_id: int, since: datetime) -> list[datetime]:
    """When each of the key's own episodes created after ``since`` was created, oldest first."""
    found = select(Episode.created_at).where(
        Episode.owner_key_id == key_id, Episode.run_id.is_(None), Episode.created_at > since
    )
    return list(session.scalars(found.order_by(Episode.created_at)))


def runs_not_ended(session: Session, key_id: int) -> int:
    return (
        session.scalar(
            select(func.count()).select_from(Run).where(Run.owner_key_id == key_id, Run.status.not_in(ENDED_RUNS))
        )
        or 0
    )


def queued_run_items(session: Session, key_id: int) -> int:
    queued = select(func.count()).select_from(RunItem).join(Run, Run.id == RunItem.run_id)
    return session.scalar(queued.where(Run.owner_key_id == key_id, RunItem.status == "queued")) or 0
