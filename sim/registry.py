"""The registry of worlds by id, as Gymnasium's ``register``/``make``.

``make("alfworld", variant="ambiguous")`` builds the world with those options, wraps it so that it
takes any turn (``AskingEnv``, with the world's rule-based human model unless another answerer is
given) and limits its turns (``TurnLimit``). ``make_world`` builds the bare world.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from askloop.sim.core import Answerer, AskingEnv, TurnLimit, World
from askloop.sim.errors import AskloopError

DEFAULT_MAX_TURNS = 50

T = TypeVar("T")


class UnknownWorldError(AskloopError, KeyError):
    """No world is registered under that id."""

    def __str__(self) -> str:
        return f"unknown world {self.args[0]!r}; known worlds: {', '.join(sorted(_REGISTRY))}"


@dataclass(frozen=True)
class WorldSpec:
    """How to build a world: ``entry_point`` and ``answerer`` are callables or ``"module:attr"``
    strings (imported on first use, so that registering the arm does not import MuJoCo)."""

    id: str
    entry_point: Callable[..., World] | str
    answerer: Answerer | str

    def make_world(self, **options: Any) -> World:
        return _load(self.entry_point)(**options)

    def default_answerer(self) -> Answerer:
        return _load(self.answerer)


_REGISTRY: dict[str, WorldSpec] = {}


def register(env_id: str, entry_point: Callable[..., World] | str, *, answerer: Answerer | str) -> None:
    """Make a world buildable by ``make(env_id, **options)``; ``answerer`` is its default answerer."""
    _REGISTRY[env_id] = WorldSpec(env_id, entry_point, answerer)


def spec(env_id: str) -> WorldSpec:
    if env_id not in _REGISTRY:
        raise UnknownWorldError(env_id)
    return _REGISTRY[env_id]


def world_ids() -> list[str]:
    return sorted(_REGISTRY)


def make_world(env_id: str, **options: Any) -> World:
    """The bare world (no turn grammar, no limit), e.g. for a viewer that replays its motion."""
    return spec(env_id).make_world(**options)


def make(
    env_id: str, *, max_turns: int = DEFAULT_MAX_TURNS, answerer: Answerer | None = None, **options: Any
) -> TurnLimit:
    """The world ``env_id`` built with ``options``, taking any turn, truncated after ``max_turns`` turns.

    Raises ``UnknownWorldError`` for an unknown id and ``ValueError`` for options that describe
    no playable world (the message says why).
    """
    world_spec = spec(env_id)
    world = world_spec.make_world(**options)
    return TurnLimit(AskingEnv(world, answerer or world_spec.default_answerer()), max_turns)


def _load(target: T | str) -> T:
    """``target`` itself, or what its ``"module:attr"`` string names."""
    if not isinstance(target, str):
        return target
    module, _, attribute = target.partition(":")
    loaded: T = getattr(importlib.import_module(module), attribute)
    return loaded


register("alfworld", "askloop.sim.household.world:make_household_world", answerer="askloop.sim.household.human:answer")
register("arm", "askloop.sim.arm.world:ArmWorld", answerer="askloop.sim.arm.human:answer")
register("open", "askloop.sim.open_world:OpenWorld", answerer="askloop.sim.open_world:no_answerer")
