"""The agent protocol and the registry of agents by name.

An agent sees only what a person at the keyboard would: the observations (including answers to
its questions). It never sees a world's privileged facts.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import sys
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from askloop.agents.llm_calls import CallRecord
from askloop.sim.errors import AskloopError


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
ENTRY_POINT_GROUP = "askloop.agents"
"""The entry-point group of installed agents: a distribution's ``[project.entry-points."askloop.agents"]`` table names
each agent and its class (``fetcher = "my_package.agents:Fetcher"``), found by name like a registered one."""


class UnknownAgentError(AskloopError, KeyError):
    """No agent is registered or installed under that name."""

    def __str__(self) -> str:
        return f"unknown agent {self.args[0]!r}; known agents: {', '.join(agent_names())}"


class AgentWorldError(AskloopError, ValueError):
    """The agent does not play that world."""


def register(name: str, *, worlds: tuple[str, ...] | None = None) -> Callable[[AgentFactory], AgentFactory]:
    """Class decorator: make an agent constructible by name; ``worlds`` are the world ids it plays (None: any)."""

    def decorate(factory: AgentFactory) -> AgentFactory:
        _REGISTRY[name] = factory
        _WORLDS[name] = worlds
        return factory

    return decorate


def _factory(name: str) -> AgentFactory:
    """The agent registered as ``name``, else the installed one of that name (loaded and registered on first use)."""
    if name not in _REGISTRY:
        installed = entry_points(group=ENTRY_POINT_GROUP, name=name)
        if not installed:
            raise UnknownAgentError(name)
        factory = next(iter(installed)).load()
        registered = _registered_name(factory)  # its module may have registered it, with the worlds it plays
        register(name, worlds=_WORLDS[registered] if registered else None)(factory)
    return _REGISTRY[name]


def _registered_name(factory: object) -> str | None:
    return next((name for name, known in _REGISTRY.items() if known is factory), None)


def load_agent_class(spec: str) -> str:
    """Register the class ``spec`` names, ``module:Class`` (a module importable from the current directory) or
    ``path/to/file.py:Class``, and return its name in the registry: the one it registered itself under, else
    ``module:Class``. Only for the command line: a server never imports what a caller names."""
    where, _, attribute = spec.rpartition(":")
    if not where or not attribute.isidentifier():
        raise ValueError(f"agent {spec!r}: expected module:Class or path/to/file.py:Class")
    if where.endswith(".py"):
        path = Path(where)
        module_spec = importlib.util.spec_from_file_location(path.stem, path)
        if not path.is_file() or module_spec is None or module_spec.loader is None:
            raise ValueError(f"agent {spec!r}: there is no file {where}")
        module = importlib.util.module_from_spec(module_spec)
        sys.modules[path.stem] = module
        module_spec.loader.exec_module(module)
    else:
        if "" not in sys.path:  # as ``python -m`` does: a module beside the caller
            sys.path.insert(0, "")
        try:
            module = importlib.import_module(where)
        except ModuleNotFoundError as error:
            raise ValueError(f"agent {spec!r}: {error}") from None
    factory = getattr(module, attribute, None)
    if not callable(factory):
        raise ValueError(f"agent {spec!r}: {where} has no class {attribute}")
    if registered := _registered_name(factory):
        return registered
    name = f"{module.__name__.rpartition('.')[2]}:{attribute}"
    register(name)(factory)
    return name


def agent_options(name: str) -> list[str] | None:
    """The options (keyword arguments) agent ``name`` takes: its constructor's named ones, and the ``keyword_options``
    that a constructor taking ``**options`` lists (an LLM agent's endpoint options); None if it takes any."""
    factory = _factory(name)
    parameters = inspect.signature(factory).parameters.values()
    named = [p.name for p in parameters if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
    if any(p.kind is p.VAR_KEYWORD for p in parameters):
        more = getattr(factory, "keyword_options", None)
        return None if more is None else named + [option for option in more if option not in named]
    return named


def make_agent(name: str, **config: Any) -> Agent:
    """The agent ``name`` built with ``config`` (its constructor's keyword arguments); an option it does not take is
    refused with the list of those it does."""
    factory = _factory(name)
    takes = agent_options(name)
    if takes is not None and (unknown := sorted(set(config) - set(takes))):
        options = f"its options are {', '.join(takes)}" if takes else "it takes no options"
        raise ValueError(f"agent {name!r} takes no option {', '.join(unknown)}; {options}")
    try:
        inspect.signature(factory).bind(**config)
    except TypeError as error:
        raise ValueError(f"agent {name!r}: {error}") from None
    return factory(**config)


def episode_config(name: str, **settings: Any) -> dict[str, Any]:
    """Of an episode's ``settings`` (``env``, ``variant``, ``max_steps``), those agent ``name`` takes as options."""
    parameters = inspect.signature(_factory(name)).parameters
    return {key: value for key, value in settings.items() if key in parameters}


def recorded_config(agent: Agent) -> dict[str, Any] | None:
    """What an agent records of its configuration (an LLM agent's ``config()``, minus secrets); None if nothing."""
    config = getattr(agent, "config", None)
    return config() if callable(config) else None


def calls_behind_last_turn(agent: Agent) -> list[CallRecord]:
    """The model calls that produced the agent's last turn; none for an agent without a model."""
    return list(getattr(agent, "last_calls", None) or ())


def agent_names() -> list[str]:
    """The registered agents and the installed ones."""
    return sorted({*_REGISTRY, *(entry.name for entry in entry_points(group=ENTRY_POINT_GROUP))})


def check_plays(name: str, env_id: str) -> None:
    """Raise ``AgentWorldError`` (or ``UnknownAgentError``) unless agent ``name`` plays world ``env_id``."""
    _factory(name)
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
