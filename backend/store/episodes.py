"""The episode store: every SQL statement about episodes, turns and the model calls behind turns.

The episode service (REST and the CLI) and the 3D hub both read and write through here. A turn
that changes nothing else is one INSERT committed on its own (one round trip: no BEGIN, no
COMMIT); a turn that also changes the episode (a reward, the end) or comes with its model calls writes
them all in one transaction.
Turns are written outside the caller's session, so reads refresh what they load.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any, Literal, Protocol, cast

from sqlalchemy import Connection, Table, and_, func, insert, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session, selectinload, undefer

from askloop.backend.core.db import write
from askloop.backend.models import Episode, LLMCall, Turn, utcnow
from askloop.backend.store import runs as run_store
from askloop.backend.store.idempotency import Reply, write_replies


@dataclass(frozen=True)
class StoredTurn:
    """What a replay needs of a stored turn."""

    kind: str
    text: str
    reply: str
    actor: str
    motion: bytes | None = None


@dataclass(frozen=True)
class StoredEpisode:
    """What rebuilding an episode's world needs: how it was built, and its turns in order."""

    id: int
    env: str
    seed: int
    config: dict[str, Any]
    answerer: str
    status: str
    outcome: str | None
    turns: list[StoredTurn]
    observation: str = ""
    """The first observation."""

    @property
    def running(self) -> bool:
        return self.status == "running"


@dataclass(frozen=True)
class TurnRow:
    """One turn as it is stored."""

    episode_id: int
    index: int
    kind: str
    text: str
    reply: str
    actor: str
    reward: float
    motion: bytes | None
    created_at: datetime
    replied_at: datetime
    volunteer: str | None = None
    facts: str | None = None


class CallLike(Protocol):
    """A model call as ``askloop.agents.llm_calls.CallRecord`` has it (the step body's ``llm_calls`` too)."""

    @property
    def role(self) -> str: ...

    def as_dict(self) -> dict[str, Any]: ...


Role = Literal["agent", "captioner", "answerer"]
CALL_FIELDS = (
    "kind",
    "request",
    "prompt",
    "reply",
    "finish_reason",
    "tokens_in",
    "tokens_out",
    "latency_s",
    "retries",
    "errors",
)


def llm_call_rows(
    episode_id: int, index: int, calls: Sequence[tuple[Role, CallLike | Mapping[str, Any]]], *, first: int = 0
) -> list[dict[str, Any]]:
    """The ``llm_calls`` rows of turn ``index``: each ``(role, call)`` in order, numbered from ``first``."""
    created = utcnow()
    rows = []
    for number, (role, call) in enumerate(calls, start=first):
        record = call if isinstance(call, Mapping) else call.as_dict()
        rows.append(
            {
                "episode_id": episode_id,
                "index": index,
                "number": number,
                "role": role,
                "created_at": created,
                **{name: record.get(name) for name in CALL_FIELDS},
            }
        )
    return rows


def agents_role(call: CallLike | Mapping[str, Any]) -> Role:
    """The role of a call the agent sent: its own (``agent``) or its captioner's; never the answerer's."""
    role = call.get("role") if isinstance(call, Mapping) else call.role
    return "captioner" if role == "captioner" else "agent"


def record_llm_calls(
    connection: Connection, episode_id: int, index: int, calls: Sequence[CallLike | Mapping[str, Any]]
) -> None:
    """Add the agent's model calls behind turn ``index``, after any already recorded for it, in the connection's
    transaction (a volunteer's question commits the agent's calls with it). A turn taken through
    ``EpisodeService.step(..., llm_calls=...)`` is stored with its calls in one transaction.
    """
    if not calls:
        return
    recorded = connection.scalar(
        select(func.count()).select_from(LLMCall).where(LLMCall.episode_id == episode_id, LLMCall.index == index)
    )
    rows = llm_call_rows(episode_id, index, [(agents_role(call), call) for call in calls], first=recorded or 0)
    connection.execute(_INSERT_LLM_CALL, rows)


def turns_with_llm_calls(session: Session, episode_id: int) -> list[int]:
    """The indices of the episode's stored turns that have model calls stored, in order (a question still waiting for
    its answer has its calls stored already, and its turn not yet)."""
    query = (
        select(LLMCall.index)
        .join(Turn, and_(Turn.episode_id == LLMCall.episode_id, Turn.index == LLMCall.index))
        .where(LLMCall.episode_id == episode_id)
        .distinct()
        .order_by(LLMCall.index)
    )
    return list(session.scalars(query))


def read_llm_calls(session: Session, episode_id: int, index: int) -> list[LLMCall] | None:
    """The model calls behind turn ``index``, in order; None if the episode has no such turn."""
    turn = session.scalar(select(Turn.id).where(Turn.episode_id == episode_id, Turn.index == index))
    if turn is None:
        return None
    query = select(LLMCall).where(LLMCall.episode_id == episode_id, LLMCall.index == index).order_by(LLMCall.number)
    return list(session.scalars(query))


