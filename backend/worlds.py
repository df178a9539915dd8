"""The worlds an episode can run in, by name, with the options each accepts.

``EpisodeCreate`` is the body of ``POST /api/episodes``: its ``env`` field picks the options
model, and ``build_world`` turns the options into a ``sim`` world.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, StringConstraints, model_validator

from askloop.sim.core import World
from askloop.sim.household.layout import NAME, TASK_TYPES, Layout

TaskType = Literal[TASK_TYPES]  # type: ignore[valid-type]
Name = Annotated[str, StringConstraints(pattern=f"^{NAME.pattern}$")]
TypeName = Annotated[str, StringConstraints(pattern="^[a-z]+$")]
Text = Annotated[str, StringConstraints(max_length=1000, pattern="^[^\x00]*$")]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class ReceptacleIn(_Strict):
    name: Name
    openable: bool = False
    open: bool = False
    location: Text | None = Field(None, description="Receptacles with the same location stand at one spot.")


class ObjectIn(_Strict):
    model_config = ConfigDict(extra="forbid", strict=True, populate_by_name=True)

    name: Name
    in_: Name = Field(alias="in")
    pickupable: bool | None = None
    cleanable: bool | None = None
    heatable: bool | None = None
    coolable: bool | None = None
    sliceable: bool | None = None
    receptacle_object: bool | None = None


class ToggleIn(_Strict):
    model_config = ConfigDict(extra="forbid", strict=True, populate_by_name=True)

    name: Name
    in_: Name = Field(alias="in")
    toggled: bool = Field(False, description="The lamp starts switched on.")


class TaskIn(_Strict):
    type: TaskType
    object: TypeName
    target: TypeName | None = None
    lamp: TypeName | None = None
    text: Text | None = Field(None, description="The goal sentence; one of ALFWorld's templates if omitted.")


class LayoutIn(_Strict):
    """A room as JSON (see the README): checked for shape here, for sense by ``sim.household.layout``."""

    receptacles: list[ReceptacleIn] = Field(min_length=1, max_length=500)
    objects: list[ObjectIn] = Field(default_factory=list, max_length=2000)
    toggles: list[ToggleIn] = Field(default_factory=list, max_length=50)
    task: TaskIn
    wanted: list[Name] = Field(default_factory=list, max_length=10)
    next_tasks: list[TaskIn] = Field(default_factory=list, max_length=100)
    start: Name | None = None
    can_contain: dict[TypeName, list[TypeName]] | None = Field(None, max_length=100)
    scene: Literal["kitchen", "bathroom", "bedroom", "livingroom"] | None = None

    def to_layout(self) -> Layout:
        return Layout.from_dict(self.model_dump(by_alias=True, exclude_none=True))


class InvalidWorldError(ValueError):
    """The options are well-formed but describe no playable world; the message says why."""


class _Common(BaseModel):
    model_config = ConfigDict(extra="forbid")

    seed: int | None = Field(None, ge=0, le=2**31 - 1, strict=True, description="Same seed, same episode; random if omitted.")
    answerer: Literal["model", "volunteer", "volunteer_then_model"] = Field(
        "model",
        description="Who answers questions: the human model, a volunteer, or a volunteer and the human model after "
        "``answer_timeout_s`` seconds.",
    )
    answer_timeout_s: float = Field(
        60.0, gt=0, le=86_400, strict=True, description="With ``volunteer_then_model``: seconds before the human model answers."
    )
    agent: str | None = Field(None, max_length=64, pattern="^[^\x00]*$", description="Name of the agent driving the episode.")
    max_steps: int = Field(50, ge=1, le=10_000, description="Turns (thoughts, questions and actions) before truncation.")

    @model_validator(mode="after")
    def _timeout_only_with_fallback(self) -> Self:
        if "answer_timeout_s" in self.model_fields_set and self.answerer != "volunteer_then_model":
            raise ValueError('answer_timeout_s applies only to "answerer": "volunteer_then_model"')
        return self

    def settings(self) -> dict[str, Any]:
        """The options stored with the episode (enough to rebuild the world; the answerer is stored beside them)."""
        excluded = {"seed", "answerer", "agent"} | ({"answer_timeout_s"} if self.answerer != "volunteer_then_model" else set())
        return self.model_dump(exclude=excluded, exclude_none=True)


class GameFile(BaseModel):
    """The game.tw-pddl file's JSON (its other keys are ignored)."""

    pddl_problem: str = Field(max_length=2_000_000, pattern="^[^\x00]*$")
    pddl_domain: str | None = Field(None, max_length=2_000_000, pattern="^[^\x00]*$")
    grammar: str | None = Field(None, max_length=2_000_000, pattern="^[^\x00]*$")


