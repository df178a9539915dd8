"""Quotas per evaluator key, on SQLite and PostgreSQL: over one, a request is a 429 naming it with Retry-After, and
nothing is made; the researcher sets them per key (the keys API, ``askloop keys``) and has none of its own."""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from askloop.backend.core.config import Settings
from tests.support.volunteers import serving
from tests.test_access import askloop

HOUSEHOLD = {"env": "alfworld", "seed": 1}
ARM = {"env": "arm", "task": "task1", "seed": 3}
RUN = {"env": "alfworld", "agent": {"name": "expert-asker"}, "episodes": 2}


@pytest.fixture
def client(database_url: str) -> Iterator[TestClient]:
    with serving(database_url, run_concurrency=0) as test_client:  # runs stay queued
        yield test_client


def key_with(client: TestClient, **quotas: int) -> tuple[int, dict[str, str]]:
    made = client.post("/api/keys", json={"name": "evaluator", "quotas": quotas})
    assert made.status_code == 201, made.text
    return made.json()["id"], {"Authorization": f"Bearer {made.json()['key']}"}


def over(response: Any, quota: str) -> int:
    """The response is the 429 of ``quota``: its Retry-After in seconds."""
    assert response.status_code == 429, response.text
    body = response.json()
    assert body["quota"] == quota and quota in body["detail"] and "nothing was done" in body["detail"], body
    retry_after = int(response.headers["retry-after"])
    assert retry_after >= 1
    return retry_after


def own_episodes(client: TestClient, headers: dict[str, str]) -> int:
    return int(client.get("/api/episodes", headers=headers).json()["total"])


def test_episodes_per_minute_and_live_episodes_are_counted_per_key(client: TestClient) -> None:
    _, fast = key_with(client, episodes_per_minute=2)
    for _ in range(2):
        assert client.post("/api/episodes", json=HOUSEHOLD, headers=fast).status_code == 201
    assert 50 <= over(client.post("/api/episodes", json=HOUSEHOLD, headers=fast), "episodes_per_minute") <= 60
    assert own_episodes(client, fast) == 2, "nothing was made"

    _, live = key_with(client, live_episodes=2)
    first = client.post("/api/episodes", json={**HOUSEHOLD, "max_steps": 1}, headers=live).json()["id"]
    assert client.post("/api/episodes", json=HOUSEHOLD, headers=live).status_code == 201
    assert 500 <= over(client.post("/api/episodes", json=HOUSEHOLD, headers=live), "live_episodes") <= 600
    finished = client.post(f"/api/episodes/{first}/steps", json={"text": "look"}, headers=live).json()
    assert finished["truncated"], finished
    assert client.post("/api/episodes", json=HOUSEHOLD, headers=live).status_code == 201, "an ended one counts no more"

    for _ in range(3):  # the researcher has no quota, and other keys have theirs
        assert client.post("/api/episodes", json=HOUSEHOLD).status_code == 201
    assert client.post("/api/episodes", json=HOUSEHOLD, headers=key_with(client)[1]).status_code == 201


def test_live_arm_episodes_have_a_quota_of_their_own(client: TestClient) -> None:
    _, headers = key_with(client, live_arm_episodes=1)
    assert client.post("/api/episodes", json=ARM, headers=headers).status_code == 201
    over(client.post("/api/episodes", json=ARM, headers=headers), "live_arm_episodes")
    assert client.post("/api/episodes", json=HOUSEHOLD, headers=headers).status_code == 201


def test_a_cancelled_run_resumed_counts_in_the_quotas_again(client: TestClient) -> None:
    _, headers = key_with(client, runs_at_once=1)
    first = client.post("/api/runs", json=RUN, headers=headers).json()["id"]
    assert client.post(f"/api/runs/{first}/cancel", headers=headers).json()["status"] == "cancelled"
    assert client.post("/api/runs", json=RUN, headers=headers).status_code == 202, "a cancelled run counts no more"
    over(client.post(f"/api/runs/{first}/resume", headers=headers), "runs_at_once")
    assert client.get(f"/api/runs/{first}", headers=headers).json()["status"] == "cancelled", "nothing was done"


