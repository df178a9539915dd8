"""Request and response bodies of the REST API. ORM rows are never returned raw."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from askloop.backend.core.numbers import JsonInt
from askloop.backend.worlds import ArmEpisodeCreate, EpisodeCreate, HouseholdEpisodeCreate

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

    model_config = ConfigDict(extra="forbid")

    text: Annotated[
        str,
        Field(min_length=1, max_length=MAX_STEP_TEXT, json_schema_extra={"pattern": STEP_TEXT_PATTERN}),
    ]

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


class ErrorItem(BaseModel):
    loc: list[str | int] = Field(description="Where the problem is: body, query or path, then the field.")
    msg: str
    type: str = Field(description="The kind of problem, as pydantic names it (missing, extra_forbidden, ...).")


class ErrorBody(BaseModel):
    """Every error answer (4xx and 5xx): what is wrong in one sentence and, for a 422, each problem found."""

    detail: str
    errors: list[ErrorItem] = []
    question_id: int | None = Field(
        None, description="With a 409 while the episode waits for the answer to a question: that question."
    )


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
    run_id: str | None = None
    """The evaluation run that played it, if any."""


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


# -- evaluation runs --------------------------------------------------------------------------

MAX_RUN_EPISODES = 100_000
Seed = Annotated[JsonInt, Field(ge=0, le=2**31 - 1)]


class AgentSpec(BaseModel):
    """The agent of a run: its registered ``name`` and its options (``base_url``, ``model``, ``k``, ...)."""

    model_config = ConfigDict(extra="allow", json_schema_extra={"examples": [{"name": "aba", "model": "m"}]})

    name: str = Field(
        max_length=64, pattern="^[^\x00]*$", description="A registered agent: aba, react, expert-asker..."
    )

    def options(self) -> dict[str, Any]:
        return dict(self.model_extra or {})


class _RunFields(BaseModel):
    """What a run adds to an episode's body: the agent, the rooms (world seeds) and the agent's seeds."""

    agent: AgentSpec  # an episode names its agent; a run configures it
    episodes: JsonInt | None = Field(None, ge=1, le=MAX_RUN_EPISODES, description="Rooms 0 .. episodes - 1.")
    rooms: list[Seed] | None = Field(None, min_length=1, max_length=MAX_RUN_EPISODES, description="The world seeds.")
    seeds: list[Seed] = Field(
        default_factory=lambda: [0], min_length=1, max_length=100, description="The agent's seeds; each room per seed."
    )

    @model_validator(mode="after")
    def _rooms_once(self) -> _RunFields:
        fields = self.model_fields_set
        if "seed" in fields:
            raise ValueError("a run plays many rooms: give episodes (rooms 0 .. n - 1) or rooms, and seeds, not seed")
        if (self.episodes is None) == (self.rooms is None):
            raise ValueError("give either episodes (rooms 0 .. n - 1) or rooms (a list of world seeds)")
        if len(set(self.seeds)) != len(self.seeds) or len(set(self.room_list())) != len(self.room_list()):
            raise ValueError("rooms and seeds must not repeat")
        if len(self.room_list()) * len(self.seeds) > MAX_RUN_EPISODES:
            raise ValueError(f"a run plays at most {MAX_RUN_EPISODES} episodes (rooms x seeds)")
        if getattr(self, "answerer", "model") in ("volunteer", "volunteer_then_model"):
            raise ValueError("a run's questions are answered by a model; volunteers answer episodes started one by one")
        return self

    def room_list(self) -> list[int]:
        return list(range(self.episodes)) if self.episodes is not None else list(self.rooms or [])

    def episode_body(self) -> dict[str, Any]:
        """The body of ``POST /api/episodes`` that each of the run's episodes is created with (without its seed)."""
        run_fields = {"agent", "episodes", "rooms", "seeds", "seed"}
        return {k: v for k, v in self.model_dump(mode="json", exclude_unset=True).items() if k not in run_fields} | {
            "env": self.env  # type: ignore[attr-defined]
        }


class HouseholdRunCreate(_RunFields, HouseholdEpisodeCreate):
    """A run in the household world."""


class ArmRunCreate(_RunFields, ArmEpisodeCreate):
    """A run on the tabletop arm."""


RunCreate = Annotated[HouseholdRunCreate | ArmRunCreate, Field(discriminator="env")]


class RunProgress(BaseModel):
    total: int
    queued: int
    running: int
    done: int
    failed: int
    cancelled: int


class RunCreated(BaseModel):
    id: str
    status: str
    episodes: int


class RunPublic(BaseModel):
    id: str
    status: Literal["queued", "running", "done", "failed", "cancelled"]
    agent: dict[str, Any]
    """The agent's full configuration, minus secrets."""
    episode: dict[str, Any]
    rooms: list[int]
    seeds: list[int]
    examples_sha256: str | None
    code_version: str
    error: str | None
    progress: RunProgress
    created_at: datetime
    started_at: datetime | None
    ended_at: datetime | None
    results: dict[str, Any] | None = None
    """When the run is done (or failed): its results (``GET /api/runs/{id}/results``)."""


__all__ = [
    "EpisodeCreate",
    "EpisodeCreated",
    "EpisodePage",
    "EpisodePublic",
    "ErrorBody",
    "ErrorItem",
    "RunCreate",
    "RunCreated",
    "RunPublic",
    "StepRequest",
    "StepResult",
    "TurnPublic",
]
