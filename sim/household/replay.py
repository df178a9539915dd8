"""Replay a transcript in a room and list where the world's text differs from it."""

from __future__ import annotations

from dataclasses import dataclass

from askloop.sim.household.layout import Layout
from askloop.sim.household.world import HouseholdWorld


@dataclass(frozen=True)
class Mismatch:
    step: int
    action: str
    expected: str
    got: str


def replay(
    layout: Layout, steps: list[tuple[str, str]], *, variant: str = "standard", dialect: str = "paper"
) -> list[Mismatch]:
    """Play ``(action, expected observation)`` pairs in a fresh world of ``layout``; return the differences."""
    world = HouseholdWorld(layout=layout, variant=variant, dialect=dialect)
    world.reset(seed=0)
    mismatches = []
    for number, (action, expected) in enumerate(steps):
        got = world.step(action)[0]
        if got != expected:
            mismatches.append(Mismatch(number, action, expected, got))
    return mismatches