def agent_chat_replies(session: Session, episode_id: int) -> list[tuple[str, str | None]]:
    """The replies of the agent's own chat calls in the episode, in order, with their finish reasons (a question still
    pending included: its calls are stored with it)."""
    query = (
        select(LLMCall.reply, LLMCall.finish_reason)
        .where(LLMCall.episode_id == episode_id, LLMCall.role == "agent", LLMCall.kind == "chat")
        .order_by(LLMCall.index, LLMCall.number)
    )
    return [(reply, finish_reason) for reply, finish_reason in session.execute(query)]


def add_episode(
    session: Session, episode: Episode, *, with_it: Callable[[Session, Episode], None] | None = None
) -> Episode:
    """Store a new episode and commit, in one transaction with what ``with_it`` writes (it sees the episode's id)."""
    session.add(episode)
    if with_it is not None:
        session.flush()
        with_it(session, episode)
    session.commit()
    return episode


_INSERT_TURN = insert(cast(Table, Turn.__table__))  # declared as a FromClause; a mapped class's is a Table
"""Every turn's statement, built once."""
_INSERT_LLM_CALL = insert(cast(Table, LLMCall.__table__))


@dataclass(frozen=True)
class TurnWrite:
    """A turn to store: its row, the outcome that finishes the episode with it (``won``, ``lost``, ``truncated``),
    the model calls behind it (``llm_call_rows``), and the reply to the step's ``Idempotency-Key``, if it had one."""

    turn: TurnRow
    outcome: str | None = None
    llm_calls: Sequence[dict[str, Any]] = ()
    reply: Reply | None = None

    @property
    def one_statement(self) -> bool:
        """Its row alone is written (nothing of its episode changes, no model calls or reply come with it)."""
        return not self.turn.reward and self.outcome is None and not self.llm_calls and self.reply is None


TurnClaims = Callable[[Connection], Sequence[bool]]
"""Marks questions answered in the transaction that stores their turns; says which were claimed (the others were
answered already)."""


def append_answered_turns(session: Session, turns: Sequence[TurnWrite], claim: TurnClaims) -> list[bool]:
    """Commit answered questions' turns in one transaction: ``claim`` runs first and says which of them are stored
    (the others' questions were answered already); returns that."""

    def store_turns(connection: Connection) -> list[bool]:
        claimed = list(claim(connection))
        write_turns(connection, [turn for turn, stored in zip(turns, claimed, strict=True) if stored])
        return claimed

    return write(session, store_turns)


def write_turns(connection: Connection, turns: Sequence[TurnWrite]) -> None:
    """The turns' rows in one statement, their model calls in another, their steps' replies in a third, and what they
    change of their episodes (one statement each that changes anything)."""
    if not turns:
        return
    connection.execute(_INSERT_TURN, [vars(turn.turn) for turn in turns])
    if calls := [call for turn in turns for call in turn.llm_calls]:
        connection.execute(_INSERT_LLM_CALL, calls)
    write_replies(connection, [turn.reply for turn in turns if turn.reply is not None])
    for turn in turns:
        changes: dict[str, Any] = {"total_reward": Episode.total_reward + turn.turn.reward} if turn.turn.reward else {}
        if turn.outcome is not None:
            changes.update(status="finished", outcome=turn.outcome, ended_at=turn.turn.replied_at)
        if changes:
            connection.execute(update(Episode).where(Episode.id == turn.turn.episode_id).values(**changes))
    if ended := [turn.turn.episode_id for turn in turns if turn.outcome is not None]:
        run_store.end_items_of_episodes(connection, ended)  # a run's episode and its item end together


def is_turn_taken(error: Exception) -> bool:
    """Whether ``error`` refused a turn's row because its episode has a turn of that index already (taken by another
    server process: the world that took this one was behind)."""
    message = str(error.orig) if isinstance(error, IntegrityError) else ""
    return "uq_turn_episode_index" in message or "turns.episode_id, turns.index" in message  # PostgreSQL's, SQLite's


def set_first_observation(session: Session, episode_id: int, observation: str, *, claim: TurnClaims) -> bool:
    """Commit an open episode's first observation with ``claim`` (its ``look`` answered); False if the claim fails."""

    def store_observation(connection: Connection) -> bool:
        (claimed,) = claim(connection)
        if claimed:
            connection.execute(update(Episode).where(Episode.id == episode_id).values(observation=observation))
        return claimed

    return write(session, store_observation)


def close_episode(session: Session, episode_id: int, outcome: str) -> bool:
    """Finish a running episode without a last turn (``abandoned`` by a worker that died, ``cancelled``, or an open
    world's volunteer ending it between steps: then its run item, if any, is done with it)."""
    result = session.execute(
        update(Episode)
        .where(Episode.id == episode_id, Episode.status == "running")
        .values(status="finished", outcome=outcome, ended_at=utcnow())
    )
    if result.rowcount and outcome not in ("abandoned", "cancelled"):  # type: ignore[attr-defined]
        run_store.end_items_of_episodes(session.connection(), [episode_id])
    session.commit()
    return bool(result.rowcount)  # type: ignore[attr-defined]


def episode_env(session: Session, episode_id: int) -> str | None:
    return session.scalar(select(Episode.env).where(Episode.id == episode_id))


