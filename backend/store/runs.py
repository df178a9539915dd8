"""Every SQL statement about evaluation runs and their items.

An item (one room under one agent seed) is played by one worker at a time: a worker claims items
with ``SELECT ... FOR UPDATE SKIP LOCKED`` (PostgreSQL; SQLite has no row locks and one process
plays its runs) and holds each under a lease that its heartbeat renews. An item whose lease has
lapsed (its worker died) is claimed again; an item is finished only by the worker holding it, or by the last turn
of its episode (``end_items_of_episodes``, in that turn's transaction, whoever stores it: a volunteer's answer too).

A run with people (``with_people``) has at most ``max_active`` items claimed at once (by default as many as volunteers
are connected, ``available_volunteers``); a paused run has none claimed anew.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from datetime import timedelta
from typing import Any

from sqlalchemy import Connection, Select, and_, case, exists, func, insert, or_, select, update
from sqlalchemy.orm import Session

from askloop.backend.models import (
    Episode,
    InvitationRun,
    Question,
    Run,
    RunItem,
    Turn,
    Volunteer,
    VolunteerConnection,
    utcnow,
)
from askloop.backend.schemas.runs import PEOPLE_ANSWER
from askloop.backend.store.idempotency import Reply, add_reply

ITEM_STATUSES = ("queued", "claimed", "done", "failed", "cancelled")
PLAYING = ("queued", "running")
"""A run whose items are claimed."""
OPEN_RUN = (*PLAYING, "paused")


@dataclass(frozen=True)
class ClaimedItem:
    """An item a worker holds: which room and seed to play, and the episode an earlier attempt left (if any)."""

    id: int
    run_id: str
    room: int
    seed: int
    attempts: int
    episode_id: int | None


def add_run(
    session: Session, run: Run, items: list[tuple[int, int]], reply: Callable[[Run], Reply] | None = None
) -> Run:
    """Store a run and its items, ``(room, seed)`` pairs, and commit, with the reply to its ``Idempotency-Key`` that
    ``reply`` makes of it."""
    _add_with_items(
        session, run, [{"room": room, "seed": seed, "status": "queued", "attempts": 0} for room, seed in items]
    )
    if reply is not None:
        add_reply(session, reply(run))
    session.commit()
    return run


def add_local_run(session: Session, run: Run, worker: str) -> Run:
    """Store a run that this process plays itself (``askloop eval``): its items are held by ``worker`` with no lease,
    so that no server's worker claims them; a run of ``(room, 0)`` items, and commit."""
    _add_with_items(
        session, run, [{"room": room, "seed": 0, "status": "claimed", "worker": worker} for room in run.rooms]
    )
    session.commit()
    return run


def _add_with_items(session: Session, run: Run, items: list[dict[str, Any]]) -> None:
    """Add a run and its items (each one's columns but its run and number), uncommitted."""
    session.add(run)
    session.flush()
    # one multi-row statement, not an ORM object per item: a run may have 100,000 items
    session.execute(
        insert(RunItem), [{"run_id": run.id, "number": number, **item} for number, item in enumerate(items)]
    )


def attach_local_episode(session: Session, run_id: str, number: int, episode_id: int) -> None:
    """The episode that plays a local run's item; the episode's end marks the item done (``end_items_of_episodes``)."""
    session.execute(
        update(RunItem).where(RunItem.run_id == run_id, RunItem.number == number).values(episode_id=episode_id)
    )
    session.commit()


def fail_local_run(session: Session, run_id: str, error: str) -> None:
    """A local run stopped part way: its unfinished items fail with ``error``, and so does the run."""
    session.execute(
        update(RunItem)
        .where(RunItem.run_id == run_id, RunItem.status == "claimed")
        .values(status="failed", error=error, ended_at=utcnow())
    )
    session.commit()
    settle(session, run_id)


def read_run(session: Session, run_id: str) -> Run | None:
    return session.scalars(select(Run).where(Run.id == run_id).execution_options(populate_existing=True)).one_or_none()


def progress(session: Session, run_id: str) -> dict[str, int]:
    """How many of the run's items are in each state (``claimed`` ones as ``running``), and the total."""
    return progresses(session, [run_id])[run_id]


def progresses(session: Session, run_ids: list[str]) -> dict[str, dict[str, int]]:
    """``progress`` of each of ``run_ids``, in one query."""
    rows = session.execute(
        select(RunItem.run_id, RunItem.status, func.count())
        .where(RunItem.run_id.in_(run_ids))
        .group_by(RunItem.run_id, RunItem.status)
    ).all()
    counts = {run_id: dict.fromkeys(ITEM_STATUSES, 0) for run_id in run_ids}
    for run_id, status, count in rows:
        counts[run_id][status] = count
    return {
        run_id: {
            "total": sum(mine.values()),
            "queued": mine["queued"],
            "running": mine["claimed"],
            "done": mine["done"],
            "failed": mine["failed"],
            "cancelled": mine["cancelled"],
        }
        for run_id, mine in counts.items()
    }


