"""The researcher's review: signing in, the episodes table, one episode, and the arm's replay from a turn."""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from askloop.backend.core.config import DEV_RESEARCHER_TOKEN
from askloop.backend.core.numbers import INTEGRAL


class EpisodeRow(BaseModel):
    """One line of the episodes table."""

    id: str = Field(description="The episode's id, as the rest of the API names it.")
    created_at: datetime
    env: str
    variant: str | None = Field(description="The household world's variant, or the arm's task.")
    split: str | None
    task: str
    agent: str | None
    answerer: str
    status: str
    outcome: str | None
    total_reward: float
    turns: int
    questions: int


@dataclass(frozen=True)
class AnswerRow:
    """Something a volunteer typed in answer to a question, delivered or not."""

    id: int
    volunteer: str
    """The volunteer's anonymous id."""
    display_name: str | None
    text: str
    seconds_to_answer: float
    """How long the volunteer held the question: from its offer to them to their answer."""
    late: bool
    """Not delivered to the agent (the lease was not theirs, or the question was answered already)."""
    created_at: datetime
    auto: Literal["agrees", "disagrees", "not checkable"]
    """Whether the answer agrees with the human model's reference answer, where that can be checked."""
    reference: str
    """The human model's answer to the same question from the same facts."""
    verdict: Literal["correct", "wrong", "unclear"] | None
    """The researcher's mark, which overrides the automatic score (None: not marked)."""
    note: str
    marked_by: str | None
    marked_at: datetime | None


@dataclass(frozen=True)
class QuestionRow:
    """What the answerer knew when the question was asked, and the volunteers' answers."""

    id: int
    facts: str | None
    """The privileged facts the answerer read when the question was asked."""
    status: str
    created_at: datetime
    answered_at: datetime | None
    answers: list[AnswerRow]


@dataclass(frozen=True)
class ReviewTurn:
    index: int
    kind: str
    text: str
    reply: str
    actor: str
    volunteer: str | None
    reward: float
    created_at: datetime
    """When the agent's turn came (for a question: when it was asked)."""
    replied_at: datetime
    """When the reply was delivered to the agent."""
    facts: str | None
    """For a question: the privileged facts its answerer read (the human model's or a volunteer's)."""
    question: QuestionRow | None
    """For a question answered through the question desk (volunteers): what the answerer knew, and every answer."""


class SignIn(BaseModel):
    # the development token: a server of ``make run`` has a token of its own, which it printed, to put here instead
    model_config = ConfigDict(
        extra="forbid", strict=True, json_schema_extra={"examples": [{"token": DEV_RESEARCHER_TOKEN}]}
    )

    token: str = Field(min_length=1, max_length=1000, description="The researcher token.")


class SignedIn(BaseModel):
    expires_at: datetime | None
    """When the session cookie stops working (None when the token itself was sent)."""


class EpisodeTable(BaseModel):
    items: list[EpisodeRow]
    next: str | None
    """The cursor of the page after this one, if another follows (the matching episodes are never counted:
    that would read them all)."""
    previous: str | None
    """The cursor of the page before this one, unless this is the first."""
    limit: int


class ReviewPhoto(BaseModel):
    index: int
    """The turn whose observation the photo shows (-1: the first observation)."""
    url: str
    caption: str
    """What the volunteer typed with it."""


class ReviewEpisode(BaseModel):
    id: str
    env: str
    seed: int
    task: str
    observation: str
    config: dict[str, Any]
    """Everything the world was built from, privileged parts included."""
    answerer: str
    agent: str | None
    status: str
    outcome: str | None
    total_reward: float
    created_at: datetime
    ended_at: datetime | None
    turns: list[ReviewTurn]
    pending_question: QuestionRow | None
    pending_text: str | None
    """The question still waiting for its answer, as the agent typed it."""
    photos: list[ReviewPhoto] = Field(
        description="Photos of the open world's observations, by turn (none for the household world and the arm)."
    )
    llm_turns: list[int] = Field(
        description="The indices of the stored turns whose model calls are stored (the agent's, or the LLM human "
        "model's), each read at GET /api/episodes/{id}/turns/{index}/llm."
    )


class ReplayControl(BaseModel):
    model_config = ConfigDict(
        extra="forbid", strict=True, json_schema_extra={"examples": [{"turn": 0, "playing": True}, {"playing": False}]}
    )

    turn: Annotated[int, Field(ge=0, le=100_000), *INTEGRAL] | None = Field(
        None, description="The turn to replay from (none: where it is)."
    )
    playing: bool | None = Field(
        None, description="Play on (at the end: from the first turn) or pause (none: as it was)."
    )


class ReplayState(BaseModel):
    """Where an arm episode's 3D replay is."""

    turn: int = Field(description="The turn shown, from 0: the one whose motion plays, or the last at the end.")
    turns: int
    playing: bool
    ended: bool = Field(description="It played to the end and holds the final state.")