def test_an_evaluator_key_of_its_own_has_the_servers_quota_of_live_arm_episodes(client: TestClient) -> None:
    _, headers = key_with(client)
    default = Settings().quota_live_arm_episodes
    for _ in range(default):
        assert client.post("/api/episodes", json=ARM, headers=headers).status_code == 201
    assert 500 <= over(client.post("/api/episodes", json=ARM, headers=headers), "live_arm_episodes") <= 600
    assert own_episodes(client, headers) == default, "nothing was made"


def test_runs_at_once_and_queued_run_items_and_quotas_set_per_key(client: TestClient) -> None:
    key_id, headers = key_with(client, runs_at_once=1, queued_run_items=3)
    assert client.post("/api/runs", json=RUN, headers=headers).status_code == 202
    over(client.post("/api/runs", json=RUN, headers=headers), "runs_at_once")
    assert client.patch(f"/api/keys/{key_id}", json={"quotas": {"runs_at_once": 5}}, headers=headers).status_code == 403
    raised = client.patch(f"/api/keys/{key_id}", json={"quotas": {"runs_at_once": 5}})
    assert raised.status_code == 200 and raised.json()["quotas"]["runs_at_once"] == 5
    over(client.post("/api/runs", json=RUN, headers=headers), "queued_run_items")  # 2 waiting, 2 more: over 3
    assert client.post("/api/runs", json={**RUN, "episodes": 1}, headers=headers).status_code == 202

    [listed] = [key for key in client.get("/api/keys").json() if key["id"] == key_id]
    assert listed["quotas"] == {
        "live_episodes": 200,
        "live_arm_episodes": 50,
        "queued_run_items": 3,
        "runs_at_once": 5,
        "episodes_per_minute": 300,
    }
    reset = client.patch(f"/api/keys/{key_id}", json={"quotas": {"queued_run_items": None}}).json()["quotas"]
    assert (reset["queued_run_items"], reset["runs_at_once"]) == (20_000, 5), "null is the server's again"
    refused = client.patch(f"/api/keys/{key_id}", json={"quotas": {"runs_at_once": -1}})
    assert refused.status_code == 422 and "runs_at_once" in refused.text
    assert client.post("/api/keys", json={"name": "x", "quotas": {"sockets": 3}}).status_code == 422
    assert client.patch("/api/keys/999", json={"quotas": {}}).status_code == 404
    assert client.delete(f"/api/keys/{key_id}").status_code == 200
    revoked = client.patch(f"/api/keys/{key_id}", json={"quotas": {"runs_at_once": 7}})
    assert revoked.status_code == 409 and revoked.json()["detail"].startswith(f"API key {key_id} is revoked")
    (listed,) = [key for key in client.get("/api/keys").json() if key["id"] == key_id]
    assert listed["quotas"]["runs_at_once"] == 5, "a revoked key's quotas are left as they were"


@pytest.mark.slow
def test_quotas_given_and_listed_from_the_command_line(tmp_path: Path) -> None:
    env = {**os.environ, "ASKLOOP_DATABASE_URL": f"sqlite:///{tmp_path / 'keys.db'}", "ASKLOOP_QUOTA_RUNS_AT_ONCE": "7"}
    made = askloop("keys", "create", "--name", "student", "--quota", "live_episodes=3", env=env)
    assert made.returncode == 0, made.stderr
    set_ = askloop("keys", "quota", "1", "live_arm_episodes=2", "live_episodes=default", env=env)
    assert set_.returncode == 0 and "live_episodes=200 live_arm_episodes=2" in set_.stdout, set_.stdout
    listed = askloop("keys", "list", env=env).stdout
    assert "live_arm_episodes=2" in listed and "runs_at_once=7" in listed, listed
    refused = askloop("keys", "quota", "1", "sockets=2", env=env)
    assert refused.returncode == 2 and "sockets" in refused.stderr
    assert askloop("keys", "quota", "9", "runs_at_once=2", env=env).returncode == 2
