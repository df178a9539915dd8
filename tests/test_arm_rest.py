"""The arm over REST: the expert across the paper's settings, and an episode worked out by hand."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from askloop.agents import make_agent, rollout
from askloop.backend.core.config import Settings
from askloop.backend.core.migrate import upgrade_database
from askloop.backend.main import create_app
from askloop.sim.arm.tasks import PAPER_SETTINGS
from tests.support.auth import RESEARCHER_HEADERS
from tests.support.rest_episode import RestEpisode

ORDINALS = ["first", "second", "third", "fourth", "fifth", "sixth", "seventh", "eighth", "ninth", "tenth"]
THING = re.compile(r"An? (\w+) (block|bowl) is in \((-?[\d.]+), (-?[\d.]+)\)")


@pytest.fixture(scope="module")
def client(tmp_path_factory) -> TestClient:
    url = f"sqlite:///{tmp_path_factory.mktemp('arm') / 'arm.db'}"
    upgrade_database(url)
    with TestClient(create_app(Settings(database_url=url)), headers=RESEARCHER_HEADERS) as test_client:
        yield test_client


@pytest.mark.slow
@pytest.mark.parametrize(("task", "params"), PAPER_SETTINGS, ids=[f"{t}-{p}" for t, p in PAPER_SETTINGS])
def test_expert_succeeds_over_ten_seeds_with_every_turn_stored(client: TestClient, task: str, params: dict) -> None:
    wins = 0
    for seed in range(10):
        episode = RestEpisode(client, {"env": "arm", "task": task, "params": params, "seed": seed, "max_steps": 30})
        played = rollout(make_agent("arm-expert"), episode)
        wins += played.won
        stored = client.get(f"/api/episodes/{episode.id}").json()
        assert [t["reply"] for t in stored["turns"]] == [turn.step.observation for turn in played.turns]
    assert wins == 10  # docs/worlds/arm.md: "arm-expert succeeds on 100% of 50 seeds of every setting" (50: make bench)


def things(observation: str, kind: str, color: str) -> list[tuple[float, float]]:
    return [(float(x), float(y)) for c, k, x, y in THING.findall(observation) if (c, k) == (color, kind)]


def start_task1(client: TestClient, seed: int) -> tuple[int, str]:
    episode = client.post(
        "/api/episodes", json={"env": "arm", "task": "task1", "params": {"x": 4}, "seed": seed}
    ).json()
    return episode["id"], episode["observation"]


def step(client: TestClient, episode_id: int, text: str) -> dict:
    return client.post(f"/api/episodes/{episode_id}/steps", json={"text": text}).json()


def test_an_episode_worked_out_from_the_answer_succeeds_and_a_wrong_block_does_not(client: TestClient) -> None:
    episode_id, observation = start_task1(client, seed=3)
    answer = step(client, episode_id, "ask: Which red block should I move?")["observation"]
    rank = next(i for i, word in enumerate(ORDINALS) if f"The {word} red block from the left." == answer)
    reds = sorted(things(observation, "block", "red"), key=lambda p: p[1])  # smaller y is further left
    ((bx, by),) = things(observation, "bowl", "green")
    target = reds[rank]
    moved = step(client, episode_id, f"move_to({target[0]}, {target[1]}, {bx}, {by})")
    assert moved["won"] and moved["done"]

    wrong = reds[(rank + 1) % len(reds)]
    episode_id, _ = start_task1(client, seed=3)
    missed = step(client, episode_id, f"move_to({wrong[0]}, {wrong[1]}, {bx}, {by})")
    assert not missed["won"] and not missed["done"]
    assert any(abs(x - bx) < 0.03 and abs(y - by) < 0.03 for x, y in things(missed["observation"], "block", "red"))


def test_bad_arm_requests(client: TestClient) -> None:
    too_many = client.post("/api/episodes", json={"env": "arm", "task": "task1", "params": {"x": 99}})
    assert too_many.status_code == 422 and "x" in too_many.json()["detail"]
    unknown = client.post("/api/episodes", json={"env": "arm", "task": "task9"})
    assert unknown.status_code == 422 and "task" in unknown.json()["detail"]
    episode_id, _ = start_task1(client, seed=1)
    assert step(client, episode_id, "pick up the red one")["observation"] == "No function call detected."
    outside = step(client, episode_id, "move_to(0.1, 0.0, 0.5, 0.0)")["observation"]
    assert outside.startswith("(0.1, 0.0) is outside the workspace") and "Nothing moved." in outside
