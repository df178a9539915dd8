"""What every askloop world shares: the turn grammar, the world protocol and the asking wrapper.

An agent's turn is one line of text. ``think: ...`` is a thought (answered ``OK.``), ``ask: ...``
is a question for the answerer, anything else is an action for the world. Worlds only ever see
actions; thoughts and questions are handled here, so every world speaks the same grammar.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Literal, Protocol

TurnKind = Literal["think", "ask", "act"]

THOUGHT_REPLY = "OK."

StepResult = tuple[str, float, bool, bool, dict[str, Any]]


def classify(text: str) -> tuple[TurnKind, str]:
    """Split an agent's turn into its kind and its body (the text after ``think:``/``ask:``)."""
    stripped = text.strip()
    lowered = stripped.lower()
    for kind in ("think", "ask"):
        if lowered.startswith(kind + ":"):
            return kind, stripped[len(kind) + 1 :].strip()  # type: ignore[return-value]
    return "act", stripped


class World(Protocol):
    """A Gymnasium-style world that takes actions as text.

    ``info`` carries ``won``, ``admissible_commands`` (where the world has them) and
    ``privileged`` (the facts only answerers may read; never shown to an agent).
    """

    task: str

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[str, dict[str, Any]]: ...

    def step(self, action: str) -> StepResult: ...

    def refuse_question(self, question: str) -> str | None:
        """The observation refusing this question, or None when it may go to the answerer."""
        ...

    def answer(self, question: str) -> str:
        """The human model's answer, read from the privileged facts."""
        ...


Answerer = Callable[[str], str]


class AskingEnv:
    """Wraps a world so that ``step`` takes any turn: thoughts, questions and actions.

    Questions go to ``answerer`` (by default the world's own human model) unless the world refuses
    them; ``info["actor"]`` says whether the reply came from the ``env`` or the ``answerer``. ``max_turns`` counts
    every turn, as the paper's episode lengths do, and truncates the episode when reached.
    """

    def __init__(self, world: World, *, answerer: Answerer | None = None, max_turns: int = 50) -> None:
        self.world = world
        self.answerer = answerer or world.answer
        self.max_turns = max_turns
        self.turns = 0
        self.info: dict[str, Any] = {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[str, dict[str, Any]]:
        self.turns = 0
        observation, self.info = self.world.reset(seed=seed, options=options)
        return observation, self.info

    def step(self, text: str) -> StepResult:
        kind, body = classify(text)
        self.turns += 1
        actor = "env"
        if kind == "act":
            observation, reward, terminated, truncated, self.info = self.world.step(body)
        else:
            observation, reward, terminated, truncated = THOUGHT_REPLY, 0.0, False, False
            if kind == "ask":
                refusal = self.world.refuse_question(body)
                observation = refusal if refusal is not None else self.answerer(body)
                actor = "env" if refusal is not None else "answerer"
        info = {**self.info, "kind": kind, "actor": actor}
        truncated = truncated or (not terminated and self.turns >= self.max_turns)
        return observation, reward, terminated, truncated, info
