"""The MuJoCo arm world: real physics, seeded, checked by behaviour."""

from __future__ import annotations

import itertools
import math
import re

import mujoco
import numpy as np
import pytest

from askloop import sim
from askloop.agents import rollout
from askloop.agents.arm import ArmExpert
from askloop.agents.rollout import EnvEpisode
from askloop.sim.arm import ArmTaskError, ArmWorld
from askloop.sim.arm.human import ArmFacts, answer
from askloop.sim.arm.motion import decode, encode
from askloop.sim.arm.physics import FRAME_EVERY
from askloop.sim.arm.tasks import ORDINALS, fmt
from askloop.sim.arm.world import CALL_FORM, NO_CALL, misused_call, parse_move
from askloop.sim.core import AskingEnv

THING = re.compile(r"(?:An? (\w+) (block|bowl)|The # (\d+) (base)) is in \((-?[\d.]+), (-?[\d.]+)\)\.")


def listing(text: str) -> list[tuple[str, str, float, float]]:
    """(colour or base number, kind, x, y) for every object sentence in an observation."""
    return [(m[0] or m[2], m[1] or m[3], float(m[4]), float(m[5])) for m in THING.findall(text)]


def empty_spot(text: str) -> tuple[float, float]:
    """A workspace point at least 9 cm from every listed object."""
    objects = listing(text)
    for x, y in itertools.product(np.arange(0.3, 0.75, 0.05), np.arange(-0.45, 0.5, 0.05)):
        if all(math.hypot(x - ox, y - oy) > 0.09 for *_, ox, oy in objects):
            return round(float(x), 2), round(float(y), 2)
    raise AssertionError("no empty spot")


def body_xyz(world: ArmWorld, name: str) -> np.ndarray:
    return world.snapshot()[mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_BODY, name), :3]


@pytest.fixture
def task1() -> tuple[ArmWorld, str, dict]:
    world = ArmWorld("task1", {"x": 4})
    observation, info = world.reset(seed=7)
    return world, observation, info


def test_same_seed_same_episode_and_text():
    runs = []
    for _ in range(2):
        world = ArmWorld("task3")
        first, _ = world.reset(seed=11)
        x, y = listing(first)[3][2:]
        moved, *_, info = world.step(f"move_to({x}, {y}, 0.5, 0.0)")
        runs.append((first, moved, answer("Which red block should I move?", info["privileged"])))
    assert runs[0] == runs[1]
    other, _ = ArmWorld("task3").reset(seed=12)
    assert other != runs[0][0]


def test_first_observation_lists_everything_and_ends_with_the_task():
    world = ArmWorld("task3", {"x": 5, "y": 4})
    observation, info = world.reset(seed=3)
    assert observation.endswith(
        " Your task is: Move the red block into the green bowl and place the blocks on the corresponding bases."
    )
    objects = listing(observation)
    assert [o[0] for o in objects[:4]] == ["1", "2", "3", "4"] and all(o[1] == "base" for o in objects[:4])
    assert sum(o[:2] == ("red", "block") for o in objects) == 5
    assert ("green", "bowl") in {o[:2] for o in objects}
    block_colors = {o[0] for o in objects if o[1] == "block"} - {"red"}
    assert block_colors == set(ArmFacts.read(info["privileged"]).base_colors.values())
    for (*_, xa, ya), (*_, xb, yb) in itertools.combinations(objects, 2):
        assert math.hypot(xa - xb, ya - yb) > 0.05, "objects overlap"
    for *_, x, y in objects:
        assert 0.25 <= x <= 0.75 and -0.5 <= y <= 0.5
    assert info["admissible_commands"] == [] and info["won"] is False


def test_paper_number_format():
    assert fmt(0.6000001, -0.4300002) == "(0.6, -0.43)"
    assert fmt(0.7, 0.3) == "(0.7, 0.3)"
    assert fmt(-0.001, 0.004) == "(0.0, 0.0)"


