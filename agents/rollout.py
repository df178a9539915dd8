"""The one rollout loop: an agent plays an episode to its end.

The episode is anything with a first ``observation`` and ``step(text)`` (``Episode``): a sim env
(``EnvEpisode``), the backend's stored episodes (``askloop.backend.services.evaluation``), or a REST client
(``askloop.agents.rest_episode``). An episode whose observations come with photos (the open world)
``ShowsPhotos``: the loop asks it for the photos of the observation an agent that ``sees_photos``
is about to act on, and passes their bytes to ``act``; the episode fetches them from wherever it
keeps them (over REST, from the step result's ``photo`` URL).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

from askloop.agents.base import Agent, CommandChooser, Photo, PhotoViewer
from askloop.sim.core import Env


class StepLike(Protocol):
    """What the loop reads of a step (the backend's ``StepResult`` has these and more)."""

    @property
    def kind(self) -> str: ...

    @property
    def observation(self) -> str: ...

    @property
    def reward(self) -> float: ...

    @property
    def done(self) -> bool: ...

    @property
    def won(self) -> bool: ...

    @property
    def admissible_commands(self) -> list[str]: ...


class Episode(Protocol):
    """An episode being played: its first observation and admissible commands, and one turn at a time."""

    @property
    def observation(self) -> str: ...

    @property
    def admissible_commands(self) -> list[str]: ...

    def step(self, text: str) -> StepLike: ...


@runtime_checkable
class ShowsPhotos(Protocol):
    """An ``Episode`` whose observations may come with photos."""

    def photos(self, step: StepLike | None) -> list[Photo]:
        """The photos that came with ``step``'s observation (None: with the first observation)."""
        ...


def _admissible_commands(info: dict[str, Any]) -> list[str]:
    return list(info.get("admissible_commands", []))


@dataclass(frozen=True)
class Step:
    kind: str
    observation: str
    reward: float
    done: bool
    won: bool
    info: dict[str, Any] = field(default_factory=dict, repr=False)

    @property
    def admissible_commands(self) -> list[str]:
        return _admissible_commands(self.info)


class EnvEpisode:
    """A sim env (``askloop.sim.make(...)``) reset with ``seed``, as an ``Episode``."""

    def __init__(self, env: Env, seed: int | None = None) -> None:
        self.env = env
        self.observation, self.info = env.reset(seed=seed)

    @property
    def admissible_commands(self) -> list[str]:
        return _admissible_commands(self.info)

    def step(self, text: str) -> Step:
        observation, reward, terminated, truncated, self.info = self.env.step(text)
        return Step(
            self.info["kind"], observation, reward, terminated or truncated, bool(self.info.get("won")), self.info
        )


@dataclass(frozen=True)
class Turn:
    """One turn of a rollout: the text sent, its step, and the tag of an interjected turn (None: the agent's)."""

    text: str
    step: StepLike
    tag: str | None = None


@dataclass
class Rollout:
    observation: str
    turns: list[Turn] = field(default_factory=list)

    @property
    def won(self) -> bool:
        return bool(self.turns) and self.turns[-1].step.won

    @property
    def reward(self) -> float:
        return sum(turn.step.reward for turn in self.turns)

    def count(self, kind: str) -> int:
        return sum(turn.step.kind == kind for turn in self.turns)


Interjection = Callable[[], Sequence[tuple[str, str]]]


def rollout(agent: Agent, episode: Episode, *, interject: Interjection | None = None) -> Rollout:
    """Play ``episode`` with ``agent`` until it is done.

    ``interject``, called before each of the agent's turns, may return turns to play first, as
    ``(text, tag)`` pairs (the ABA-FT data's noisy actions); the agent does not see their replies.
    An agent that ``chooses_among_commands`` (a ``CommandChooser``) also gets each turn's admissible commands.
    """
    played = Rollout(episode.observation)
    observation, commands = episode.observation, episode.admissible_commands
    seen: StepLike | None = None  # the step whose observation the agent acts on next (None: the first)
    agent.reset(observation)
    while True:
        for text, tag in interject() if interject else ():
            step = episode.step(text)
            played.turns.append(Turn(text, step, tag))
            commands = step.admissible_commands
            if step.done:
                return played
        text = _next_turn(agent, episode, observation, commands, seen)
        step = episode.step(text)
        played.turns.append(Turn(text, step))
        observation, commands, seen = step.observation, step.admissible_commands, step
        if step.done:
            return played


def _next_turn(agent: Agent, episode: Episode, observation: str, commands: list[str], seen: StepLike | None) -> str:
    options: dict[str, Any] = {}
    if isinstance(agent, CommandChooser) and agent.chooses_among_commands:
        options["admissible_commands"] = commands
    if isinstance(agent, PhotoViewer) and agent.sees_photos and isinstance(episode, ShowsPhotos):
        options["photos"] = episode.photos(seen)
    return agent.act(observation, **options)
