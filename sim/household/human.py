"""The rule-based human model: reads the privileged facts and answers the agent's questions.

The facts are the paper's paragraph (appendix A): "mug 1 is in diningtable 1. pen 2 is in
sidetable 2." in a seeded order that stays fixed for the episode (the world writes the room's
initial placement, as the paper's paragraph, or with ``human_facts="current"`` where things are
now); in the Ambiguous variant followed by "You are looking for mug 1." It is the text a
person or an LLM human model would read, and all this model reads.
"""

from __future__ import annotations

import re

import numpy as np

from askloop.sim.household.layout import type_of

DONT_KNOW = "I don't know."
IN_HAND = "your hand"
_WORD = re.compile(r"[a-z]+(?: \d+)?")
_FACT = re.compile(r"([a-z]+ \d+) is in ([a-z]+ \d+|your hand)\.")
_LOOKING_FOR = re.compile(r"You are looking for ([^.]*)\.")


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


class Paragraph:
    """Writes the facts of a room: every object and lamp in an order drawn once per episode."""

    def __init__(self, rng: np.random.Generator, objects: list[str]) -> None:
        self.order = [objects[int(i)] for i in rng.permutation(len(objects))]

    def facts(self, where: dict[str, str | None], wanted: tuple[str, ...] = ()) -> str:
        text = " ".join(f"{obj} is in {where[obj] or IN_HAND}." for obj in self.order)
        return text + (f" You are looking for {', '.join(wanted)}." if wanted else "")


def answer(question: str, facts: str) -> str:
    """Answers "Where is the X?", "Where can I find the X?", "Have you seen the X?", "Which X do you prefer?"."""
    placements = _FACT.findall(facts)
    mentioned = _mentions(question, {type_of(o) for o, _ in placements})
    if not mentioned:
        return DONT_KNOW
    target = mentioned[0]
    if re.search(r"\bwhich\b", question.lower()) and " " not in target:
        looking_for = _LOOKING_FOR.search(facts)
        chosen = [w for w in looking_for.group(1).split(", ") if type_of(w) == target] if looking_for else []
        if not chosen:
            return f"Any {target} is fine."
        return "I mean " + " and ".join(chosen) + "."
    matches = [(o, place) for o, place in placements if o == target or (" " not in target and type_of(o) == target)]
    if not matches:
        return DONT_KNOW
    return ", ".join(f"{o} is in {place}" for o, place in matches) + "."
