"""The request schemas of the worlds an episode can run in; ``askloop.sim.make`` builds them.

``EpisodeCreate`` is the body of ``POST /api/episodes``: its ``env`` field picks the options
model. Every number is strict, like ``seed``: no ``"3"``, no ``3.0``, no ``true``. A household
``layout`` is ``sim.household.layout.LayoutSpec``, the schema the world itself reads.

``"answerer": "llm_model"`` has the LLM human model (``askloop.agents.llm_human``) answer, on the
endpoint ``answerer_llm`` names; ``agent_config`` records the agent's configuration, never a secret.
"""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Discriminator, Field, Tag, field_validator, model_validator
from pydantic.json_schema import JsonDict

from askloop import sim
from askloop.agents.endpoint import Calls, Endpoint, EndpointName
from askloop.backend.core.numbers import INTEGRAL, JsonInt
from askloop.sim.core import Answerer, TurnLimit, World
from askloop.sim.errors import AskloopError
from askloop.sim.household.layout import LayoutSpec, TaskType
from askloop.sim.open_world import MAX_TASK
from askloop.sim.registry import DEFAULT_MAX_TURNS

if TYPE_CHECKING:
    from askloop.agents.llm_human import LLMHumanModel

MAX_AGENT_CONFIG_BYTES = 64_000
SECRET_KEYS = frozenset({"api_key", "apikey", "key", "token", "password", "secret", "authorization"})
"""Keys an agent's configuration may not carry: it names the key's environment variable (``api_key_env``) instead."""


class AnswererSampling(BaseModel):
    """How the LLM human model samples its answers."""

    model_config = ConfigDict(extra="forbid", strict=True, frozen=True)

    k: Annotated[int, Field(ge=0, le=10), *INTEGRAL] | None = Field(
        None, description="In-context examples; the paper's by default."
    )
    temperature: float = Field(0.0, ge=0, le=2)
    seed: Annotated[int, Field(ge=0, le=2**53 - 1), *INTEGRAL] | None = Field(
        None, description="Sent to the endpoint; up to 2**53 - 1, the integers a JSON number holds exactly."
    )
    max_tokens: JsonInt = Field(120, ge=1, le=4096)


class AnswererLLM(AnswererSampling, Endpoint):
    """The endpoint (``Endpoint``: the key by its variable's name) and sampling of the LLM human model
    (``"answerer": "llm_model"``); only the researcher gives a ``base_url`` (an evaluator names a registered endpoint,
    ``NamedAnswererLLM``).

    Its in-context examples are the shipped ones (the server never reads a file a caller names).
    """


class NamedAnswererLLM(AnswererSampling, Calls):
    """The LLM human model on an endpoint the researcher registered, by its name; the server puts the endpoint's
    ``base_url``, ``model`` and ``api_key_env`` in its place (``services.endpoints``)."""

    endpoint: EndpointName


def _names_endpoint(value: Any) -> str:
    named = isinstance(value, NamedAnswererLLM) or (isinstance(value, dict) and "endpoint" in value)
    return "named" if named else "direct"


AnswererEndpoint = Annotated[
    Annotated[AnswererLLM, Tag("direct")] | Annotated[NamedAnswererLLM, Tag("named")],
    Discriminator(_names_endpoint),
]


class InvalidWorldError(AskloopError, ValueError):
    status = 422
    """The options are well-formed but describe no playable world; the message says why."""


# The bodies /docs fills in for "Try it out" (the first of a list of examples), each one that the server accepts as
# it stands. Swagger UI picks one of a oneOf's schemas at random, so a body that is a choice of worlds has its own.
HOUSEHOLD_EXAMPLE: JsonDict = {"env": "alfworld", "variant": "standard", "split": "train", "seed": 7}
ARM_EXAMPLE: JsonDict = {"env": "arm", "task": "task1", "params": {"x": 2}, "seed": 3}
OPEN_EXAMPLE: JsonDict = {"env": "open", "task": "I'm leaving my office. Can you help me pack up?"}


