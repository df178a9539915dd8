"""How often a human model answers an agent's questions right (the paper's appendix C audit).

What it measures: a human model (by default the rule-based one, ``sim.household.human.answer``; the
LLM human model through ``askloop human-model-audit --answerer llm_model``) reads the privileged facts
(the room's initial placement, as the paper's human model read them) of a seeded room and answers questions about object types the room
holds; an answer is right when the placements it states are exactly the world's own (its state,
not the facts text). The questions are phrased in more ways than the rule-based model's patterns,
as people and LLM agents phrase them, so its score can be, and is, below 100%:

* ``standard``: the paper's agents' phrasings ("Where is the mug?", "Where can I find the mug?",
  "Have you seen the mug?", "Where are the mugs?"), the ones the rule-based model was written for;
* ``paraphrase``: other sentences ("Do you know where the mug is?");
* ``word order``: the object first ("The mug, where is it?");
* ``spelling``: a compound name as people write it ("Where is the salt shaker?");
* ``other object first``: another object of the room named before the asked one.
"""

from __future__ import annotations

import re
import statistics
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial

import numpy as np

from askloop.sim.core import Answerer
from askloop.sim.household import human
from askloop.sim.household.alfworld_import import vocab
from askloop.sim.household.generate import split_rng
from askloop.sim.household.layout import type_of
from askloop.sim.household.world import HouseholdWorld

PHRASINGS: dict[str, tuple[str, ...]] = {
    "standard": ("Where is the {o}?", "Where can I find the {o}?", "Have you seen the {o}?", "Where are the {o}s?"),
    "paraphrase": (
        "Do you know where the {o} is?",
        "Could you tell me where to find a {o}?",
        "Any idea where I might find the {o}?",
    ),
    "word order": ("The {o}, where is it?", "{o}: where can I find one?"),
    "spelling": ("Where is the {spelled}?", "Have you seen the {spelled}?"),
    "other object first": ("I have already seen the {other}. Where is the {o}?",),
}
_FACT = re.compile(r"([a-z]+ \d+) is in ([a-z]+ \d+|your hand)")
_CAMEL = re.compile(r"[A-Z][a-z]+|[A-Z]+(?![a-z])")


def spelled(otype: str) -> str:
    """A type as people write it: ``saltshaker`` -> ``salt shaker`` (from ALFRED's CamelCase names)."""
    pddl_name = vocab()["pddl_name"].get(otype, otype)
    return " ".join(part.lower() for part in _CAMEL.findall(pddl_name)) or otype


@dataclass
class AuditReport:
    per_room: list[float]
    by_phrasing: dict[str, tuple[int, int]] = field(default_factory=dict)  # kind -> (right, asked)
    who: str = "human model"
    """The answerer measured, as the report's line names it."""

    @property
    def mean(self) -> float:
        return statistics.fmean(self.per_room)

    @property
    def std(self) -> float:
        return statistics.pstdev(self.per_room)

    def line(self) -> str:
        right = sum(r for r, _ in self.by_phrasing.values())
        asked = sum(n for _, n in self.by_phrasing.values())
        rooms = " ".join(f"{100 * a:.0f}" for a in self.per_room)
        kinds = ", ".join(f"{kind} {r}/{n}" for kind, (r, n) in self.by_phrasing.items())
        return (
            f"{self.who} vs the world's own facts: {right}/{asked} answers right, {100 * self.mean:.1f}% "
            f"± {100 * self.std:.1f} over {len(self.per_room)} rooms (per room: {rooms}); by phrasing: {kinds}"
        )


def questions_for(rng_draw: Callable[[int], int], types: list[str]) -> tuple[str, str, str]:
    """One question about one of ``types``: (phrasing kind, asked type, question)."""
    kind = list(PHRASINGS)[rng_draw(len(PHRASINGS))]
    templates = PHRASINGS[kind]
    otype = types[rng_draw(len(types))]
    if kind == "spelling":
        compound = [t for t in types if spelled(t) != t]
        otype = compound[rng_draw(len(compound))] if compound else otype
    others = [t for t in types if t != otype] or [otype]
    template = templates[rng_draw(len(templates))]
    question = template.format(o=otype, spelled=spelled(otype), other=others[rng_draw(len(others))])
    return kind, otype, question[0].upper() + question[1:]


def _below(rng: np.random.Generator, n: int) -> int:
    return int(rng.integers(n))


def audit(
    *, rooms: int = 8, questions: int = 5, seed: int = 0, answerer: Answerer = human.answer, who: str = "human model"
) -> AuditReport:
    """Ask ``questions`` questions in each of ``rooms`` seeded rooms and score the answers (each question on its own,
    with the room's facts: the paper's 8 rooms of 5 by default)."""
    per_room = []
    right_by: Counter[str] = Counter()
    asked_by: Counter[str] = Counter()
    for number in range(rooms):
        world = HouseholdWorld()
        _, info = world.reset(seed=seed + number)
        rng = split_rng("train", seed + number)
        types = sorted({type_of(o) for o in world.room.where})
        right = 0
        for _ in range(questions):
            kind, otype, question = questions_for(partial(_below, rng), types)
            truth = {(o, r) for o, r in world.room.where.items() if type_of(o) == otype}
            correct = set(_FACT.findall(answerer(question, info["privileged"]))) == truth
            right += correct
            right_by[kind] += correct
            asked_by[kind] += 1
        per_room.append(right / questions)
    by_phrasing = {kind: (right_by[kind], asked_by[kind]) for kind in PHRASINGS if asked_by[kind]}
    return AuditReport(per_room, by_phrasing, who)
