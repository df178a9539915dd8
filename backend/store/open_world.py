"""Every SQL statement about the open world: the holds by which one volunteer keeps an episode, and photos.

A hold starts when a volunteer answers an open episode's first item (what they see) and ends
with the episode, or when its holder has been gone past the grace time; the episode's next item
then goes to whoever answers it. A photo comes with the observation of one turn (index -1: the
first observation) and is written in the transaction that delivers that observation.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Any, cast

from sqlalchemy import Connection, CursorResult, Table, insert, select, update
from sqlalchemy.orm import Session, undefer

from askloop.backend.models import EpisodeHold, Photo, VolunteerConnection, utcnow


@dataclass(frozen=True)
class StoredPhoto:
    episode_id: int
    index: int
    media_type: str
    size: int
    data: bytes
    volunteer_id: int
    created_at: datetime


def add_photo(
    connection: Connection, *, episode_id: int, index: int, volunteer_id: int, media_type: str, data: bytes
) -> None:
    """Store a photo with a turn's observation, in the caller's transaction."""
    row = {
        "episode_id": episode_id,
        "index": index,
        "volunteer_id": volunteer_id,
        "media_type": media_type,
        "size": len(data),
        "data": data,
        "created_at": utcnow(),
    }
    connection.execute(insert(cast(Table, Photo.__table__)), [row])


def photos_of_turn(session: Session, episode_id: int, index: int) -> list[StoredPhoto]:
    """The photos sent with the observation of turn ``index`` (-1: the first observation), oldest first."""
    query = (
        select(Photo)
        .where(Photo.episode_id == episode_id, Photo.index == index)
        .options(undefer(Photo.data))
        .order_by(Photo.id)
    )
    return [
        StoredPhoto(p.episode_id, p.index, p.media_type, p.size, p.data, p.volunteer_id, p.created_at)
        for p in session.scalars(query)
    ]


def photo_indexes(session: Session, episode_id: int) -> list[int]:
    """The turns of an episode that have a photo (-1: the first observation), in order; the photos are not read."""
    query = select(Photo.index).where(Photo.episode_id == episode_id).distinct().order_by(Photo.index)
    return list(session.scalars(query))


# -- holds --------------------------------------------------------------------------------------


def take_hold(connection: Connection, episode_id: int, volunteer_id: int) -> None:
    """The volunteer holds the episode from now on, unless someone does (in the caller's transaction)."""
    held = select(EpisodeHold.id).where(EpisodeHold.episode_id == episode_id, EpisodeHold.ended.is_(None))
    if connection.scalar(held) is None:
        row = {"episode_id": episode_id, "volunteer_id": volunteer_id, "taken_at": utcnow()}
        connection.execute(insert(cast(Table, EpisodeHold.__table__)), [row])


@dataclass(frozen=True)
class HoldRow:
    episode_id: int
    volunteer_id: int
    left_at: datetime | None
    """When the holder's connection closed (the hold lapses a grace time later); None while they are connected."""


_SELECT_OPEN_HOLDS = select(EpisodeHold.episode_id, EpisodeHold.volunteer_id, EpisodeHold.left_at).where(
    EpisodeHold.ended.is_(None)
)
"""Read by every routing round: built once."""


def open_holds(session: Session) -> list[HoldRow]:
    """Every hold in force."""
    return [HoldRow(*row) for row in session.connection().execute(_SELECT_OPEN_HOLDS)]


def held_episode(session: Session, volunteer_id: int) -> int | None:
    """The episode this volunteer holds, if any."""
    query = select(EpisodeHold.episode_id).where(EpisodeHold.volunteer_id == volunteer_id, EpisodeHold.ended.is_(None))
    return session.scalar(query)


def end_hold(session: Session, episode_id: int, how: str) -> int | None:
    """End the episode's hold (``finished``, ``disconnected``); returns its holder, None if it was not held."""
    held = select(EpisodeHold).where(EpisodeHold.episode_id == episode_id, EpisodeHold.ended.is_(None))
    hold = session.scalars(held.execution_options(populate_existing=True)).first()
    if hold is None:
        return None
    ended = _update(session, EpisodeHold.id == hold.id, ended=how, ended_at=utcnow())
    session.commit()
    return hold.volunteer_id if ended else None


def end_lapsed_holds(session: Session, left_before: datetime) -> list[tuple[int, int]]:
    """End the holds whose holder left before ``left_before``; returns their (episode id, volunteer id)."""
    lapsed = session.execute(
        select(EpisodeHold.id, EpisodeHold.episode_id, EpisodeHold.volunteer_id).where(
            EpisodeHold.ended.is_(None), EpisodeHold.left_at <= left_before
        )
    ).all()
    ended = [
        (row.episode_id, row.volunteer_id)
        for row in lapsed
        if _update(session, EpisodeHold.id == row.id, ended="disconnected", ended_at=utcnow())
    ]
    session.commit()
    return ended


def leave_holds(session: Session, volunteer_id: int) -> None:
    """The holder's connection closed: the grace time starts."""
    _update(session, EpisodeHold.volunteer_id == volunteer_id, left_at=utcnow())
    session.commit()


def return_to_holds(session: Session, volunteer_id: int) -> None:
    """The holder is connected again (within the grace time)."""
    _update(session, EpisodeHold.volunteer_id == volunteer_id, left_at=None)
    session.commit()


def leave_unconnected_holds(session: Session) -> None:
    """At start: holders with no open connection (to any process) are gone since now."""
    connected = select(VolunteerConnection.volunteer_id).where(VolunteerConnection.disconnected_at.is_(None))
    _update(session, EpisodeHold.left_at.is_(None), EpisodeHold.volunteer_id.not_in(connected), left_at=utcnow())
    session.commit()


def _update(session: Session, *where: Any, **values: Any) -> bool:
    """Update open holds matching ``where``; True if one changed."""
    changed = session.execute(update(EpisodeHold).where(EpisodeHold.ended.is_(None), *where).values(**values))
    return cast(CursorResult[Any], changed).rowcount > 0
