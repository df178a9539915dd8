"""In-process steps per second of the household world, beside a plain-Python baseline."""

from __future__ import annotations

import time

from askloop.sim.household.world import HouseholdWorld
from bench.report import Figure


def _walk(world: HouseholdWorld, steps: int) -> float:
    """Steps per second of a seeded walk over admissible commands (a new room every 50 steps)."""
    plans = []
    for seed in range(steps // 50):
        _, info = world.reset(seed=seed)
        plan = []
        for i in range(50):
            commands = info["admissible_commands"]
            plan.append(commands[(seed * 7 + i * 13) % len(commands)])
            info = world.step(plan[-1])[4]
        plans.append((seed, plan))
    start = time.perf_counter()
    elapsed_resets = 0.0
    for seed, plan in plans:
        reset_start = time.perf_counter()
        world.reset(seed=seed)
        elapsed_resets += time.perf_counter() - reset_start
        for command in plan:
            world.step(command)
    return steps / (time.perf_counter() - start - elapsed_resets)


def _baseline(steps: int) -> float:
    """The same number of iterations of a minimal text step: split a command and format a reply."""
    start = time.perf_counter()
    for i in range(steps):
        _verb, _, rest = f"go to drawer {i % 9}".partition(" ")
        reply = f"The {rest[3:]} is closed."
        if not reply:
            break
    return steps / (time.perf_counter() - start)


def run() -> list[Figure]:
    world = HouseholdWorld()
    steps = 50_000
    return [
        Figure(
            "household world, in-process steps/s (one core)",
            _walk(world, steps),
            "steps/s",
            "a bare split-and-format loop",
            _baseline(steps),
            ">= 50,000 steps/s",
        ),
    ]
