"""The arm's rule-based human model: answers from the privileged facts text (``ArmTask.facts``).

"Which red block should I move?" -> "The second red block from the left." (relative positions
only, as the paper restricts it); "Which color should be put on the # 1 base?" -> "You should put
the purple block on the # 1 base."; anything else -> "I don't know."

Copyright (c) 2026 the askloop authors. Original work, MIT licence.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from askloop.sim.arm.tasks import asks_red, base_number

NO_ANSWER = "I don't know."
_TARGET = re.compile(r"The red block to move is at \((-?[\d.]+), (-?[\d.]+)\), the (\w+) red block from the left\.")
_BASE = re.compile(r"The # (\d+) base wants the (\w+) block\.")


@dataclass(frozen=True)
class ArmFacts:
    """The facts text read back: the target's position and rank word, and each base's colour."""

    target_xy: tuple[float, float] | None
    target_rank: str | None
    base_colors: dict[int, str]

    @classmethod
    def read(cls, facts: str) -> ArmFacts:
        target = _TARGET.search(facts)
        return cls(
            target_xy=(float(target.group(1)), float(target.group(2))) if target else None,
            target_rank=target.group(3) if target else None,
            base_colors={int(number): color for number, color in _BASE.findall(facts)},
        )


def answer(question: str, facts: str) -> str:
    known = ArmFacts.read(facts)
    number = base_number(question)
    if number is not None:
        if number not in known.base_colors:
            return NO_ANSWER
        return f"You should put the {known.base_colors[number]} block on the # {number} base."
    if known.target_rank is not None and asks_red(question):
        return f"The {known.target_rank} red block from the left."
    return NO_ANSWER
