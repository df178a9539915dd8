"""Episodes: a step's request and result, the turns, and an episode as its creator and a researcher see it."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from askloop.backend.schemas.llm_calls import MAX_CALLS_PER_TURN, LLMCallIn

MAX_STEP_TEXT = 10_000
LINE_BREAKS = "\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029"
"""What ``str.splitlines`` splits at."""
SPACES = "\t\x1f \xa0\u1680\u2000\u2001\u2002\u2003\u2004\u2005\u2006\u2007\u2008\u2009\u200a\u202f\u205f\u3000"
"""The other characters ``str.strip`` removes."""


def _escaped(characters: str) -> str:
    return "".join(f"\\u{ord(c):04x}" for c in characters)


_NOT_IN_A_LINE = _escaped("\x00" + LINE_BREAKS)
STEP_TEXT_PATTERN = f"^[^{_NOT_IN_A_LINE}]*[^{_NOT_IN_A_LINE}{_escaped(SPACES)}][^{_NOT_IN_A_LINE}]*$"
"""The validator's rule as a regular expression, for the OpenAPI document: one line, not blank, no NUL."""


class StepRequest(BaseModel):
    """One turn of the agent: ``think: ...``, ``ask: ...`` or an action, on one line."""

    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{"text": "ask: Where is the mug?"}]})

    text: Annotated[
        str,
        Field(min_length=1, max_length=MAX_STEP_TEXT, json_schema_extra={"pattern": STEP_TEXT_PATTERN}),
    ]
    llm_calls: Annotated[list[LLMCallIn], Field(max_length=MAX_CALLS_PER_TURN)] = Field(
        default_factory=list,
        description="The agent's model calls that produced ``text``, when the evaluator ran the model: "
        "stored with the turn (``GET /api/episodes/{id}/turns/{index}/llm``).",
    )

    @field_validator("text")
    @classmethod
    def _one_line(cls, text: str) -> str:
        if any(c in LINE_BREAKS for c in text):
            raise ValueError("a step is one line: the text has a line break (send one action per step)")
        if "\x00" in text:
            raise ValueError("step text contains a NUL character")
        if not text.strip():
            raise ValueError("step text is blank")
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
    photo: str | None = Field(None, description="Open world: where to read the photo sent with this observation.")


class TurnPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    index: int
    kind: str
    text: str
    reply: str
    actor: str
    """Who replied: ``env``, ``model`` (the human model), ``llm_model`` (the LLM human model) or ``volunteer``."""
    volunteer: str | None = None
    """The anonymous id of the volunteer who answered (``actor`` ``volunteer``)."""
    reward: float
    facts: str | None = None
    """For an ``ask`` turn, shown to researchers only: the privileged facts the answerer read."""
    created_at: datetime
    replied_at: datetime


EpisodeIdText = Field(description="The episode's id: random, url-safe.")
Seed = Field(description="The world's seed: shown when the creator chose it, and to researchers; else null.")


class EpisodeSummary(BaseModel):
    """An episode without its turns. Read from an ``Episode`` row it is the researcher's view (the row's public id as
    ``id``, the seed); ``routes.episodes.summary`` makes the view for a given caller."""

    model_config = ConfigDict(from_attributes=True, validate_by_name=True, validate_by_alias=True)

    id: str = Field(validation_alias="public_id", description="The episode's id: random, url-safe.")
    env: str
    seed: int | None = Seed
    task: str
    answerer: str
    agent: str | None
    status: str
    outcome: str | None
    total_reward: float
    created_at: datetime
    ended_at: datetime | None
    run_id: str | None = None
    """The evaluation run that played it, if any."""


class EpisodePublic(EpisodeSummary):
    observation: str
    settings: dict[str, Any]
    """How the world was configured, without anything privileged (a custom room's layout is not shown)."""
    config: dict[str, Any] | None = None
    """Shown to researchers only: everything the world was built from, a custom room's layout included."""
    agent_config: dict[str, Any] | None = None
    """The agent's configuration as it recorded it (temperature, seed, stop, step limit...), minus secrets."""
    task_type: str | None = None
    """The household task's ALFWorld type (the first task's, in Multiround)."""
    turns: list[TurnPublic]


class EpisodeCreated(BaseModel):
    id: str = EpisodeIdText
    env: str
    seed: int | None = Seed
    task: str
    observation: str
    admissible_commands: list[str] = []
    photo: str | None = Field(None, description="Open world: where to read the photo sent with the first observation.")


class EpisodePage(BaseModel):
    items: list[EpisodeSummary]
    total: int
    limit: int
    offset: int