def list_runs(session: Session, *, limit: int, offset: int) -> list[Run]:
    """A page of the runs, newest first (ties by id)."""
    return list(session.scalars(select(Run).order_by(Run.created_at.desc(), Run.id.desc()).limit(limit).offset(offset)))


def with_people(episode: dict[str, Any]) -> bool:
    """A run's episode body has people answer (or, in the open world, carry out its actions)."""
    return episode.get("env") == "open" or episode.get("answerer") in PEOPLE_ANSWER


def volunteers_of(run_id: str) -> Select[int]:
    """The ids of the volunteers who may be offered the run's questions (a subquery, for ``IN``): those whose
    invitation names the run, and those who joined without a study (no invitation, or one naming no runs)."""
    in_a_study = select(InvitationRun.invitation_id).where(InvitationRun.invitation_id == Volunteer.invitation_id)
    return select(Volunteer.id).where(
        or_(
            Volunteer.invitation_id.is_(None),
            ~in_a_study.exists(),
            in_a_study.where(InvitationRun.run_id == run_id).exists(),
        )
    )


def available_volunteers(session: Session, run_id: str) -> int:
    """How many volunteers may answer the run's questions now: those of ``volunteers_of`` connected and not paused."""
    connected = select(VolunteerConnection.volunteer_id).where(VolunteerConnection.disconnected_at.is_(None))
    count = session.scalar(
        select(func.count())
        .select_from(Volunteer)
        .where(Volunteer.id.in_(connected), Volunteer.id.in_(volunteers_of(run_id)), Volunteer.paused.is_(False))
    )
    return int(count or 0)


def claim(session: Session, worker: str, limit: int, lease_s: float, *, run_id: str | None = None) -> list[ClaimedItem]:
    """Take up to ``limit`` items of playing runs (oldest run first) that are queued or whose lease lapsed, and commit.

    A run with people gets its lapsed items back first, and new ones only while fewer than its ``max_active`` (or
    ``available_volunteers``, at least 1) are claimed: the run's row is locked meanwhile, so that two workers claiming
    at once do not both take the last place."""
    now = utcnow()
    lapsed = and_(RunItem.status == "claimed", RunItem.lease_until < now)
    free = or_(RunItem.status == "queued", lapsed)
    runs = (
        select(Run.id, Run.episode, Run.max_active)
        .where(Run.status.in_(PLAYING), exists().where(RunItem.run_id == Run.id, free))
        .order_by(Run.created_at, Run.id)
    )
    if run_id is not None:
        runs = runs.where(Run.id == run_id)
    ids: list[int] = []
    for run in session.execute(runs).all():
        if len(ids) >= limit:
            break
        if not with_people(run.episode):
            ids += _free_items(session, run.id, free, limit - len(ids))
            continue
        session.execute(select(Run.id).where(Run.id == run.id).with_for_update())
        ids += _free_items(session, run.id, lapsed, limit - len(ids))
        claimed = session.scalar(select(func.count()).where(RunItem.run_id == run.id, RunItem.status == "claimed"))
        most = run.max_active or max(1, available_volunteers(session, run.id))
        ids += _free_items(session, run.id, RunItem.status == "queued", min(limit - len(ids), most - int(claimed or 0)))
    if not ids:
        session.rollback()
        return []
    lease_until = now + timedelta(seconds=lease_s)
    # Still free when written: without row locks (SQLite) another process may have taken some since the SELECT.
    session.execute(
        update(RunItem)
        .where(RunItem.id.in_(ids), free)
        .values(status="claimed", worker=worker, lease_until=lease_until, attempts=RunItem.attempts + 1)
    )
    rows = session.execute(
        select(RunItem.id, RunItem.run_id, RunItem.room, RunItem.seed, RunItem.attempts, RunItem.episode_id)
        .where(RunItem.id.in_(ids), RunItem.worker == worker, RunItem.lease_until == lease_until)
        .order_by(RunItem.id)
    ).all()
    run_ids = {row.run_id for row in rows}
    session.execute(
        update(Run).where(Run.id.in_(run_ids), Run.status == "queued").values(status="running", started_at=now)
    )
    session.commit()
    return [ClaimedItem(*row) for row in rows]


def _free_items(session: Session, run_id: str, free: Any, limit: int) -> list[int]:
    """Up to ``limit`` of the run's items that are ``free``, in order, locked (those another worker locked skipped)."""
    if limit <= 0:
        return []
    query = (
        select(RunItem.id)
        .where(RunItem.run_id == run_id, free)
        .order_by(RunItem.number)
        .limit(limit)
        .with_for_update(skip_locked=True)
    )
    return list(session.scalars(query))


