"""How often a human model answers the standard questions right (the paper's appendix C audit).

Each room gets ``questions`` questions about object types it holds, phrased as the paper's
agents phrase them; an answer is right when the placements it states are exactly the true ones.
"""

from __future__ import annotations

import re
import statistics
from collections.abc import Callable
from dataclasses import dataclass

from askloop.sim.household.generate import split_rng
from askloop.sim.household.layout import type_of
from askloop.sim.household.world import HouseholdWorld

PHRASINGS = ("Where is the {}?", "Where can I find the {}?", "Have you seen the {}?", "Where are the {}s?")
_FACT = re.compile(r"([a-z]+ \d+) is in ([a-z]+ \d+)")


@dataclass
class AuditReport:
    per_room: list[float]

    @property
    def mean(self) -> float:
        return statistics.fmean(self.per_room)

    @property
    def std(self) -> float:
        return statistics.pstdev(self.per_room)

    def line(self) -> str:
        rooms = " ".join(f"{100 * a:.0f}" for a in self.per_room)
        return f"human model accuracy over {len(self.per_room)} rooms: {100 * self.mean:.1f}% ± {100 * self.std:.1f} (per room: {rooms})"


def audit(
    *, rooms: int = 8, questions: int = 5, seed: int = 0,
    answerer: Callable[[HouseholdWorld, str], str] = lambda world, question: world.answer(question),
) -> AuditReport:
    """Ask ``questions`` questions in each of ``rooms`` seeded rooms and score the answers."""
    per_room = []
    for number in range(rooms):
        world = HouseholdWorld()
        world.reset(seed=seed + number)
        rng = split_rng("train", seed + number)
        types = sorted({type_of(o) for o in world.where})
        right = 0
        for index in range(questions):
            otype = types[int(rng.integers(len(types)))]
            question = PHRASINGS[index % len(PHRASINGS)].format(otype)
            truth = {(o, r) for o, r in world.where.items() if type_of(o) == otype}
            right += set(_FACT.findall(answerer(world, question))) == truth
        per_room.append(right / questions)
    return AuditReport(per_room)