@dataclass(frozen=True)
class EpisodeRef:
    """What finding an episode by its public id gives: its row's id and its owner (never change)."""

    id: int
    owner_key_id: int | None


def episode_ref(session: Session, public_id: str) -> EpisodeRef | None:
    row = session.execute(select(Episode.id, Episode.owner_key_id).where(Episode.public_id == public_id)).one_or_none()
    return None if row is None else EpisodeRef(row.id, row.owner_key_id)


def public_id_of(session: Session, episode_id: int) -> str | None:
    return session.scalar(select(Episode.public_id).where(Episode.id == episode_id))


@dataclass(frozen=True)
class EpisodeHeading:
    """What a volunteer's page is told of an episode: its public id, task and outcome."""

    public_id: str
    task: str | None
    outcome: str | None


def episode_heading(session: Session, episode_id: int) -> EpisodeHeading:
    """The heading of an episode that exists."""
    row = session.execute(
        select(Episode.public_id, Episode.task, Episode.outcome).where(Episode.id == episode_id)
    ).one()
    return EpisodeHeading(row.public_id, row.task, row.outcome)


def episode_state(session: Session, episode_id: int) -> tuple[str, str | None] | None:
    """The episode's status and outcome, or None if there is no such episode."""
    row = session.execute(select(Episode.status, Episode.outcome).where(Episode.id == episode_id)).one_or_none()
    return None if row is None else (row.status, row.outcome)


def read_episode(session: Session, episode_id: int, *, motion: bool = False) -> Episode | None:
    """The episode with its turns in order; the turns' motion blobs only if ``motion``."""
    turns = selectinload(Episode.turns)
    query = (
        select(Episode)
        .where(Episode.id == episode_id)
        .options(turns.options(undefer(Turn.motion)) if motion else turns)
        .execution_options(populate_existing=True)
    )
    return session.scalars(query).one_or_none()


def read_stored(
    session: Session, episode_id: int, *, motion: bool = False, env: str | None = None
) -> StoredEpisode | None:
    """An episode as a replay needs it (its motion blobs only if ``motion``); None if there is none (in ``env``)."""
    query = select(
        Episode.env,
        Episode.seed,
        Episode.config,
        Episode.answerer,
        Episode.status,
        Episode.outcome,
        Episode.observation,
    ).where(Episode.id == episode_id)
    episode = session.execute(query.where(Episode.env == env) if env else query).one_or_none()
    if episode is None:
        return None
    columns = [Turn.kind, Turn.text, Turn.reply, Turn.actor] + ([Turn.motion] if motion else [])
    turns = session.execute(select(*columns).where(Turn.episode_id == episode_id).order_by(Turn.index)).all()
    return StoredEpisode(
        id=episode_id,
        env=episode.env,
        seed=episode.seed,
        config=dict(episode.config),
        answerer=episode.answerer,
        status=episode.status,
        outcome=episode.outcome,
        turns=[StoredTurn(**turn._asdict()) for turn in turns],
        observation=episode.observation,
    )


def page_episodes(
    session: Session,
    *,
    env: str | None,
    status: str | None,
    agent: str | None = None,
    run_id: str | None = None,
    owner_key_id: int | None = None,
    limit: int,
    offset: int,
) -> tuple[list[Episode], int]:
    """A page of episodes (only those of the evaluator key ``owner_key_id``, if given), newest first, and how many match."""
    query = select(Episode)
    if run_id is not None:
        query = query.where(Episode.run_id == run_id)
    if owner_key_id is not None:
        query = query.where(Episode.owner_key_id == owner_key_id)
    if env:
        query = query.where(Episode.env == env)
    if status:
        query = query.where(Episode.status == status)
    if agent is not None:
        query = query.where(Episode.agent == agent)
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    items = session.scalars(query.order_by(Episode.id.desc()).limit(limit).offset(offset)).all()
    return list(items), total


def turns_after(session: Session, episode_id: int, after: int) -> list[Turn]:
    """The episode's stored turns after index ``after``, in order."""
    query = select(Turn).where(Turn.episode_id == episode_id, Turn.index > after).order_by(Turn.index)
    return list(session.scalars(query))


def episodes_by_id(session: Session, episode_ids: Sequence[int]) -> list[Episode]:
    """These episodes (those that exist), in the order of their ids."""
    return list(session.scalars(select(Episode).where(Episode.id.in_(episode_ids)).order_by(Episode.id)))


def turn_summaries(session: Session, episode_ids: Sequence[int]) -> defaultdict[int, list[tuple[str, float, str]]]:
    """Each of these episodes' turns as (kind, reward, actor), in order, by episode id (an episode without turns: none)."""
    turns: defaultdict[int, list[tuple[str, float, str]]] = defaultdict(list)
    rows = session.execute(
        select(Turn.episode_id, Turn.kind, Turn.reward, Turn.actor)
        .where(Turn.episode_id.in_(episode_ids))
        .order_by(Turn.episode_id, Turn.index)
    )
    for episode_id, kind, reward, actor in rows:
        turns[episode_id].append((kind, reward, actor))
    return turns
