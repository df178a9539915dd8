"""Request and response bodies of the REST API. ORM rows are never returned raw."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from askloop.backend.worlds import EpisodeCreate

MAX_STEP_TEXT = 10_000


class StepRequest(BaseModel):
    """One turn of the agent: ``think: ...``, ``ask: ...`` or an action."""

    model_config = ConfigDict(extra="forbid")

    text: Annotated[str, Field(min_length=1, max_length=MAX_STEP_TEXT)]

    @field_validator("text")
    @classmethod
    def _not_blank(cls, text: str) -> str:
        if not text.strip():
            raise ValueError("step text is blank")
        if "\x00" in text:
            raise ValueError("step text contains a NUL character")
        return text


class StepResult(BaseModel):
    index: int
    kind: Literal["think", "ask", "act"]
    observation: str
    actor: str
    reward: float
    done: bool
    terminated: bool
    truncated: bool
    won: bool
    admissible_commands: list[str] = []


class TurnPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    index: int
    kind: str
    text: str
    reply: str
    actor: str
    volunteer: str | None = None
    """The anonymous id of the volunteer who answered (``actor`` ``volunteer``)."""
    reward: float
    created_at: datetime
    replied_at: datetime


class EpisodeSummary(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: int
    env: str
    seed: int
    task: str
    answerer: str
    agent: str | None
    status: str
    outcome: str | None
    total_reward: float
    created_at: datetime
    ended_at: datetime | None


class EpisodePublic(EpisodeSummary):
    observation: str
    settings: dict[str, Any]
    """How the world was configured, without anything privileged (a custom room's layout is not shown)."""
    turns: list[TurnPublic]


class EpisodeCreated(BaseModel):
    id: int
    env: str
    seed: int
    task: str
    observation: str
    admissible_commands: list[str] = []


class EpisodePage(BaseModel):
    items: list[EpisodeSummary]
    total: int
    limit: int
    offset: int


__all__ = ["EpisodeCreate", "EpisodeCreated", "EpisodePage", "EpisodePublic", "StepRequest", "StepResult", "TurnPublic"]
