"""The arm's scripted expert (``arm-expert``), reading only what an agent reads.

Each observation (listings, answers, refusals) gives the next turn: ``ask: ...`` questions first,
then ``move_to(...)`` calls, checking the next listing after each move and retrying a placement
that did not land. It parses coordinates from the text, never from privileged state. In task 2 it
asks about bases 1 .. y-1 and infers the last colour as the one block colour no base has claimed.

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

import math
import re

from askloop.agents.base import register
from askloop.sim.arm.tasks import ORDINALS

_THING = re.compile(r"An? (\w+) (block|bowl) is in \((-?[\d.]+), (-?[\d.]+)\)")
_BASE = re.compile(r"The # (\d+) base is in \((-?[\d.]+), (-?[\d.]+)\)")
_ANSWER_COLOR = re.compile(r"put the (\w+) block on the # (\d+) base")
_ORDINAL = re.compile(r"\b(" + "|".join(ORDINALS) + r")\b red block", re.IGNORECASE)
NEAR = 0.015  # a block this close to a base centre counts as on it
IN_BOWL = 0.03  # a red block this close to the green bowl centre counts as in it
MAX_TRIES = 3


def _near(a: tuple[float, float], b: tuple[float, float], r: float = NEAR) -> bool:
    return math.hypot(a[0] - b[0], a[1] - b[1]) <= r


def _move(a: tuple[float, float], b: tuple[float, float]) -> str:
    return f"move_to({a[0]}, {a[1]}, {b[0]}, {b[1]})"


@register("arm-expert", worlds=("arm",))
class ArmExpert:
    """The arm's expert as an agent: ``reset(observation)`` starts an episode, ``act`` gives each turn."""

    name = "arm-expert"

    def __init__(self) -> None:
        self.reset("")

    def reset(self, observation: str) -> None:
        self._started = False
        self._wants_red = self._wants_bases = False
        self._pending: tuple[str, int] | None = None
        self._rank: int | None = None  # the answer to the red-block question, 0-based
        self._red_moved = False
        self._colors: dict[int, str] = {}  # base number -> colour, asked or inferred
        self._tries: dict[object, int] = {}
        self._blocks: list[tuple[str, tuple[float, float]]] = []
        self._bowl: tuple[float, float] | None = None
        self._bases: dict[int, tuple[float, float]] = {}

    def act(self, observation: str) -> str:
        if not self._started:
            self._started = True
            task = observation.split("Your task is:")[-1]
            self._wants_red = "red block" in task
            self._wants_bases = "bases" in task
        if self._pending is not None:
            self._read_answer(self._pending, observation)
        self._read_listing(observation)
        return self._next_turn()

    # -- reading ---------------------------------------------------------------------------
    def _read_answer(self, pending: tuple[str, int], text: str) -> None:
        kind, number = pending
        self._pending = None
        if kind == "red" and (m := _ORDINAL.search(text)):
            self._rank = ORDINALS.index(m.group(1).lower())
        elif kind == "base" and (m := _ANSWER_COLOR.search(text)) and int(m.group(2)) == number:
            self._colors[number] = m.group(1)

    def _read_listing(self, text: str) -> None:
        things = [(c, kind, (float(x), float(y))) for c, kind, x, y in _THING.findall(text)]
        if not things and not _BASE.search(text):
            return
        self._blocks = [(c, p) for c, kind, p in things if kind == "block"]
        self._bowl = next((p for c, kind, p in things if kind == "bowl" and c == "green"), self._bowl)
        self._bases = {int(n): (float(x), float(y)) for n, x, y in _BASE.findall(text)} or self._bases

    # -- deciding --------------------------------------------------------------------------
    def _next_turn(self) -> str:
        if self._wants_red and (turn := self._red_turn()):
            return turn
        if self._wants_bases and (turn := self._base_turn()):
            return turn
        return "think: Every part of the task is done."

    def _red_turn(self) -> str | None:
        """Ask which red block, move it to the green bowl; ask again if it did not land there."""
        reds = sorted((p for c, p in self._blocks if c == "red"), key=lambda p: p[1])
        if self._bowl is None or not reds:
            return None
        if self._red_moved and any(_near(p, self._bowl, IN_BOWL) for p in reds):
            return None
        if not self._count("red", 2 * MAX_TRIES):
            return None
        if self._rank is None and len(reds) > 1:
            self._pending = ("red", 0)
            return "ask: Which red block should I move?"
        target = reds[min(self._rank or 0, len(reds) - 1)]
        self._rank, self._red_moved = None, True
        return _move(target, self._bowl)

    def _base_turn(self) -> str | None:
        numbers = sorted(self._bases)
        for number in numbers[:-1]:
            if number not in self._colors and self._count(("ask", number), 1):
                self._pending = ("base", number)
                return f"ask: Which color should be put on the # {number} base?"
        self._infer_last(numbers)
        for number in numbers:
            color = self._colors.get(number)
            spot = self._bases[number]
            if color is None or any(c == color and _near(p, spot) for c, p in self._blocks):
                continue
            free = [p for c, p in self._blocks if c == color and not any(_near(p, b) for b in self._bases.values())]
            if free and self._count(("base", number), MAX_TRIES):
                return _move(free[0], spot)
        return None

    def _infer_last(self, numbers: list[int]) -> None:
        unknown = [n for n in numbers if n not in self._colors]
        colors = {c for c, _ in self._blocks} - ({"red"} if self._wants_red else set())
        left = colors - set(self._colors.values())
        if len(unknown) == 1 and len(left) == 1:
            self._colors[unknown[0]] = left.pop()

    def _count(self, key: object, limit: int) -> bool:
        """Spend one of ``limit`` tries of ``key``; False once they are used up."""
        self._tries[key] = self._tries.get(key, 0) + 1
        return self._tries[key] <= limit
