"""ALFWorld's own game files played natively, in either dialect: over REST and with ``askloop eval --alfworld-games``;
the Ambiguous variant on a game, and the shipped examples in the alfworld-0.4 dialect."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from askloop import sim
from askloop.agents import make_agent, rollout
from askloop.agents.prompt_examples import AGENT_FORMAT, load_examples, packaged_name
from askloop.agents.rollout import EnvEpisode
from askloop.backend.schemas.worlds import HouseholdEpisodeCreate
from askloop.backend.services.evaluation import alfworld_game_requests, run_episodes
from askloop.sim.household.text import ALFWORLD_04
from askloop.sim.household.world import make_household_world
from tests.alfworld_ref.layouts import TASK_TYPES, random_layout
from tests.alfworld_ref.make_game import write_game
from tests.support.auth import evaluator_headers
from tests.support.llm import FAST
from tests.support.openai_stub import scripted_openai


def write_games(directory: Path, count: int) -> list[Path]:
    return [
        write_game(random_layout(300 + i, TASK_TYPES[i % 6]), directory / "valid_seen" / f"g{i}") for i in range(count)
    ]


def test_a_game_file_over_rest(client: TestClient, tmp_path) -> None:
    game = write_games(tmp_path, 1)[0]
    body = {
        "env": "alfworld",
        "dialect": "alfworld-0.4",
        "seed": 0,
        "alfworld_game": {
            "game": json.loads(game.read_text()),
            "traj_data": json.loads((game.parent / "traj_data.json").read_text()),
        },
    }
    evaluator = evaluator_headers(client)
    created = client.post("/api/episodes", json=body, headers=evaluator)
    assert created.status_code == 201, created.text
    episode = created.json()
    assert episode["observation"].startswith("-= Welcome to TextWorld, ALFRED! =-\n\n")
    assert "help" in episode["admissible_commands"]
    stored = client.get(f"/api/episodes/{episode['id']}", headers=evaluator).json()
    assert stored["settings"]["room"] == "alfworld_game" and "pddl" not in json.dumps(stored)
    # The researcher sees the whole request the episode was made from, the game's PDDL included.
    assert "pddl_problem" in client.get(f"/api/episodes/{episode['id']}").json()["config"]["alfworld_game"]["game"]
    broken = client.post("/api/episodes", json={**body, "alfworld_game": {"game": {"pddl_problem": "(define"}}})
    assert broken.status_code == 422 and broken.json()["detail"]


def test_eval_plays_every_game_in_either_dialect(tmp_path) -> None:
    write_games(tmp_path / "games", 6)
    for dialect, put in (("paper", "put "), ("alfworld-0.4", "move ")):
        options = {"env": "alfworld"} if dialect == "paper" else {"env": "alfworld", "dialect": dialect}
        requests = alfworld_game_requests(tmp_path / "games", options)
        assert len(requests) == 6 and all(r["dialect"] == dialect for r in requests)
        summary = run_episodes(
            agent_name="expert-asker", requests=requests, database_url=f"sqlite:///{tmp_path / 'e.db'}", progress=False
        )
        assert summary.episodes == 6 and summary.successes == 6
        world = HouseholdEpisodeCreate.model_validate(requests[0]).build_world()
        observation, info = world.reset(seed=0)
        assert observation.startswith("-= Welcome") == (dialect == "alfworld-0.4")
        assert ("help" in info["admissible_commands"]) and all(
            not c.startswith(("put ", "move ")) or c.startswith(put) for c in info["admissible_commands"]
        )


def ambiguous_game(tmp_path: Path, instances: int) -> dict[str, Any]:
    """A real game file of a simple task on a mug, with ``instances`` mugs in the room."""
    layout = random_layout(310, "pick_and_place_simple")
    task_object = layout["task"]["object"]
    others = [o for o in layout["objects"] if o["name"].rsplit(" ", 1)[0] != task_object]
    mugs = [{"name": f"{task_object} {n}", "in": layout["objects"][0]["in"]} for n in range(1, instances + 1)]
    game = write_game({**layout, "objects": others + mugs}, tmp_path / f"mugs{instances}")
    return {"game": json.loads(game.read_text()), "traj_data": json.loads((game.parent / "traj_data.json").read_text())}


def test_the_ambiguous_variant_on_a_game_draws_its_wanted_instance_from_the_seed(tmp_path) -> None:
    alfworld_game = ambiguous_game(tmp_path, 3)
    wanted = set()
    for seed in range(8):
        world = make_household_world(variant="ambiguous", alfworld_game=alfworld_game)
        _, info = world.reset(seed=seed)
        assert len(world.wanted) == 1 and info["privileged"].endswith(f" You are looking for {world.wanted[0]}.")
        again = make_household_world(variant="ambiguous", alfworld_game=alfworld_game)
        assert again.reset(seed=seed)[1]["privileged"] == info["privileged"]  # the seed's draw, every time
        wanted |= set(world.wanted)
        # only the wanted mug counts: the expert asks which one and wins with it
        played = rollout(
            make_agent("expert-asker", variant="ambiguous"),
            EnvEpisode(sim.make("alfworld", variant="ambiguous", alfworld_game=alfworld_game), seed),
        )
        assert played.won and "ask: Which" in " ".join(t.text for t in played.turns)
    assert len(wanted) > 1


def test_a_game_without_an_ambiguous_choice_is_refused_not_played_as_standard(client: TestClient, tmp_path) -> None:
    body = {"env": "alfworld", "variant": "ambiguous", "seed": 0, "alfworld_game": ambiguous_game(tmp_path, 1)}
    refused = client.post("/api/episodes", json=body, headers=evaluator_headers(client))
    assert refused.status_code == 422, refused.text
    assert "Ambiguous variant needs more" in json.dumps(refused.json()) and "this room has 1" in json.dumps(
        refused.json()
    )
    assert (
        client.post(
            "/api/episodes", json={**body, "variant": "standard"}, headers=evaluator_headers(client)
        ).status_code
        == 201
    )


@pytest.mark.parametrize("variant", ["standard", "ambiguous", "multiround"])
def test_shipped_examples_replay_in_the_alfworld_04_dialect(variant: str) -> None:
    for agent in ("aba", "react"):
        examples = load_examples(None, default=packaged_name(agent, "alfworld", variant), expected_format=AGENT_FORMAT)
        for example in examples.data["examples"]:
            source = example["source"]
            world = sim.make(
                "alfworld", dialect="alfworld-0.4", variant=source["variant"], split=source["split"], max_turns=200
            )
            observation, _ = world.reset(seed=source["seed"])
            assert observation == ALFWORLD_04.first_from_paper(example["first_observation"])
            for paper_turn, paper_observation in example["steps"]:
                turn, expected = ALFWORLD_04.step_from_paper(paper_turn, paper_observation)
                assert world.step(turn)[0] == expected, turn


def test_an_llm_agent_on_an_alfworld_04_game_sees_its_examples_in_that_dialect(tmp_path) -> None:
    game = write_games(tmp_path, 1)[0]
    request = alfworld_game_requests(tmp_path, {"env": "alfworld", "dialect": "alfworld-0.4"})[0]
    with scripted_openai() as server:
        server.script(*["think: I am done."] * 3)
        summary = run_episodes(
            agent_name="aba",
            requests=[{**request, "max_steps": 3}],
            database_url=f"sqlite:///{tmp_path / 'e.db'}",
            progress=False,
            agent_options={"base_url": server.base_url, "model": "m", **FAST},
        )
        prompt = server.requests[0]["body"]["messages"][1]["content"]
    assert summary.episodes == 1 and game.exists()
    examples = prompt.split("Here is the task.")[0]
    assert "> move " in examples and " in/on " not in examples and "You arrive at " in examples
    assert examples.count("-= Welcome to TextWorld, ALFRED! =-") == 2  # each of the two examples opens as the game does
