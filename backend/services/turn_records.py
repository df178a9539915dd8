"""The turn records of an episode service: a turn as taken, to be stored, and what it answers the evaluator."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from datetime import datetime
from typing import Any

from askloop.backend.models import utcnow
from askloop.backend.schemas.episodes import StepResult
from askloop.backend.store import episodes as episode_store
from askloop.backend.store.episodes import CallLike, TurnRow
from askloop.sim.core import Transition

LLMCalls = Sequence[CallLike | Mapping[str, Any]]
"""The agent's model calls behind a turn (``CallRecord``s, or their ``as_dict()``), stored with it."""


@dataclass(frozen=True)
class CompletedTurn:
    """A turn to store (a step's, or a pending question's completed by its reply): its result and its row."""

    result: StepResult
    write: episode_store.TurnWrite
    info: dict[str, Any]


def completed_turn(
    episode_row_id: int,
    text: str,
    index: int,
    outcome: Transition,
    *,
    actor: str,
    volunteer: str | None = None,
    asked_at: datetime | None = None,
    photo: str | None = None,
    llm_calls: Sequence[tuple[episode_store.Role, CallLike | Mapping[str, Any]]] = (),
) -> CompletedTurn:
    """The turn's step result and its row (with the episode's outcome if it ends it)."""
    created = asked_at or utcnow()
    observation, reward, terminated, truncated, info = outcome
    motion = info.get("motion")
    result = StepResult(
        index=index,
        kind=info["kind"],
        observation=observation,
        actor=actor if info["actor"] == "answerer" else "env",
        reward=reward,
        done=terminated or truncated,
        terminated=terminated,
        truncated=truncated,
        won=bool(info.get("won")),
        admissible_commands=info.get("admissible_commands", []),
        photo=photo,
    )
    row = TurnRow(
        episode_id=episode_row_id,
        index=index,
        kind=result.kind,
        text=text,
        reply=observation,
        actor=result.actor,
        reward=reward,
        motion=_encode_motion(motion) if motion is not None else None,
        created_at=created,
        replied_at=utcnow(),
        volunteer=volunteer if result.actor == "volunteer" else None,
        facts=info.get("privileged") if result.kind == "ask" else None,
    )
    ending = ("won" if result.won else "truncated" if truncated else "lost") if result.done else None
    write = episode_store.TurnWrite(row, ending, episode_store.llm_call_rows(episode_row_id, index, llm_calls))
    return CompletedTurn(result, write, info)


def _encode_motion(motion: Any) -> bytes:
    from askloop.sim.arm.motion import encode

    return encode(motion)
