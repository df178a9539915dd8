"""What every askloop world shares: the turn grammar, the world protocol and the wrappers.

An agent's turn is one line of text. ``think: ...`` is a thought (answered ``OK.``), ``ask: ...``
is a question for the answerer, anything else is an action for the world. Worlds only ever see
actions; thoughts and questions are handled by ``AskingEnv``, so every world speaks the same
grammar. ``TurnLimit`` truncates an episode after a number of turns, as Gymnasium's ``TimeLimit``.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, Literal, Protocol

TurnKind = Literal["think", "ask", "act"]

THOUGHT_REPLY = "OK."

Transition = tuple[str, float, bool, bool, dict[str, Any]]
"""What a step returns: the observation, reward, terminated, truncated and info (Gymnasium's order)."""


def classify(text: str) -> tuple[TurnKind, str]:
    """Split an agent's turn into its kind and its body (the text after ``think:``/``ask:``)."""
    stripped = text.strip()
    lowered = stripped.lower()
    for kind in ("think", "ask"):
        if lowered.startswith(kind + ":"):
            return kind, stripped[len(kind) + 1 :].strip()
    return "act", stripped


class World(Protocol):
    """A Gymnasium-style world that takes actions as text.

    ``info`` carries ``won``, ``admissible_commands`` (where the world has them) and
    ``privileged``: the facts only answerers may read, as the text a person or an LLM would read
    (never shown to an agent).
    """

    task: str

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[str, dict[str, Any]]: ...

    def step(self, action: str) -> Transition: ...

    def refuse_question(self, question: str) -> str | None:
        """The observation refusing this question, or None when it may go to the answerer."""
        ...


class Answerer(Protocol):
    """Answers an agent's question from the privileged facts (``info["privileged"]``): a rule-based
    human model, an LLM or a person."""

    def __call__(self, question: str, facts: str) -> str: ...


class Env(Protocol):
    """A world behind its wrappers: ``step`` takes any turn."""

    @property
    def world(self) -> World: ...

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[str, dict[str, Any]]: ...

    def step(self, text: str) -> Transition: ...


class AskingEnv:
    """Wraps a world so that ``step`` takes any turn: thoughts, questions and actions.

    Questions go to ``answerer`` with the world's privileged facts, unless the world refuses
    them; ``info["kind"]`` is the turn's kind and ``info["actor"]`` says whether the reply came
    from the ``env`` or the ``answerer``.
    """

    def __init__(self, world: World, answerer: Answerer) -> None:
        self.world = world
        self.answerer = answerer
        self.info: dict[str, Any] = {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[str, dict[str, Any]]:
        observation, self.info = self.world.reset(seed=seed, options=options)
        return observation, self.info

    def step(self, text: str) -> Transition:
        kind, body = classify(text)
        actor = "env"
        if kind == "act":
            observation, reward, terminated, truncated, self.info = self.world.step(body)
        else:
            observation, reward, terminated, truncated = THOUGHT_REPLY, 0.0, False, False
            if kind == "ask":
                refusal = self.world.refuse_question(body)
                observation = refusal if refusal is not None else self.answerer(body, self.info["privileged"])
                actor = "env" if refusal is not None else "answerer"
        return observation, reward, terminated, truncated, {**self.info, "kind": kind, "actor": actor}


class TurnLimit:
    """Truncates an episode once ``max_turns`` turns are taken (every turn counts, thoughts and
    questions too, as the paper's episode lengths do); ``turns`` is how many were taken."""

    def __init__(self, env: Env, max_turns: int) -> None:
        self.env = env
        self.max_turns = max_turns
        self.turns = 0

    @property
    def world(self) -> World:
        return self.env.world

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[str, dict[str, Any]]:
        self.turns = 0
        return self.env.reset(seed=seed, options=options)

    def step(self, text: str) -> Transition:
        observation, reward, terminated, truncated, info = self.env.step(text)
        self.turns += 1
        truncated = truncated or (not terminated and self.turns >= self.max_turns)
        return observation, reward, terminated, truncated, info


def replaying(answers: Iterable[str], then: Answerer) -> Answerer:
    """An answerer that gives the stored ``answers`` in order, then asks ``then`` (to rebuild an
    episode from its stored turns without asking its questions again)."""
    stored = iter(answers)

    def answer(question: str, facts: str) -> str:
        replayed = next(stored, None)
        return replayed if replayed is not None else then(question, facts)

    return answer
