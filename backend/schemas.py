"""Request and response bodies of the REST API. ORM rows are never returned raw."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from askloop.backend.core.numbers import JsonInt
from askloop.backend.worlds import ArmEpisodeCreate, EpisodeCreate, HouseholdEpisodeCreate, secret_key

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


MAX_CALLS_PER_TURN = 16
MAX_PROMPT_ITEMS = 2_000
MAX_PROMPT_TEXT = 2_000_000


class TextPart(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    type: Literal["text"]
    text: Annotated[str, Field(max_length=MAX_PROMPT_TEXT)]


class ImageURL(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    url: str = Field(
        max_length=2000,
        description="The photo's stand-in (type, size and SHA-256; the photo is stored with its observation), "
        "never the photo's bytes.",
    )

    @field_validator("url")
    @classmethod
    def _no_bytes(cls, url: str) -> str:
        if url.startswith("data:"):
            raise ValueError("a photo is recorded by its stand-in (llm_client.stand_in), not as a data: URL")
        return url


class ImagePart(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    type: Literal["image_url"]
    image_url: ImageURL


class ChatMessage(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    role: Annotated[str, Field(min_length=1, max_length=32, pattern="^[a-z_]+$")]
    content: (
        Annotated[str, Field(max_length=MAX_PROMPT_TEXT)]
        | Annotated[list[Annotated[TextPart | ImagePart, Field(discriminator="type")]], Field(max_length=64)]
    ) = Field(description="Text, or parts: text and images (an open world's photos, sent to a vision model).")


class LLMCallIn(BaseModel):
    """One model call behind a turn, as the agent's client recorded it (``CallRecord.as_dict()``)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    kind: Literal["chat", "completions"]
    role: Literal["agent", "captioner"] = Field(
        "agent", description="The agent's own call, or its captioner's (a photo's caption, in the open world)."
    )
    request: dict[str, Any] = Field(description="Everything sent but the prompt: model, temperature, seed, stop...")
    prompt: (
        Annotated[list[ChatMessage], Field(max_length=MAX_PROMPT_ITEMS)]
        | Annotated[list[Annotated[str, Field(max_length=MAX_PROMPT_TEXT)]], Field(max_length=MAX_PROMPT_ITEMS)]
    ) = Field(description="Exactly what the model was given: chat messages, or completion prompts.")
    reply: Annotated[str, Field(max_length=MAX_PROMPT_TEXT)] = ""
    tokens_in: Annotated[JsonInt, Field(ge=0, le=2**31 - 1)] | None = None
    tokens_out: Annotated[JsonInt, Field(ge=0, le=2**31 - 1)] | None = None
    latency_s: Annotated[float, Field(ge=0, le=86_400)] = 0.0
    retries: Annotated[JsonInt, Field(ge=0, le=1_000)] = 0
    errors: Annotated[list[Annotated[str, Field(max_length=2_000)]], Field(max_length=100)] = []

    @field_validator("request")
    @classmethod
    def _no_secrets(cls, request: dict[str, Any]) -> dict[str, Any]:
        secret = secret_key(request)
        if secret is not None:
            raise ValueError(f"the request holds {secret!r}: an API key is never stored")
        return request

    def as_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json")


class StepRequest(BaseModel):
    """One turn of the agent: ``think: ...``, ``ask: ...`` or an action, on one line."""

    model_config = ConfigDict(extra="forbid")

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


class LLMCallPublic(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    number: int = Field(description="The call's place among the turn's calls, from 0.")
    role: Literal["agent", "captioner", "answerer"] = Field(
        description="The agent's call, its captioner's (a photo's caption), or the LLM human model's."
    )
    kind: str = Field(description="``chat`` or ``completions`` (likelihood scoring).")
    request: dict[str, Any]
    prompt: list[Any] = Field(description="Exactly what the model was given: chat messages, or completion prompts.")
    reply: str
    tokens_in: int | None
    tokens_out: int | None
    latency_s: float
    retries: int
    errors: list[str] = Field(description="The failures that were retried, in order.")
    created_at: datetime


class TurnLLMCalls(BaseModel):
    """The model calls behind one turn: its exact prompts and replies, tokens, latency and retries."""

    index: int
    calls: list[LLMCallPublic]
    tokens_in: int = Field(description="Over the turn's calls (those that report it).")
    tokens_out: int
    latency_s: float
    retries: int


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


# -- evaluation runs --------------------------------------------------------------------------

MAX_RUN_EPISODES = 100_000
RunSeed = Annotated[JsonInt, Field(ge=0, le=2**31 - 1)]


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
    rooms: list[RunSeed] | None = Field(None, min_length=1, max_length=MAX_RUN_EPISODES, description="The world seeds.")
    seeds: list[RunSeed] = Field(
        default_factory=lambda: [0], min_length=1, max_length=100, description="The agent's seeds; each room per seed."
    )

    @model_validator(mode="after")
    def _rooms_once(self) -> _RunFields:
        fields = self.model_fields_set
        if "seed" in fields:
            raise ValueError("a run plays many rooms: give episodes (rooms 0 .. n - 1) or rooms, and seeds, not seed")
        if "agent_config" in fields:
            raise ValueError("a run records its agent's configuration itself (from agent): leave out agent_config")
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


class RunSettingsPublic(BaseModel):
    """What a run was made of and with: read from the stored run (``RunSettingsPublic.of(run)``)."""

    model_config = ConfigDict(from_attributes=True)

    episode: dict[str, Any]
    """The body each of the run's episodes was created with, minus its seed."""
    rooms: list[int]
    seeds: list[int]
    examples_sha256: str | None
    code_version: str
    error: str | None

    @classmethod
    def of(cls, run: object) -> dict[str, Any]:
        """The settings of a stored run, as fields for a model built on this one."""
        return dict(cls.model_validate(run))


class RunPublic(RunSettingsPublic):
    id: str
    status: Literal["queued", "running", "done", "failed", "cancelled"]
    agent: dict[str, Any]
    """The agent's full configuration, minus secrets."""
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
    "LLMCallIn",
    "LLMCallPublic",
    "RunCreate",
    "RunCreated",
    "RunPublic",
    "StepRequest",
    "StepResult",
    "TurnLLMCalls",
    "TurnPublic",
]
