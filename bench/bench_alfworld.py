"""The native household engine beside the real alfworld==0.4.2 engine, on the same game file.

Both play the same commands (a seeded walk over the real engine's admissible commands) on games
written by ``tests/alfworld_ref/make_game.py``; the native engine loads the game file through
``sim.household.alfworld_import``. Needs ``make alfworld-ref`` (``make bench`` runs it).
"""

from __future__ import annotations

import json
import tempfile
import time
import tracemalloc
from pathlib import Path

from askloop.sim.household.alfworld_import import load_alfworld_game
from askloop.sim.household.layout import Layout
from askloop.sim.household.world import HouseholdWorld
from bench.report import Figure
from tests.alfworld_ref.client import Reference
from tests.alfworld_ref.layouts import TASK_TYPES, random_layout
from tests.alfworld_ref.make_game import write_game

GAMES = 6
STEPS = 40
NATIVE_REPEATS = 200


def _native(game_path: Path, commands: list[str]) -> tuple[float, float, float]:
    """Native steps/s, reset seconds, and load+reset seconds (parsing the game file) on one game."""
    traj = json.loads((game_path.parent / "traj_data.json").read_text())
    game_text = game_path.read_text()
    start = time.perf_counter()
    layout = Layout.from_dict(load_alfworld_game(json.loads(game_text), traj))
    world = HouseholdWorld(dialect="alfworld-0.4", layout=layout)
    world.reset(seed=0)
    load_and_reset = time.perf_counter() - start
    resets = steps = 0.0
    for _ in range(NATIVE_REPEATS):
        t0 = time.perf_counter()
        world.reset(seed=0)
        t1 = time.perf_counter()
        for command in commands:
            world.step(command)
        resets += t1 - t0
        steps += time.perf_counter() - t1
    return NATIVE_REPEATS * len(commands) / steps, resets / NATIVE_REPEATS, load_and_reset


def _memory_per_episode(layout: Layout, count: int = 200) -> float:
    tracemalloc.start()
    worlds = []
    for seed in range(count):
        world = HouseholdWorld(dialect="alfworld-0.4", layout=layout)
        world.reset(seed=seed)
        worlds.append(world)
    used = tracemalloc.get_traced_memory()[0] / count
    tracemalloc.stop()
    return used


def run() -> list[Figure]:
    if not Reference.available():
        return [Figure("real alfworld engine not installed (run make alfworld-ref)", 0, "")]
    real_rate = real_reset = native_rate = native_reset = native_load = 0.0
    with tempfile.TemporaryDirectory() as scratch, Reference() as reference:
        for number in range(GAMES):
            layout = random_layout(7000 + number, TASK_TYPES[number % len(TASK_TYPES)])
            path = write_game(layout, Path(scratch) / f"g{number}")
            real = reference.walk(path, seed=number, steps=STEPS)
            commands = [s["command"] for s in real["steps"]]
            real_rate += len(commands) / real["steps_s"] / GAMES
            real_reset += real["reset_s"] / GAMES
            rate, reset, load = _native(path, commands)
            native_rate += rate / GAMES
            native_reset += reset / GAMES
            native_load += load / GAMES
        memory = _memory_per_episode(Layout.from_dict(load_alfworld_game(json.loads(path.read_text()))))
    return [
        Figure(
            "native engine steps/s (same game, same commands)",
            native_rate,
            "steps/s",
            "real alfworld 0.4.2",
            real_rate,
            ">= 1,000x",
        ),
        Figure(
            "native reset, ms",
            native_reset * 1000,
            "ms",
            "real alfworld 0.4.2 reset",
            real_reset * 1000,
            "<= 1/100 of real",
        ),
        Figure(
            "native load of the game file + reset, ms",
            native_load * 1000,
            "ms",
            "real alfworld 0.4.2 reset",
            real_reset * 1000,
        ),
        Figure("memory per live household episode", memory / 1024, "KiB"),
    ]
