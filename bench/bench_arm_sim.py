"""Benchmark the MuJoCo arm world: move_to wall time, physics speed, motion size, memory per world.

Run as ``.venv/bin/python bench/bench_arm_sim.py``; add ``--expert 50`` to also measure the
scripted expert's success rate over 50 seeds of each paper setting.
"""

from __future__ import annotations

import gc
import resource
import statistics
import sys
import time
from pathlib import Path

import mujoco
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from askloop import sim
from askloop.agents.arm import ArmExpert
from askloop.agents.rollout import EnvEpisode, rollout
from askloop.sim.arm import ArmWorld
from askloop.sim.arm.motion import encode
from askloop.sim.arm.physics import FRAME_EVERY, ArmPhysics
from askloop.sim.arm.tasks import PAPER_SETTINGS, ArmTask
from bench.report import Figure


def _moves(n: int) -> tuple[list[float], list[float], list[float], int]:
    """Wall and simulated seconds of n random block moves (task 3 scenes), with motion sizes."""
    rng = np.random.default_rng(0)
    walls, sims, sizes = [], [], []
    world = ArmWorld("task3")
    for episode in range(n // 10):
        world.reset(seed=episode)
        blocks = [i for i in range(world.model.nbody) if world.model.body(i).name.startswith("block_")]
        for _ in range(10):
            x1, y1 = world.snapshot()[int(rng.choice(blocks)), :2]
            x2, y2 = rng.uniform(0.3, 0.7), rng.uniform(-0.45, 0.45)
            t0 = time.perf_counter()
            info = world.step(f"move_to({x1:.2f}, {y1:.2f}, {x2:.2f}, {y2:.2f})")[4]
            walls.append(time.perf_counter() - t0)
            sims.append((len(info["motion"]) - 1) * FRAME_EVERY * world.model.opt.timestep)
            sizes.append(len(encode(info["motion"])) / sims[-1])
    return walls, sims, sizes, world.model.nbody


def _wakes(n: int = 50) -> list[float]:
    """Wall seconds of waking a task 3 world that slept after a move: the layout compiled, its last step taken."""
    physics = ArmPhysics(ArmTask("task3").sample(np.random.default_rng(0)).layout)
    physics.move_to(0.5, 0.0, 0.4, 0.2)
    walls = []
    for _ in range(n):
        physics.sleep()
        t0 = time.perf_counter()
        physics.data  # noqa: B018 -- the read wakes it
        walls.append(time.perf_counter() - t0)
    return walls


def _raw_physics(seconds: float = 10.0) -> float:
    """mj_step alone on a task 3 scene, as a multiple of real time."""
    world = ArmWorld("task3")
    world.reset(seed=0)
    model, data = world.model, mujoco.MjData(world.model)
    steps = int(seconds / model.opt.timestep)
    t0 = time.perf_counter()
    mujoco.mj_step(model, data, nstep=steps)
    return seconds / (time.perf_counter() - t0)


def _rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * resource.getpagesize()


def _memory(n: int = 50) -> tuple[float, float]:
    """Resident-memory growth per live ArmWorld after a reset and a move: sleeping (the default), then kept awake
    (the sleeping ones stay alive meanwhile, so the awake ones cannot reuse their memory)."""
    held, per_world = [], []
    for sleeps in (True, False):
        gc.collect()
        rss0 = _rss()
        for seed in range(n):
            world = ArmWorld("task3", sleep_between_moves=sleeps)
            world.reset(seed=seed)
            world.step("move_to(0.5, 0.0, 0.4, 0.2)")
            held.append(world)
        per_world.append((_rss() - rss0) / n)
    return per_world[0], per_world[1]


def run() -> list[Figure]:
    walls, sims, sizes, nbody = _moves(100)
    walls_ms = sorted(w * 1000 for w in walls)
    sims_ms = sorted(s * 1000 for s in sims)
    asleep, awake = _memory()
    p95 = int(0.95 * len(walls_ms)) - 1
    return [
        Figure(
            "arm move_to wall time, median",
            statistics.median(walls_ms),
            "ms",
            "the move's simulated duration",
            statistics.median(sims_ms),
            "< 300 ms",
        ),
        Figure("arm move_to wall time, p95", walls_ms[p95], "ms", "the move's simulated duration, p95", sims_ms[p95]),
        Figure(
            "arm physics during move_to (IK, recording included)",
            sum(sims) / sum(walls),
            "x real time",
            "real time",
            1.0,
            ">= 20x real time",
        ),
        Figure(
            "arm world waking, median",
            statistics.median(_wakes()) * 1000,
            "ms",
            "move_to median",
            statistics.median(walls_ms),
        ),
        Figure("arm physics, mj_step alone", _raw_physics(), "x real time", "real time", 1.0),
        Figure(
            f"arm motion encoded ({nbody} bodies)",
            statistics.median(sizes) / 1024,
            "KiB/sim-s",
            "raw float32 frames",
            nbody * 7 * 4 * 31.25 / 1024,
        ),
        Figure("memory per live arm world, resident", asleep / 2**10, "KiB", "kept awake", awake / 2**10),
    ]


def expert_rates(seeds: int) -> list[Figure]:
    """The expert's success rate per paper setting over seeds 0 .. seeds-1."""
    rows = []
    for task, params in PAPER_SETTINGS:
        env = sim.make("arm", task=task, params=params, max_turns=30)
        wins = sum(rollout(ArmExpert(), EnvEpisode(env, seed)).won for seed in range(seeds))
        rows.append(Figure(f"expert success, {task} {params}", 100.0 * wins / seeds, f"% of {seeds} seeds"))
    return rows


def main() -> None:
    rows = run()
    if "--expert" in sys.argv:
        rows += expert_rates(int(sys.argv[sys.argv.index("--expert") + 1]))
    for figure in rows:
        print(figure.line())


if __name__ == "__main__":
    main()