class AlfworldGame(BaseModel):
    model_config = ConfigDict(extra="forbid")

    game: GameFile = Field(description="The game.tw-pddl file's JSON.")
    traj_data: dict[str, Any] | None = Field(None, description="The traj_data.json beside it.")


class HouseholdEpisodeCreate(_Common):
    """A household episode: a generated room (from ``seed`` and ``split``), a ``layout``, or an ALFWorld game."""

    env: Literal["alfworld"]
    dialect: Literal["paper", "alfworld-0.4"] = "paper"
    variant: Literal["standard", "ambiguous", "multiround"] = "standard"
    split: Literal["train", "id", "ood"] = "train"
    task_types: list[TaskType] | None = Field(None, min_length=1)
    layout: LayoutIn | None = None
    alfworld_game: AlfworldGame | None = None

    def build_world(self) -> World:
        from askloop.sim.household.world import HouseholdWorld

        if self.layout is not None and self.alfworld_game is not None:
            raise InvalidWorldError("give either a layout or an alfworld_game, not both")
        layout = None
        if self.layout is not None:
            layout = self.layout.to_layout()
        elif self.alfworld_game is not None:
            layout = _load_game(self.alfworld_game)
        return HouseholdWorld(
            dialect=self.dialect,
            variant=self.variant,
            layout=layout,
            split=self.split,
            task_types=tuple(self.task_types) if self.task_types else None,
        )

    def public_settings(self) -> dict[str, Any]:
        settings = self.settings()
        for private in ("layout", "alfworld_game"):
            if settings.pop(private, None) is not None:
                settings["room"] = private
        return settings


class ArmEpisodeCreate(_Common):
    """A tabletop-arm episode: one of the paper's three tasks with its parameters."""

    env: Literal["arm"]
    task: Literal["task1", "task2", "task3"] = "task1"
    params: dict[Literal["x", "y"], Annotated[int, Field(strict=True)]] = Field(
        default_factory=dict, description="x: red blocks; y: bases."
    )
    pace: Literal["fast", "realtime"] = "fast"

    def build_world(self) -> World:
        from askloop.sim.arm import ArmWorld

        return ArmWorld(task=self.task, params=self.params)

    def public_settings(self) -> dict[str, Any]:
        return self.settings()


def _load_game(game: AlfworldGame) -> Layout:
    from askloop.sim.household.alfworld_import import load_alfworld_game

    try:
        data = load_alfworld_game(game.game.model_dump(exclude_none=True), game.traj_data)
    except (ValueError, TypeError, KeyError, AttributeError, RecursionError) as error:
        raise InvalidWorldError(f"alfworld_game: {error}") from None
    return Layout.from_dict(data)


EpisodeCreate = Annotated[HouseholdEpisodeCreate | ArmEpisodeCreate, Field(discriminator="env")]
ENV_MODELS: dict[str, type[HouseholdEpisodeCreate] | type[ArmEpisodeCreate]] = {
    "alfworld": HouseholdEpisodeCreate,
    "arm": ArmEpisodeCreate,
}


def options_for(env: str, settings: dict[str, Any], answerer: str = "model") -> HouseholdEpisodeCreate | ArmEpisodeCreate:
    """The options of a stored episode, to rebuild its world."""
    return ENV_MODELS[env].model_validate({"env": env, "answerer": answerer, **settings})
