"""The agent protocol and the registry of agents by name.

An agent sees only what a person at the keyboard would: the observations (including answers to
its questions). It never sees a world's privileged facts.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from askloop.sim.errors import AskloopError

if TYPE_CHECKING:
    from askloop.agents.llm_client import CallRecord  # not imported at run time: it loads the openai package


class Agent(Protocol):
    """Produces one turn (``think: ...``, ``ask: ...`` or an action) per observation."""

    name: str

    def reset(self, observation: str) -> None:
        """Start an episode from its first observation."""
        ...

    def act(self, observation: str) -> str:
        """The next turn, given the reply to the previous one (the first observation at first)."""
        ...


@runtime_checkable
class CommandChooser(Agent, Protocol):
    """An agent whose ``act`` also takes the admissible commands; the rollout passes them when it
    ``chooses_among_commands`` (the LLM agents scoring them by likelihood)."""

    chooses_among_commands: bool

    def act(self, observation: str, admissible_commands: Sequence[str] | None = None) -> str: ...


@dataclass(frozen=True)
class Photo:
    """A photo that came with an observation (in the open world, a volunteer's, of what they see)."""

    media_type: str
    data: bytes


@runtime_checkable
class PhotoViewer(Agent, Protocol):
    """An agent whose ``act`` also takes the photos that came with the observation; the rollout passes them
    when it ``sees_photos`` (an LLM agent with ``vision`` or a ``captioner``)."""

    sees_photos: bool

    def act(
        self, observation: str, admissible_commands: Sequence[str] | None = None, photos: Sequence[Photo] = ()
    ) -> str: ...


AgentFactory = Callable[..., Agent]
_REGISTRY: dict[str, AgentFactory] = {}
_WORLDS: dict[str, tuple[str, ...] | None] = {}


class UnknownAgentError(AskloopError, KeyError):
    """No agent is registered under that name."""

    def __str__(self) -> str:
        return f"unknown agent {self.args[0]!r}; known agents: {', '.join(sorted(_REGISTRY))}"


class AgentWorldError(AskloopError, ValueError):
    """The agent does not play that world."""


def register(name: str, *, worlds: tuple[str, ...] | None = None) -> Callable[[AgentFactory], AgentFactory]:
    """Class decorator: make an agent constructible by name; ``worlds`` are the world ids it plays (None: any)."""

    def decorate(factory: AgentFactory) -> AgentFactory:
        _REGISTRY[name] = factory
        _WORLDS[name] = worlds
        return factory

    return decorate


def make_agent(name: str, **config: Any) -> Agent:
    """The agent ``name`` built with ``config`` (its constructor's keyword arguments)."""
    if name not in _REGISTRY:
        raise UnknownAgentError(name)
    factory = _REGISTRY[name]
    try:
        inspect.signature(factory).bind(**config)
    except TypeError as error:
        raise ValueError(f"agent {name!r}: {error}") from None
    return factory(**config)


def episode_config(name: str, **settings: Any) -> dict[str, Any]:
    """Of an episode's ``settings`` (``env``, ``variant``, ``max_steps``), those agent ``name`` takes as options."""
    if name not in _REGISTRY:
        raise UnknownAgentError(name)
    parameters = inspect.signature(_REGISTRY[name]).parameters
    return {key: value for key, value in settings.items() if key in parameters}


def recorded_config(agent: Agent) -> dict[str, Any] | None:
    """What an agent records of its configuration (an LLM agent's ``config()``, minus secrets); None if nothing."""
    config = getattr(agent, "config", None)
    return config() if callable(config) else None


def calls_behind_last_turn(agent: Agent) -> list[CallRecord]:
    """The model calls that produced the agent's last turn; none for an agent without a model."""
    return list(getattr(agent, "last_calls", None) or ())


def agent_names() -> list[str]:
    return sorted(_REGISTRY)


def check_plays(name: str, env_id: str) -> None:
    """Raise ``AgentWorldError`` (or ``UnknownAgentError``) unless agent ``name`` plays world ``env_id``."""
    if name not in _REGISTRY:
        raise UnknownAgentError(name)
    worlds = _WORLDS[name]
    if worlds is not None and env_id not in worlds:
        players = sorted(n for n, w in _WORLDS.items() if w is None or env_id in w)
        raise AgentWorldError(
            f"agent {name!r} plays only {', '.join(worlds)}, not {env_id}; agents for {env_id}: {', '.join(players)}"
        )


Script = Generator[str, str, None]


class ScriptedAgent:
    """An agent written as a generator: it yields turns and receives each turn's observation.

    When the script runs out, the agent keeps saying ``think: I am done.``.
    """

    name = "scripted"

    def __init__(self) -> None:
        self._script: Script | None = None
        self._started = False

    def script(self, observation: str) -> Script:
        raise NotImplementedError

    def reset(self, observation: str) -> None:
        self._script = self.script(observation)
        self._started = False

    def act(self, observation: str) -> str:
        assert self._script is not None, "call reset() first"
        try:
            if not self._started:
                self._started = True
                return next(self._script)
            return self._script.send(observation)
        except StopIteration:
            return "think: I am done."
