"""The agent protocol and the registry of agents by name.

An agent sees only what a person at the keyboard would: the observations (including answers to
its questions). It never sees a world's privileged facts.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from typing import Any, Protocol


class Agent(Protocol):
    """Produces one turn (``think: ...``, ``ask: ...`` or an action) per observation."""

    name: str

    def reset(self, observation: str) -> None:
        """Start an episode from its first observation."""
        ...

    def act(self, observation: str) -> str:
        """The next turn, given the reply to the previous one (the first observation at first)."""
        ...


AgentFactory = Callable[..., Agent]
_REGISTRY: dict[str, AgentFactory] = {}


class UnknownAgentError(KeyError):
    """No agent is registered under that name."""

    def __str__(self) -> str:
        return f"unknown agent {self.args[0]!r}; known agents: {', '.join(sorted(_REGISTRY))}"


def register(name: str) -> Callable[[AgentFactory], AgentFactory]:
    """Class decorator: make an agent constructible by name."""

    def decorate(factory: AgentFactory) -> AgentFactory:
        _REGISTRY[name] = factory
        return factory

    return decorate


def make_agent(name: str, **config: Any) -> Agent:
    if name not in _REGISTRY:
        raise UnknownAgentError(name)
    return _REGISTRY[name](**config)


def agent_names() -> list[str]:
    return sorted(_REGISTRY)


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
