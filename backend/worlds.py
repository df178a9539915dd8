"""The worlds an episode can run in, by name, with the options each accepts.

``EpisodeCreate`` is the body of ``POST /api/episodes``: its ``env`` field picks the options
model, and ``build_world`` turns the options into a ``sim`` world.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from sim.core import World
from sim.household.layout import TASK_TYPES, Layout

TaskType = Literal[TASK_TYPES]  # type: ignore[valid-type]


class InvalidWorldError(ValueError):
    """The options are well-formed but describe no playable world; the message says why."""


class _Common(BaseModel):
    model_config = ConfigDict(extra="forbid")

    seed: int | None = Field(None, ge=0, le=2**31 - 1, description="Same seed, same episode; random if omitted.")
    answerer: Literal["model"] = Field("model", description="Who answers questions: the human model.")
    agent: str | None = Field(None, max_length=64, description="Name of the agent driving the episode, for the record.")
    max_steps: int = Field(50, ge=1, le=10_000, description="Turns (thoughts, questions and actions) before truncation.")

    def settings(self) -> dict[str, Any]:
        """The options stored with the episode (enough to rebuild the world)."""
        return self.model_dump(exclude={"seed", "answerer", "agent"}, exclude_none=True)


class AlfworldGame(BaseModel):
    game: dict[str, Any] = Field(description="The game.tw-pddl file's JSON.")
    traj_data: dict[str, Any] | None = Field(None, description="The traj_data.json beside it.")


class HouseholdEpisodeCreate(_Common):
    """A household episode: a generated room (from ``seed`` and ``split``), a ``layout``, or an ALFWorld game."""

    env: Literal["alfworld"]
    dialect: Literal["paper", "alfworld-0.4"] = "paper"
    variant: Literal["standard", "ambiguous", "multiround"] = "standard"
    split: Literal["train", "id", "ood"] = "train"
    task_types: list[TaskType] | None = Field(None, min_length=1)
    layout: dict[str, Any] | None = None
    alfworld_game: AlfworldGame | None = None

    def build_world(self) -> World:
        from sim.household.world import HouseholdWorld

        if self.layout is not None and self.alfworld_game is not None:
            raise InvalidWorldError("give either a layout or an alfworld_game, not both")
        layout = None
        if self.layout is not None:
            layout = Layout.from_dict(self.layout)
        elif self.alfworld_game is not None:
            from sim.household.alfworld_import import load_alfworld_game

            layout = Layout.from_dict(load_alfworld_game(self.alfworld_game.game, self.alfworld_game.traj_data))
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
    params: dict[str, int] = Field(default_factory=dict, description="x: red blocks; y: bases.")
    pace: Literal["fast", "realtime"] = "fast"

    def build_world(self) -> World:
        from sim.arm import ArmWorld

        return ArmWorld(task=self.task, params=self.params)

    def public_settings(self) -> dict[str, Any]:
        return self.settings()


EpisodeCreate = Annotated[HouseholdEpisodeCreate | ArmEpisodeCreate, Field(discriminator="env")]
ENV_MODELS: dict[str, type[HouseholdEpisodeCreate] | type[ArmEpisodeCreate]] = {
    "alfworld": HouseholdEpisodeCreate,
    "arm": ArmEpisodeCreate,
}


def options_for(env: str, settings: dict[str, Any]) -> HouseholdEpisodeCreate | ArmEpisodeCreate:
    """The options of a stored episode, to rebuild its world."""
    return ENV_MODELS[env].model_validate({"env": env, **settings})
