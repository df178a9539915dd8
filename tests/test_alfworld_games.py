"""ALFWorld's own game files played natively: over REST and with ``askloop eval --alfworld-games``."""

from __future__ import annotations

import json
from pathlib import Path

from fastapi.testclient import TestClient

from askloop.backend.services.evaluation import alfworld_game_requests, run_episodes
from tests.alfworld_ref.layouts import TASK_TYPES, random_layout
from tests.alfworld_ref.make_game import write_game
from tests.support.auth import evaluator_headers


def write_games(directory: Path, count: int) -> list[Path]:
    return [
        write_game(random_layout(300 + i, TASK_TYPES[i % 6]), directory / "valid_seen" / f"g{i}") for i in range(count)
    ]


def test_eval_plays_every_game_under_a_directory(tmp_path) -> None:
    write_games(tmp_path / "games", 6)
    requests = alfworld_game_requests(tmp_path / "games", {"env": "alfworld"})
    assert len(requests) == 6 and all(r["dialect"] == "alfworld-0.4" for r in requests)
    summary = run_episodes(
        agent_name="expert-asker", requests=requests, database_url=f"sqlite:///{tmp_path / 'e.db'}", progress=False
    )
    assert summary.episodes == 6 and summary.successes == 6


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
