"""The open world (``"open"``): the real world, seen and acted in by a person, as in the paper's real-world study.

The agent's task is an instruction ("I'm leaving my office. Can you help me pack up?"). Its
actions are carried out by the person, and what they see afterwards is the observation: the
world asks its ``observer`` (a callable, like the answerer of questions), which knows nothing of
how the person is reached. The person also answers the agent's questions; there is no rule-based
model of them, so the default observer and answerer refuse to stand in. The world never ends an
episode itself: the person says when the task is done.

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, Protocol

from askloop.sim.core import Transition
from askloop.sim.errors import AskloopError

BRIEFING = "You are the person the agent is helping, in the place itself: answer from what you see and what you want."
MAX_TASK = 2000


class Observer(Protocol):
    """What the person sees once they have carried out ``action`` (None: before the first action)."""

    def __call__(self, action: str | None) -> str: ...


class NoPersonError(AskloopError, RuntimeError):
    """The open world was asked for an observation or an answer with no person to give it."""


def no_observer(action: str | None) -> str:
    raise NoPersonError("the open world needs a person to carry out its actions: give it an observer")


def no_answerer(question: str, facts: str) -> str:
    raise NoPersonError("the open world has no model of the person: a person answers its questions")


class OpenWorld:
    """The instruction is the task; every action's observation comes from ``observer``."""

    def __init__(self, task: str, observer: Observer = no_observer) -> None:
        if not task.strip():
            raise ValueError('the open world needs an instruction (task), such as "Can you help me pack up?"')
        if len(task) > MAX_TASK:
            raise ValueError(f"the instruction is over {MAX_TASK} characters")
        self.task = task
        self.observer = observer

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[str, dict[str, Any]]:
        return self.observer(None), self._info()

    def step(self, action: str) -> Transition:
        return self.observer(action), 0.0, False, False, self._info()

    def refuse_question(self, question: str) -> str | None:
        return None

    def _info(self) -> dict[str, Any]:
        return {"won": False, "admissible_commands": [], "privileged": BRIEFING}


def first_observation(task: str, seen: str) -> str:
    """What an agent reads first in the open world, in the paper's form: the instruction, then what the person sees."""
    return f"Instruction: {task} Observation: {seen}"


def replaying_observations(observations: Iterable[str], then: Observer) -> Observer:
    """An observer that gives the stored ``observations`` in order (the first one at reset), then asks ``then``."""
    stored = iter(observations)

    def observe(action: str | None) -> str:
        replayed = next(stored, None)
        return replayed if replayed is not None else then(action)

    return observe
