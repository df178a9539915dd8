"""The rule-based human model: reads the privileged paragraph and answers the agent's questions.

The paragraph is the paper's (appendix A): "mug 1 is in diningtable 1. pen 2 is in sidetable 2."
in a seeded order that stays fixed for the episode, so that answers follow objects as they move.
"""

from __future__ import annotations

import re

import numpy as np

from askloop.sim.household.layout import type_of

DONT_KNOW = "I don't know."
_WORD = re.compile(r"[a-z]+(?: \d+)?")


def _mentions(question: str, types: set[str]) -> list[str]:
    """The object types (or ``type n`` instances) a question names, in order."""
    found = []
    for word in _WORD.findall(question.lower()):
        base, _, number = word.partition(" ")
        for candidate in (base, base[:-1] if base.endswith("s") else "", base[:-2] if base.endswith("es") else ""):
            if candidate in types:
                found.append(f"{candidate} {number}" if number else candidate)
                break
    return found


class HumanModel:
    """Answers "Where is the X?", "Where can I find the X?", "Have you seen the X?", "Which X do you prefer?"."""

    def __init__(self, rng: np.random.Generator, objects: list[str]) -> None:
        self.order = [objects[int(i)] for i in rng.permutation(len(objects))]
        self.types = {type_of(o) for o in objects}

    def paragraph(self, where: dict[str, str | None]) -> str:
        return " ".join(_fact(obj, where[obj]) + "." for obj in self.order)

    def answer(self, question: str, where: dict[str, str | None], wanted: tuple[str, ...] = ()) -> str:
        mentioned = _mentions(question, self.types)
        if not mentioned:
            return DONT_KNOW
        target = mentioned[0]
        if re.search(r"\bwhich\b", question.lower()) and " " not in target:
            chosen = [w for w in wanted if type_of(w) == target]
            if not chosen:
                return f"Any {target} is fine."
            return "I mean " + " and ".join(chosen) + "."
        matches = [o for o in self.order if o == target or (" " not in target and type_of(o) == target)]
        if not matches:
            return DONT_KNOW
        return ", ".join(_fact(o, where[o]) for o in matches) + "."


def _fact(obj: str, place: str | None) -> str:
    return f"{obj} is in {place}" if place else f"{obj} is in your hand"