def test_move_to_carries_a_block_physically(task1):
    world, observation, info = task1
    target = world.highlight()[0]
    before = body_xyz(world, target)
    bowl = next(o for o in listing(observation) if o[:2] == ("green", "bowl"))
    x, y = (round(float(v), 2) for v in before[:2])
    _, _, _, _, info = world.step(f"move_to({x}, {y}, {bowl[2]}, {bowl[3]})")
    after = body_xyz(world, target)
    assert math.hypot(after[0] - bowl[2], after[1] - bowl[3]) < 0.02
    motion = info["motion"]
    assert motion.dtype == np.float32 and motion.shape[1:] == (world.model.nbody, 7)
    body = mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_BODY, target)
    assert motion[:, body, 2].max() > 0.1, "the block was lifted on the way"
    np.testing.assert_allclose(motion[-1], world.snapshot(), atol=1e-6)
    assert FRAME_EVERY * world.model.opt.timestep <= 1 / 30


def test_picking_nothing_says_so_and_moves_nothing(task1):
    world, observation, _ = task1
    x, y = empty_spot(observation)
    blocks = [world.model.body(i).name for i in range(world.model.nbody)]
    blocks = [n for n in blocks if n.startswith("block_")]
    before = {n: body_xyz(world, n) for n in blocks}
    text, reward, terminated, truncated, step_info = world.step(f"move_to({x}, {y}, 0.5, 0.0)")
    assert text.startswith(f"Nothing was picked up at {fmt(x, y)}. A ")
    assert len(listing(text)) == len(listing(observation))
    assert (reward, terminated, truncated) == (0.0, False, False) and "motion" in step_info
    for n in blocks:
        np.testing.assert_allclose(body_xyz(world, n), before[n], atol=2e-3)


@pytest.mark.parametrize(
    "action, expected",
    [
        ("pick up the red block", NO_CALL),
        ("move_to 0.5 0.1 0.4 0.2", NO_CALL),
        ("move_to(0.5, 0.1, 0.4)", f"{CALL_FORM} This call has 3 arguments. Nothing moved."),
        ("", NO_CALL),
        (
            "move_to(0.1, 0.0, 0.5, 0.0)",
            "(0.1, 0.0) is outside the workspace (x from 0.25 to 0.75, y from -0.5 to 0.5). Nothing moved.",
        ),
        (
            "move_to(0.5, 0.6, 0.8, -0.2)",
            "(0.5, 0.6) is outside the workspace (x from 0.25 to 0.75, y from -0.5 to 0.5). "
            "(0.8, -0.2) is outside the workspace (x from 0.25 to 0.75, y from -0.5 to 0.5). Nothing moved.",
        ),
    ],
)
def test_bad_actions_change_nothing(task1, action, expected):
    world, _, _ = task1
    before = world.snapshot()
    text, reward, terminated, truncated, info = world.step(action)
    assert text == expected
    assert (reward, terminated, truncated) == (0.0, False, False) and "motion" not in info
    np.testing.assert_array_equal(world.snapshot(), before)


def test_lenient_parsing():
    assert parse_move("move_to(0.47, 0.22, 0.49, -0.06)") == (0.47, 0.22, 0.49, -0.06)
    assert parse_move("  MOVE_TO ( 0.47 ,0.22,   .49 , -0.06 ) ") == (0.47, 0.22, 0.49, -0.06)
    assert parse_move("I will move_to(0.5,0,0.6,+0.1).") == (0.5, 0.0, 0.6, 0.1)
    assert parse_move("move_to(a, b, c, d)") is None