def renew(session: Session, worker: str, item_ids: list[int], lease_s: float) -> set[int]:
    """Extend the leases this worker holds on ``item_ids``; returns those it no longer holds (cancelled, reclaimed)."""
    if not item_ids:
        return set()
    session.execute(
        update(RunItem)
        .where(RunItem.id.in_(item_ids), RunItem.worker == worker, RunItem.status == "claimed")
        .values(lease_until=utcnow() + timedelta(seconds=lease_s))
    )
    held = set(
        session.scalars(
            select(RunItem.id).where(RunItem.id.in_(item_ids), RunItem.worker == worker, RunItem.status == "claimed")
        )
    )
    session.commit()
    return set(item_ids) - held


def _held(item: ClaimedItem, worker: str) -> Any:
    """Still held by this claim: the worker's, and no later one (the same worker may claim an item again once its lease
    lapsed, while the older play of it is still stopping)."""
    return and_(
        RunItem.id == item.id,
        RunItem.worker == worker,
        RunItem.attempts == item.attempts,
        RunItem.status == "claimed",
    )


def attach_episode(session: Session, item: ClaimedItem, worker: str, episode_id: int) -> bool:
    """Record the episode playing the item, in the caller's transaction; False if this claim no longer holds it."""
    result = session.execute(update(RunItem).where(_held(item, worker)).values(episode_id=episode_id))
    return bool(result.rowcount)  # type: ignore[attr-defined]


def finish_item(session: Session, item: ClaimedItem, worker: str, status: str, error: str | None = None) -> bool:
    """End the item (``done``, ``failed``), or give it back (``queued``) for another attempt; only by its claim."""
    ended = utcnow() if status != "queued" else None
    values: dict[str, Any] = {"status": status, "error": error, "ended_at": ended, "lease_until": None}
    result = session.execute(update(RunItem).where(_held(item, worker)).values(**values))
    session.commit()
    return bool(result.rowcount)  # type: ignore[attr-defined]


def end_items_of_episodes(connection: Connection, episode_ids: list[int]) -> None:
    """The run items these episodes play are done: called in the transaction that stores the episodes' ends."""
    connection.execute(
        update(RunItem)
        .where(RunItem.episode_id.in_(episode_ids), RunItem.status == "claimed")
        .values(status="done", error=None, ended_at=utcnow(), lease_until=None)
    )


def pause(session: Session, run_id: str) -> bool:
    """Pause a playing run: it claims no new item (its episodes in play go on); False if it is not playing."""
    return _set_status(session, run_id, PLAYING, "paused")


def resume(session: Session, run_id: str) -> bool:
    """Play a paused run again (``running``, or ``queued`` if it never started); False if it is not paused."""
    started = case((Run.started_at.is_(None), "queued"), else_="running")
    return _set_status(session, run_id, ("paused",), started)


def reopened_items(session: Session, run_id: str) -> int:
    """The items ``reopen`` queues anew: the failed and cancelled ones."""
    counted = select(func.count()).where(RunItem.run_id == run_id, RunItem.status.in_(("failed", "cancelled")))
    return int(session.scalar(counted) or 0)


def reopen(session: Session, run_id: str) -> bool:
    """Play a failed or cancelled run again: its failed and cancelled items are queued anew, with attempts to spare
    (an episode of theirs still running, a killed worker's, is carried on; a closed one played anew), its done ones
    kept; False if it is neither."""
    started = case((Run.started_at.is_(None), "queued"), else_="running")
    return _change_run(
        session,
        run_id,
        run=(("failed", "cancelled"), {"status": started, "ended_at": None, "error": None}),
        items=(
            ("failed", "cancelled"),
            {"status": "queued", "error": None, "ended_at": None, "lease_until": None, "worker": None, "attempts": 0},
        ),
        questions=("withdrawn", "pending"),  # the questions they waited on, again
    )


def stopping(session: Session, run_id: str) -> int:
    """The cancelled items whose worker still plays their episode: it stops it at its next heartbeat (a cancelled item
    keeps its lease, which lapses if its worker was killed)."""
    running = exists().where(Episode.id == RunItem.episode_id, Episode.status == "running")
    return int(
        session.scalar(
            select(func.count()).where(
                RunItem.run_id == run_id, RunItem.status == "cancelled", RunItem.lease_until > utcnow(), running
            )
        )
        or 0
    )


def _set_status(session: Session, run_id: str, was: tuple[str, ...], status: Any) -> bool:
    result = session.execute(update(Run).where(Run.id == run_id, Run.status.in_(was)).values(status=status))
    session.commit()
    return bool(result.rowcount)  # type: ignore[attr-defined]