class _Common(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    env: str
    seed: Annotated[int, Field(ge=0, le=2**31 - 1), *INTEGRAL] | None = Field(
        None, description="Same seed, same episode; random if omitted."
    )
    answerer: Literal["model", "llm_model", "volunteer", "volunteer_then_model"] = Field(
        "model",
        description="Who answers questions: the human model, the LLM human model (household only, on "
        "``answerer_llm``), a volunteer, or a volunteer and the human model after ``answer_timeout_s`` seconds.",
    )
    answerer_llm: AnswererEndpoint | None = Field(
        None,
        description='With ``"answerer": "llm_model"``: its endpoint, ``{"endpoint": NAME}`` (one the researcher '
        'registered) or, for the researcher, ``{"base_url": ..., "model": ...}``; and its sampling.',
    )
    answer_timeout_s: JsonInt = Field(
        60, ge=1, le=86_400, description="With ``volunteer_then_model``: seconds before the human model answers."
    )
    agent: str | None = Field(
        None, max_length=64, pattern="^[^\x00]*$", description="Name of the agent driving the episode."
    )
    agent_config: dict[str, Any] | None = Field(
        None,
        description="The agent's configuration as it records it (endpoint, model, temperature, seed, stop, "
        "step limit...), stored with the episode; never a secret: an API key by its variable's name.",
    )
    max_steps: JsonInt = Field(
        DEFAULT_MAX_TURNS, ge=1, le=10_000, description="Turns (thoughts, questions and actions) before truncation."
    )

    @field_validator("agent_config")
    @classmethod
    def _no_secrets_and_small(cls, config: dict[str, Any] | None) -> dict[str, Any] | None:
        if config is None:
            return None
        secret = secret_key(config)
        if secret is not None:
            raise ValueError(
                f"agent_config holds {secret!r}: record the API key's environment variable (api_key_env), never a key"
            )
        if len(json.dumps(config)) > MAX_AGENT_CONFIG_BYTES:
            raise ValueError(f"agent_config is over {MAX_AGENT_CONFIG_BYTES} bytes as JSON")
        return config

    @model_validator(mode="after")
    def _answerer_options(self) -> Self:
        if "answer_timeout_s" in self.model_fields_set and self.answerer != "volunteer_then_model":
            raise ValueError('answer_timeout_s applies only to "answerer": "volunteer_then_model"')
        if self.answerer == "llm_model" and self.answerer_llm is None:
            raise ValueError('"answerer": "llm_model" needs answerer_llm: {"endpoint": NAME} (a registered endpoint)')
        if self.answerer_llm is not None and self.answerer != "llm_model":
            raise ValueError('answerer_llm applies only to "answerer": "llm_model"')
        if self.answerer == "llm_model" and self.env != "alfworld":
            raise ValueError("the LLM human model answers household questions only (its examples are ALFWorld's)")
        return self

    def settings(self) -> dict[str, Any]:
        """The options stored with the episode (enough to rebuild the world; the answerer is stored beside them)."""
        excluded = {"seed", "answerer", "agent", "agent_config"} | (
            {"answer_timeout_s"} if self.answerer != "volunteer_then_model" else set()
        )
        return self.model_dump(exclude=excluded, exclude_none=True)

    def human_model(self) -> LLMHumanModel | None:
        """The LLM human model that answers this episode's questions (``"answerer": "llm_model"``), else None."""
        if self.answerer_llm is None:
            return None
        if isinstance(self.answerer_llm, NamedAnswererLLM):  # the routes put the registered endpoint in its place
            raise InvalidWorldError(f"answerer_llm: the endpoint {self.answerer_llm.endpoint!r} was not looked up")
        from askloop.agents.llm_human import LLMHumanModel

        variant = getattr(self, "variant", "standard")
        try:
            return LLMHumanModel(**self.answerer_llm.model_dump(), variant=variant)
        except ValueError as error:  # its key's variable is not set
            raise InvalidWorldError(f"answerer_llm: {error}") from None

    def world_options(self) -> dict[str, Any]:
        """The keyword arguments of ``askloop.sim.make`` for this world."""
        raise NotImplementedError

    def agent_settings(self) -> dict[str, Any]:
        """The episode's settings an agent may take as options (``askloop.agents.episode_config`` keeps its own)."""
        household = {"variant": "standard", "dialect": "paper"}
        return {
            "env": self.env,
            **{key: getattr(self, key, value) for key, value in household.items()},
            "max_steps": self.max_steps,
        }

    def build_world(self) -> World:
        """The bare world (for viewers that replay an episode)."""
        return sim.make_world(self.env, **self.world_options())

    def make_env(self, answerer: Answerer | None = None, **world: Any) -> TurnLimit:
        """The world taking any turn, with the human model (or ``answerer``), truncated after ``max_steps``.

        ``world``: options of the world that are not stored (the open world's observer)."""
        return sim.make(self.env, max_turns=self.max_steps, answerer=answerer, **self.world_options(), **world)


class GameFile(BaseModel):
    """The game.tw-pddl file's JSON (its other keys are ignored)."""

    model_config = ConfigDict(strict=True)

    pddl_problem: str = Field(max_length=2_000_000, pattern="^[^\x00]*$")
    pddl_domain: str | None = Field(None, max_length=2_000_000, pattern="^[^\x00]*$")
    grammar: str | None = Field(None, max_length=2_000_000, pattern="^[^\x00]*$")


class AlfworldGame(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    game: GameFile = Field(description="The game.tw-pddl file's JSON.")
    traj_data: dict[str, Any] | None = Field(None, description="The traj_data.json beside it.")


class HouseholdEpisodeCreate(_Common):
    """A household episode: a generated room (from ``seed`` and ``split``), a ``layout``, or an ALFWorld game."""

    model_config = ConfigDict(json_schema_extra={"examples": [HOUSEHOLD_EXAMPLE]})
    env: Literal["alfworld"]
    dialect: Literal["paper", "alfworld-0.4"] = "paper"
    variant: Literal["standard", "ambiguous", "multiround"] = "standard"
    split: Literal["train", "id", "ood"] = "train"
    task_types: list[TaskType] | None = Field(None, min_length=1)
    layout: LayoutSpec | None = None
    alfworld_game: AlfworldGame | None = None
    human_facts: Literal["initial", "current"] = Field(
        "initial",
        description="What the human model's privileged text places: the room's initial placement (the paper's), "
        "or where things are now.",
    )

    def world_options(self) -> dict[str, Any]:
        options = self.model_dump(
            include={"dialect", "variant", "split", "task_types", "human_facts"}, exclude_none=True
        )
        if self.layout is not None:
            options["layout"] = self.layout.model_dump(by_alias=True, exclude_none=True)
        if self.alfworld_game is not None:
            options["alfworld_game"] = self.alfworld_game.model_dump(exclude_none=True)
        return options

    def public_settings(self) -> dict[str, Any]:
        settings = self.settings()
        for private in ("layout", "alfworld_game"):
            if settings.pop(private, None) is not None:
                settings["room"] = private
        return settings


class ArmEpisodeCreate(_Common):
    """A tabletop-arm episode: one of the paper's three tasks with its parameters."""

    model_config = ConfigDict(json_schema_extra={"examples": [ARM_EXAMPLE]})
    env: Literal["arm"]
    task: Literal["task1", "task2", "task3"] = "task1"
    params: dict[Literal["x", "y"], JsonInt] = Field(default_factory=dict, description="x: red blocks; y: bases.")
    pace: Literal["fast", "realtime"] = "fast"

    def world_options(self) -> dict[str, Any]:
        return {"task": self.task, "params": self.params}

    def public_settings(self) -> dict[str, Any]:
        return self.settings()


class OpenEpisodeCreate(_Common):
    """An open-world episode: a volunteer carries out the agent's actions in the real world and says what they see."""

    model_config = ConfigDict(json_schema_extra={"examples": [OPEN_EXAMPLE]})
    env: Literal["open"]
    task: str = Field(
        min_length=1,
        max_length=MAX_TASK,
        pattern="^[^\x00]*$",
        description='The instruction, as the person would give it: "I\'m leaving my office. Can you help me pack up?"',
    )
    answerer: Literal["volunteer"] = Field(
        "volunteer", description="Always a volunteer: there is no model of the person."
    )

    def world_options(self) -> dict[str, Any]:
        return {"task": self.task}

    def public_settings(self) -> dict[str, Any]:
        return self.settings()


WorldOptions = HouseholdEpisodeCreate | ArmEpisodeCreate | OpenEpisodeCreate
EpisodeCreate = Annotated[
    WorldOptions, Field(discriminator="env", examples=[HOUSEHOLD_EXAMPLE, ARM_EXAMPLE, OPEN_EXAMPLE])
]
ENV_MODELS: dict[str, type[HouseholdEpisodeCreate] | type[ArmEpisodeCreate] | type[OpenEpisodeCreate]] = {
    "alfworld": HouseholdEpisodeCreate,
    "arm": ArmEpisodeCreate,
    "open": OpenEpisodeCreate,
}


def secret_key(value: Any) -> str | None:
    """The first key named like a secret anywhere in ``value``, or None."""
    if isinstance(value, dict):
        for key, item in value.items():
            if str(key).lower() in SECRET_KEYS:
                return str(key)
            found = secret_key(item)
            if found is not None:
                return found
    elif isinstance(value, list):
        for item in value:
            found = secret_key(item)
            if found is not None:
                return found
    return None
