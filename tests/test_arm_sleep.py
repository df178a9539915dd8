"""An arm world that sleeps between moves plays the same episode, bit-identically, as one that stays awake."""

from __future__ import annotations

import hashlib

import mujoco
import numpy as np
import pytest

from askloop.sim.arm import ArmWorld
from askloop.sim.arm.physics import ArmPhysics
from askloop.sim.arm.tasks import ArmTask
from tests.test_arm_world import empty_spot, listing

EPISODES = [("task1", {"x": 3}, 4), ("task2", {"y": 4}, 9), ("task3", {}, 21), ("task3", {"x": 2, "y": 2}, 5)]
MOVES = 3


def play(world: ArmWorld, seed: int) -> str:
    """A hash of every observation, reward, info and motion frame of ``MOVES`` moves, each carrying the first listed
    block to an empty spot, and of the final snapshot (a sleeping world sleeps and wakes between every two)."""
    digest = hashlib.sha256()
    observation, info = world.reset(seed=seed)
    digest.update(repr((observation, info)).encode())
    for _ in range(MOVES):
        _, _, x, y = next(o for o in listing(observation) if o[1] == "block")
        observation, reward, terminated, truncated, info = world.step(
            f"move_to({x}, {y}, {', '.join(map(str, empty_spot(observation)))})"
        )
        assert world.asleep == world.sleep_between_moves  # and the next step wakes it
        digest.update(info.pop("motion").tobytes())
        digest.update(repr((observation, reward, terminated, truncated, info)).encode())
    digest.update(world.snapshot().tobytes())
    return digest.hexdigest()


@pytest.mark.parametrize(("task", "params", "seed"), EPISODES)
def test_sleeping_between_moves_changes_nothing(task: str, params: dict, seed: int) -> None:
    sleeping = ArmWorld(task, params)
    awake = ArmWorld(task, params, sleep_between_moves=False)
    assert play(sleeping, seed) == play(awake, seed)
    assert play(sleeping, seed + 1) == play(awake, seed + 1)


def test_a_world_sleeps_after_each_turn_and_wakes_when_read() -> None:
    world = ArmWorld("task1", {"x": 2})
    world.reset(seed=1)
    assert world.asleep
    world.step("no call")
    assert world.asleep
    assert world.snapshot().shape[1] == 7 and not world.asleep
    world.step("move_to(0.5, 0.0, 0.4, 0.3)")
    assert world.asleep
    world = ArmWorld("task1", sleep_between_moves=False)
    world.reset(seed=1)
    assert not world.asleep


def test_a_woken_world_holds_what_the_awake_one_does() -> None:
    """Every MjData array and the model's weld poses, after a pick; aside are the solver's statistics (slots of
    earlier steps' iterations that a later step did not overwrite) and, as the constraint Jacobian is dense, its
    sparse index arrays (arena memory the step never writes)."""
    layout = ArmTask("task2", {"y": 3}).sample(np.random.default_rng(2)).layout
    block = layout.blocks[0]
    sleeping, awake = ArmPhysics(layout), ArmPhysics(layout)
    for physics in (sleeping, awake):
        assert physics.move_to(block.x, block.y, 0.5, 0.0).picked == block.name
    sleeping.sleep()
    assert sleeping.asleep
    assert np.array_equal(sleeping.model.eq_data, awake.model.eq_data) and np.any(awake.model.eq_data[:, 6:10])
    assert not sleeping.asleep
    assert not mujoco.mj_isSparse(awake.model)
    unwritten = ("_", "solver", "timer", "warning", "efc_J_rownnz", "efc_J_rowadr", "efc_J_rowsuper", "efc_J_colind")
    names = [n for n in dir(mujoco.MjData) if not n.startswith(unwritten)]
    differing = [
        n
        for n in names
        if isinstance(value := getattr(sleeping.data, n), np.ndarray)
        and not np.array_equal(value, getattr(awake.data, n), equal_nan=True)
    ]
    assert differing == []