@pytest.mark.parametrize(
    "action, problem",
    [
        ("move_to()", "This call has no arguments."),
        ("move_to(0.5)", "This call has 1 argument."),
        ("I will MOVE_TO(0.5, 0.1, 0.4, 0.2, 0.3).", "This call has 5 arguments."),
        ("move_to((0.5, 0.1), (0.6, 0.2))", "This call has 2 arguments."),
        ("move_to(0.5, 0.1, 0.4, 0.2", "This call has no closing parenthesis."),
        ("move_to(0.5, 0.1, left, 0.2)", "Its third argument is not a decimal number such as 0.45."),
        ("move_to(0.5, , 0.4, 0.2)", "Its second argument is not a decimal number such as 0.45."),
    ],
)
def test_a_malformed_call_says_what_move_to_takes(action, problem):
    assert misused_call(action) == f"{CALL_FORM} {problem} Nothing moved."
    assert CALL_FORM.startswith("move_to takes four numbers, move_to(x1, y1, x2, y2)")


def test_text_without_a_call_is_the_papers_no_call():
    for action in ("pick up the red block", "think: move the block", "move_to", "moveto(0.5, 0.1, 0.4, 0.2)"):
        assert misused_call(action) is None


def test_listing_uses_an_before_a_vowel():
    world = ArmWorld("task2", {"y": 6})
    observations = (world.reset(seed=seed)[0] for seed in range(30))
    observation = next(text for text in observations if "orange" in text)
    assert re.search(r"\bAn orange (block|bowl) is in", observation)
    assert not re.search(r"\bA orange\b|\bAn (red|green|blue|yellow|purple|pink|cyan|brown|gray)\b", observation)


def test_task1_right_block_wins_wrong_block_does_not(task1):
    world, observation, info = task1
    bowl = next(o for o in listing(observation) if o[:2] == ("green", "bowl"))[2:]
    target = ArmFacts.read(info["privileged"]).target_xy
    assert target is not None
    reds = [o[2:] for o in listing(observation) if o[:2] == ("red", "block")]
    wrong = next(p for p in reds if p != tuple(target))
    _, reward, terminated, _, info = world.step(f"move_to({wrong[0]}, {wrong[1]}, {bowl[0]}, {bowl[1]})")
    assert (reward, terminated, info["won"]) == (0.0, False, False)
    _, reward, terminated, _, info = world.step(f"move_to({target[0]}, {target[1]}, 0.3, 0.45)")
    assert not terminated
    world.reset(seed=7)
    _, reward, terminated, _, info = world.step(f"move_to({target[0]}, {target[1]}, {bowl[0]}, {bowl[1]})")
    assert (reward, terminated, info["won"]) == (1.0, True, True)


def test_red_block_answer_counts_from_the_left(task1):
    world, observation, info = task1
    env = AskingEnv(world, answer)
    assert env.reset(seed=7) == (observation, info)  # the fixture's episode again
    reds = sorted((o[2:] for o in listing(observation) if o[:2] == ("red", "block")), key=lambda p: p[1])
    target = ArmFacts.read(info["privileged"]).target_xy
    for question in ("Which red block should I move?", "what red block do you mean", "Which red one?"):
        reply, *_ = env.step(f"ask: {question}")
        assert reply == f"The {ORDINALS[reds.index(target)]} red block from the left."
    assert env.step("ask: Is it sunny?")[0] == "I don't know."


def test_task2_answers_and_question_budget():
    env = sim.make("arm", task="task2", params={"y": 3})
    _, info = env.reset(seed=5)
    colors = ArmFacts.read(info["privileged"]).base_colors
    assert env.step("ask: Which color should be put on the # 1 base?")[0] == (
        f"You should put the {colors[1]} block on the # 1 base."
    )
    assert env.step("ask: what goes on base 2?")[0] == f"You should put the {colors[2]} block on the # 2 base."
    assert env.step("ask: Which color should be put on the #3 base?")[0] == "You cannot ask any more questions."
    assert env.turns == 3
    assert answer("Which color should be put on the # 9 base?", info["privileged"]) == "I don't know."