def settle(session: Session, run_id: str) -> str | None:
    """End a running (or paused) run whose items are all finished: ``failed`` if any failed, else ``done``; its new status."""
    left = session.scalar(
        select(func.count()).where(RunItem.run_id == run_id, RunItem.status.in_(("queued", "claimed")))
    )
    if left:
        session.rollback()
        return None
    failed = session.scalar(select(RunItem.error).where(RunItem.run_id == run_id, RunItem.status == "failed").limit(1))
    status = "failed" if failed is not None else "done"
    result = session.execute(
        update(Run)
        .where(Run.id == run_id, Run.status.in_(("running", "paused")))
        .values(status=status, ended_at=utcnow(), error=failed and f"an episode failed: {failed}")
    )
    session.commit()
    return status if result.rowcount else None  # type: ignore[attr-defined]


def cancel(session: Session, run_id: str) -> bool:
    """Cancel an open run and its unfinished items (their workers stop at their next heartbeat), and withdraw the
    questions its episodes wait on (the question desks end their offers, ``withdrawn_offers``); False if it ended."""
    return _change_run(
        session,
        run_id,
        run=(OPEN_RUN, {"status": "cancelled", "ended_at": utcnow()}),
        items=(("queued", "claimed"), {"status": "cancelled", "ended_at": utcnow()}),  # the lease kept: see stopping
        questions=("pending", "withdrawn"),
    )


_StatusChange = tuple[tuple[str, ...], dict[str, Any]]
"""The statuses a row must have, and the values it then takes."""


def _change_run(
    session: Session, run_id: str, *, run: _StatusChange, items: _StatusChange, questions: tuple[str, str]
) -> bool:
    """Change a run whose status is one of ``run``'s, and its items that are one of ``items``', and commit; the
    questions of its running episodes that are ``questions[0]`` become ``questions[1]`` (a cancelled run's pending
    ones are withdrawn, offered to nobody, and pending again if it is played again, its episodes carried on). False,
    with nothing changed, if the run's status is none of ``run``'s."""
    (run_was, run_values), (items_were, item_values), (question_was, question_becomes) = run, items, questions
    result = session.execute(update(Run).where(Run.id == run_id, Run.status.in_(run_was)).values(**run_values))
    if not result.rowcount:  # type: ignore[attr-defined]
        session.rollback()
        return False
    session.execute(
        update(RunItem).where(RunItem.run_id == run_id, RunItem.status.in_(items_were)).values(**item_values)
    )
    running = select(Episode.id).where(Episode.run_id == run_id, Episode.status == "running")
    session.execute(
        update(Question)
        .where(Question.episode_id.in_(running), Question.status == question_was)
        .values(status=question_becomes)
    )
    session.commit()
    return True


def open_run_ids(session: Session) -> list[str]:
    return list(session.scalars(select(Run.id).where(Run.status.in_(OPEN_RUN)).order_by(Run.created_at)))


@dataclass(frozen=True)
class PlayedItem:
    """An item that has an episode, with what its episode did, for the run's counts."""

    room: int
    seed: int
    status: str
    episode_id: int
    public_id: str
    outcome: str | None
    reward: float
    turns: int
    actions: int
    questions: int


def seeds(session: Session, run_id: str) -> list[int]:
    """The seeds the run plays, in order."""
    return list(session.scalars(select(RunItem.seed).where(RunItem.run_id == run_id).distinct().order_by(RunItem.seed)))


def played_items(session: Session, run_id: str) -> list[PlayedItem]:
    """The run's items that have an episode, in order, with its outcome, reward and turn counts (a run's queued
    items, up to 100,000, are not read)."""
    played = select(RunItem.episode_id).where(RunItem.run_id == run_id, RunItem.episode_id.is_not(None))
    per_kind = (
        select(
            Turn.episode_id,
            func.count().label("turns"),
            func.sum(case((Turn.kind == "act", 1), else_=0)).label("actions"),
            func.sum(case((Turn.kind == "ask", 1), else_=0)).label("questions"),
        )
        .where(Turn.episode_id.in_(played))
        .group_by(Turn.episode_id)
        .subquery()
    )
    rows = session.execute(
        select(
            RunItem.room,
            RunItem.seed,
            RunItem.status,
            RunItem.episode_id,
            Episode.public_id,
            Episode.outcome,
            Episode.total_reward,
            per_kind.c.turns,
            per_kind.c.actions,
            per_kind.c.questions,
        )
        .join(Episode, Episode.id == RunItem.episode_id)
        .outerjoin(per_kind, per_kind.c.episode_id == RunItem.episode_id)
        .where(RunItem.run_id == run_id)
        .order_by(RunItem.number)
    ).all()
    return [
        PlayedItem(
            r.room,
            r.seed,
            r.status,
            r.episode_id,
            r.public_id,
            r.outcome,
            float(r.total_reward or 0.0),
            int(r.turns or 0),
            int(r.actions or 0),
            int(r.questions or 0),
        )
        for r in rows
    ]