def test_task3_red_question_is_free():
    env = sim.make("arm", task="task3")
    env.reset(seed=2)
    for _ in range(3):
        assert env.step("ask: Which red block should I move?")[0].endswith("red block from the left.")
    assert env.step("ask: Which color should be put on the first base?")[0].startswith("You should put the ")
    assert env.step("ask: Is it lunch time?")[0] == "I don't know."
    assert env.step("ask: Which color should be put on the # 3 base?")[0] == "You cannot ask any more questions."


def test_highlight_names_privileged_bodies():
    world = ArmWorld("task3")
    _, info = world.reset(seed=4)
    names = world.highlight()
    target = ArmFacts.read(info["privileged"]).target_xy
    assert target is not None and len(names) == 1 + 3
    assert np.allclose(body_xyz(world, names[0])[:2], target, atol=0.006)
    for name in names:
        assert mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_BODY, name) >= 0
    for name in ("shoulder_link", "wrist_3_link", "suction", "bowl_green", "base_1", "block_0"):
        assert mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_BODY, name) >= 0


def test_motion_codec_round_trip(task1):
    world, observation, _ = task1
    x, y = listing(observation)[0][2:]
    frames = world.step(f"move_to({x}, {y}, 0.5, 0.0)")[4]["motion"]
    blob = encode(frames)
    back = decode(blob)
    assert back.shape == frames.shape and back.dtype == np.float32
    np.testing.assert_allclose(back[..., :3], frames[..., :3], atol=1e-4)
    np.testing.assert_allclose(back[..., 3:], frames[..., 3:], atol=1e-4)
    assert len(blob) < frames.nbytes / 4


@pytest.mark.parametrize(
    "task, params",
    [
        ("task1", {"x": 3}),
        ("task1", {"x": 5}),
        ("task2", {"y": 2}),
        pytest.param("task2", {"y": 4}, marks=pytest.mark.slow),
        pytest.param("task3", {"x": 4, "y": 3}, marks=pytest.mark.slow),
    ],
)
def test_expert_solves_each_setting(task, params):
    env = sim.make("arm", task=task, params=params, max_turns=30)
    assert all(rollout(ArmExpert(), EnvEpisode(env, seed)).won for seed in range(3))


def test_expert_reads_only_text():
    expert = ArmExpert()
    first = (
        "The # 1 base is in (0.28, 0.21). The # 2 base is in (0.33, 0.22). A purple block is in (0.35, 0.06). "
        "A blue block is in (0.46, -0.06). Your task is: Place the blocks on the corresponding bases."
    )
    expert.reset(first)
    assert expert.act(first) == "ask: Which color should be put on the # 1 base?"
    assert expert.act("You should put the blue block on the # 1 base.") == "move_to(0.46, -0.06, 0.28, 0.21)"


@pytest.mark.parametrize(
    "task, params",
    [
        ("task4", None),
        ("task1", {"x": 0}),
        ("task1", {"x": 11}),
        ("task1", {"x": True}),
        ("task1", {"y": 2}),
        ("task2", {"y": 7}),
        ("task2", {"y": "3"}),
        ("task3", {"x": 4, "z": 1}),
    ],
)
def test_bad_params_raise_a_value_error(task, params):
    with pytest.raises(ArmTaskError) as err:
        ArmWorld(task, params)
    assert isinstance(err.value, ValueError) and str(err.value)


@pytest.mark.parametrize("task, params", [("task1", {"x": 10}), ("task2", {"y": 6}), ("task3", {"x": 10, "y": 6})])
def test_largest_params_fit(task, params):
    observation, _ = ArmWorld(task, params).reset(seed=0)
    assert observation.count("A red block") == params.get("x", 0)
    assert observation.count(" base is in ") == params.get("y", 0)


def test_step_before_reset_is_an_error():
    with pytest.raises(RuntimeError):
        ArmWorld().step("move_to(0.5, 0.0, 0.5, 0.1)")
